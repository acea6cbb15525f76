"""The drum stage: a whole-drum scene to H(X), S(X), R(x) and the closure relations.

``analyse_drum`` runs, for a scene of ``kind = "drum"``:

1. interfaces (section V) on each view -- the scene's ``frames``, or each ``[[views]]`` entry of a
   two-half scene: the axis found from the rim or the given one checked (:mod:`pipeline.drum.axis`),
   then H(X), S(X) (:mod:`pipeline.drum.interfaces`), H moved to the zero of the layer's velocity
   profile from tracked beads (:mod:`pipeline.drum.bead_velocity`), stitched into one profile over
   the drum;
2. appendix C (:func:`closures.geometry.curvilinear`): x(X), theta(X) from a smoothing fit, R(x)
   along the normal;
3. the closures (:func:`closures.fitting.fit_drum`): q from the exact integral of eq. 6,
   scenarios (a) and (b), F/rho from eq. 14, F1/F2 and mu, eta in both conventions, with gamma_dot
   from ``[closure] slice`` (its ``/slice`` attribute ``gamma_dot_per_s``) or
   ``[closure] gamma_dot_per_s``.  H, S, R, q and p need no shear rate: without one, the stage
   writes them and says in one line that mu, eta, F/rho and F1/F2 need it.

``write_drum`` writes the drum's HDF5 layout: ``/interfaces``, ``/interfaces/curvilinear``,
``/closures``.  The caller (``drumflow run``) writes the root attributes and ``/timing``.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from pipeline.errors import USER_ERRORS, ConfigError, InputError
from pipeline.frames.readahead import ReadAhead
from pipeline.frames import open_frames
from pipeline.store.writer import write
from pipeline.drum.axis import ViewGeometry, check_axis, find_axis, frame_stats
from pipeline.drum.bead_velocity import bead_velocities, interface_offsets, layer_band, move_interface
from pipeline.drum.interfaces import ExtractSettings, Profiles, extract_interfaces, extrapolate_lag, fit_lag_bias, frames_used, lag_bias_rms_mm, restore_highlight_offset, stitch
from pipeline.config.scene import Scene, scene_views

log = logging.getLogger("drumflow")

RPM = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class ViewResult:
    """One view: its frames, the axis used (and whether it was found from the rim)."""
    frames: str
    centre_px: tuple[float, float]
    axis_from_rim: bool
    n_frames: int
    threshold: float
    highlight_radius_px: float
    velocity_tracks: int = 0
    velocity_blocks: tuple[np.ndarray, np.ndarray] = (np.empty(0), np.empty(0))


@dataclass(frozen=True)
class DrumResult:
    """Everything the drum stage measured.

    profiles : stitched H(X), S(X) and spreads (:class:`pipeline.drum.interfaces.Profiles`)
    curv : appendix C profiles (:class:`closures.geometry.Curvilinear`)
    q_mm2_per_s : exact flow rate along ``curv`` (mm^2/s)
    closures : :class:`closures.fitting.DrumClosures`
    views : per-view details; gamma_dot_per_s (None when not given) and where it came from
    timing : seconds per stage (interfaces, curvilinear, closures)
    lag_models : per view, the lag-bias model of H(k) (:class:`pipeline.drum.interfaces.LagBiasModel`)
        behind the zero-lag check
    """
    profiles: Profiles
    curv: object
    q_mm2_per_s: np.ndarray
    closures: object
    views: list[ViewResult]
    gamma_dot_per_s: float | None
    gamma_dot_source: str
    omega_rpm: float
    radius_mm: float
    timing: dict = field(default_factory=dict)
    lag_models: list = field(default_factory=list)

    def summary(self) -> str:
        """A few lines for the terminal: what was seen and what was fitted (each fitted scalar as
        "value +- ci95 (stat) +- sys (sys)" when its systematic is known)."""
        from pipeline.store.results import with_sys

        p, c, s = self.profiles, self.curv, self.closures.scenarios
        sys = self.closures.systematics()
        seen = np.isfinite(p.H_mm) & np.isfinite(p.S_mm)
        R = c.R_mm[c.valid] if np.any(c.valid) else np.array([np.nan])
        axes = ", ".join(f"[{v.centre_px[0]:.1f}, {v.centre_px[1]:.1f}]{' (rim)' if v.axis_from_rim else ''}"
                         for v in self.views)
        lines = [
            f"drum: {len(self.views)} view(s), axis {axes}, {p.n_bursts} bursts",
            f"  H, S seen over X = {np.min(p.X_mm[seen]):.1f} .. {np.max(p.X_mm[seen]):.1f} mm; "
            f"R up to {np.nanmax(R):.1f} mm; x = 0 at {c.x0_kind} (X = {c.x0_X_mm:.1f}, H = {c.x0_H_mm:.1f} mm)",
            f"  p_a = {with_sys(s.p_a_per_s, s.p_a_per_s_ci95, sys.get('p_a_per_s'))} /s (rms {s.rms_a_mm:.2f} mm), "
            f"p_b = {with_sys(s.p_b_per_s, s.p_b_per_s_ci95, sys.get('p_b_per_s'))} /s (rms {s.rms_b_mm:.2f} mm), "
            f"best: {s.best}",
        ]
        m = self.closures.mu_eta
        if m is None:
            lines.append(f"  {self.closures.needs_gamma_dot}")
        else:
            lines.append(f"  mu = {with_sys(m.mu, m.mu_ci95, sys.get('mu'), 3)}, "
                         f"eta = {with_sys(m.eta_per_m, m.eta_per_m_ci95, sys.get('eta_per_m'), 1)} /m "
                         f"(gamma_dot {self.gamma_dot_per_s:g} /s from {self.gamma_dot_source})")
        return "\n".join(lines)


def settings_of(scene: Scene) -> ExtractSettings:
    """The ``[interfaces]`` table as extraction settings."""
    i = scene.interfaces
    return ExtractSettings(burst_frames=i.burst_frames, bursts=i.bursts, lag_frames=i.lag_frames,
                           threshold=i.threshold, tolerance_px=i.tolerance_px, closing_px=i.closing_px,
                           rim_margin_px=i.rim_margin_px, compensate_rotation=i.compensate_rotation,
                           min_bursts=i.min_bursts, highlight_radius_px=i.highlight_radius_px)


def omega_of(scene: Scene) -> float:
    """Signed drum rotation (rpm); missing or zero is an error."""
    w = scene.drum.omega_rpm
    if w is None:
        raise ConfigError(f"{scene.source or 'scene'}: drum.omega_rpm is required for a drum scene")
    if w == 0:
        raise ConfigError(f"{scene.source or 'scene'}: drum.omega_rpm = 0: the drum must turn for a steady surface flow")
    return float(w)


def gamma_dot_of(scene: Scene) -> tuple[float | None, str]:
    """gamma_dot (1/s) and its source: ``[closure] slice`` (attr /slice gamma_dot_per_s) or the value;
    (None, "") when neither is given (the force fits are then left out)."""
    c = scene.closure
    if c.slice:
        path = Path(c.slice)
        path = path if path.is_absolute() else scene.base / path
        if not path.is_file():
            raise InputError(f"{path}: closure.slice result not found")
        try:
            with h5py.File(path, "r") as f:
                value = float(f["slice"].attrs["gamma_dot_per_s"])
        except (OSError, KeyError) as exc:
            raise InputError(f"{path}: closure.slice has no /slice attribute gamma_dot_per_s ({exc})") from None
        if not value > 0 or not math.isfinite(value):
            raise InputError(f"{path}: /slice gamma_dot_per_s = {value} is not a positive shear rate")
        return value, str(path)
    if c.gamma_dot_per_s is not None:
        return float(c.gamma_dot_per_s), "closure.gamma_dot_per_s"
    return None, ""


def view_list(scene: Scene) -> list[tuple[Path, tuple[float, float] | None, str]]:
    """(frames path, centre_px or None, label) of each view."""
    views = scene_views(scene)
    if not views:
        return [(scene.frames_path, scene.drum.centre_px, str(scene.frames_path))]
    out = []
    for i, v in enumerate(views):
        p = Path(v.frames)
        out.append((p if p.is_absolute() else scene.base / p, v.centre_px, v.name or str(p)))
    return out


def analyse_view(path: Path, centre_px, label: str, scene: Scene, omega_rpm: float,
                 progress: bool, frames=None) -> tuple[Profiles, ViewResult]:
    """Interfaces of one view; the axis from the rim when not given, checked when given.

    ``frames``: this view's frames already being decoded in order (see
    :func:`pipeline.run.scene_runner.early_frames`), else they are decoded ahead here.
    """
    # the bursts read frames in order: decode them ahead, on two threads (decoding is most of the work)
    source = frames.source if frames is not None else open_frames(path)  # opened once (it decodes frame 0)
    settings = settings_of(scene)
    if frames is not None:  # the frames after the last burst are not decoded
        frames.set_wanted(np.arange(len(source)) < frames_used(len(source), settings))
    # the first burst is read twice (the axis check, then the pass): kept, not decoded again
    src = ReadAhead(source, ahead=12, workers=2, stream=frames, replay=settings.burst_frames)
    px = scene.scene.pixel_size_mm
    radius_mm = scene.drum.diameter_mm / 2
    bead_px = scene.beads.diameter_mm / px
    mean, spread = frame_stats(src, settings.burst_frames)
    if centre_px is None:
        fit = find_axis(mean, spread, radius_mm / px, bead_px, label)
        centre = fit.centre_px
        log.info("%s: drum axis from the rim at [%.1f, %.1f] px (rms %.2f px over %.0f deg)",
                 label, centre[0], centre[1], fit.rms_px, fit.arc_deg)
    else:
        centre = (float(centre_px[0]), float(centre_px[1]))
    geom = ViewGeometry(centre, px, radius_mm, omega_rpm * RPM, scene.scene.fps)
    # a given axis is checked against the rim while the pass runs (the check takes ~0.2-0.3 s and
    # the pass waits for the decoding part of the time); its refusal comes first either way
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="axis-check") as pool:
        checked = pool.submit(check_axis, mean, spread, geom, bead_px, label) if centre_px is not None else None
        try:
            prof = extract_interfaces(src, geom, settings, bead_px=bead_px, where=label, progress=progress)
        finally:
            if checked is not None:
                checked.result()  # raises the check's refusal, before any error of the pass
    tracks, blocks = 0, (np.empty(0), np.empty(0))
    if scene.interfaces.velocity_pairs > 0:
        vel = bead_velocities(source, geom, bead_px, frames_used(len(source), settings), scene.interfaces.velocity_pairs,
                              layer_band(prof, geom, source.shape))
        blocks = interface_offsets(vel, prof, 1.0 if omega_rpm > 0 else -1.0,
                                   scene.interfaces.velocity_block_d * scene.beads.diameter_mm, bead_px)
        tracks = len(vel)
        if blocks[0].size == 0:
            log.warning("%s: no velocity profile of the layer from %d tracked beads: H is the flagged "
                        "region's lower edge", label, tracks)
        else:
            log.info("%s: H moved to the zero of the velocity profile by %+.2f to %+.2f mm (%d blocks, %d "
                     "tracked beads)", label, blocks[1].min(), blocks[1].max(), blocks[0].size, tracks)
    info = ViewResult(str(path), centre, centre_px is None, len(src), prof.threshold, prof.highlight_radius_px,
                      tracks, blocks)
    return prof, info


def block_average(prof: Profiles, block: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Means of X, H, S over blocks of ``block`` columns (about a bead): the samples for appendix C.

    Neighbouring columns of one burst share the same beads, so their errors are correlated over
    about a bead; one sample per bead keeps the smoothing fit's data-chosen (GCV) smoothing honest
    (GCV under-smooths correlated noise) and its cost low.  A block needs all its columns seen.
    """
    n = len(prof.X_mm) // block
    if n < 2:
        return prof.X_mm, prof.H_mm, prof.S_mm
    cut = n * block
    X = prof.X_mm[:cut].reshape(n, block).mean(axis=1)
    H = prof.H_mm[:cut].reshape(n, block).mean(axis=1)  # NaN if any column is unseen
    S = prof.S_mm[:cut].reshape(n, block).mean(axis=1)
    return X, H, S


def analyse_drum(scene: Scene, progress: bool = False, frames=None) -> DrumResult:
    """Run the drum stage on a validated drum scene (``frames``: the frames of ``scene.frames_path``
    already being decoded in order, used for that view).

    Raises
    ------
    InputError
        Omega missing or zero, an unreadable closure.slice, unreadable frames, a rim that does not fit, no
        flowing layer found, too few points for appendix C or the fits.
    """
    if scene.scene.kind != "drum":
        raise ConfigError(f"{scene.source or 'scene'}: scene.kind must be \"drum\" for the drum stage")
    omega_rpm = omega_of(scene)
    gamma_dot, gamma_src = gamma_dot_of(scene)
    if gamma_dot is None:
        log.warning("%s: no closure.slice or closure.gamma_dot_per_s: H, S, R, q and p only; mu, eta, F/rho "
                    "and F1/F2 need the shear rate", scene.source or "scene")
    radius_mm = scene.drum.diameter_mm / 2
    timing: dict[str, float] = {}

    t0 = time.perf_counter()
    views, infos = [], []
    specs = view_list(scene)
    for path, centre, label in specs:
        early = frames if frames is not None and Path(path) == Path(scene.frames_path) else None
        prof, info = analyse_view(path, centre, label, scene, omega_rpm, progress, early)
        views.append(prof)
        infos.append(info)
    # H at the zero of each view's velocity profile; the lag check below works on the flagged
    # region's H (its lag difference), so the views keep it
    prof = stitch([move_interface(v, *info.velocity_blocks) for v, info in zip(views, infos)],
                  scene.scene.pixel_size_mm)
    timing["interfaces"] = time.perf_counter() - t0
    from closures.fitting import fit_drum, flow_rate_exact
    from closures.geometry import curvilinear

    t0 = time.perf_counter()
    smoothing = scene.interfaces.smoothing
    # the rim margin keeps the last interface points a bead or so from the wall: P still counts as seen
    px = scene.scene.pixel_size_mm
    margin_mm = scene.interfaces.rim_margin_px * px if scene.interfaces.rim_margin_px > 0 else scene.beads.diameter_mm
    block = max(1, int(round(scene.beads.diameter_mm / px)))

    def appendix_c(p: Profiles):
        return curvilinear(*block_average(p, block), radius_mm=radius_mm,
                           omega_sign=1.0 if omega_rpm > 0 else -1.0, smoothing=smoothing,
                           wall_tol_mm=margin_mm + 2 * scene.beads.diameter_mm,
                           max_theta_std_deg=scene.interfaces.max_theta_std_deg)

    curv = appendix_c(prof)
    # the same with H extrapolated to zero lag: only to check the scenario verdict (fit_drum); per
    # view, H(2k) - H(k) is replaced by its lag-bias model (beta |Omega| |w| k / fps + c)
    modelled = [fit_lag_bias(v, exchange_w_on(curv, v.X_mm), omega_rpm * RPM, scene.scene.fps) for v in views]
    lag_models = [m for _, m in modelled]
    for (*_, label), m in zip(specs, lag_models):
        log.info("%s: lag bias of H(k): %.2f |Omega| |w| k / fps %+.2f mm (rms %.2f mm about the model, "
                 "%d columns)", label, m.beta, m.offset_mm, m.resid_rms_mm, m.n_columns)
    prof0, curv0 = extrapolate_lag(stitch([v for v, _ in modelled], scene.scene.pixel_size_mm)), None
    curv0_no_reach = None
    if prof0 is not None:
        try:
            curv0 = appendix_c(prof0)
        except USER_ERRORS as exc:
            log.warning("the profile extrapolated to zero lag has no appendix C profile (%s)", exc)
    if curv0 is not None:
        # the same without H's highlight-reach correction: the other end of that systematic, for
        # the sign test of the zero-lag check (closures.fitting.check_zero_lag; docs/drum.md, "The reach correction as a systematic of the zero-lag check")
        try:
            curv0_no_reach = appendix_c(extrapolate_lag(stitch(
                [restore_highlight_offset(v) for v, _ in modelled], scene.scene.pixel_size_mm)))
        except USER_ERRORS as exc:
            log.warning("the zero-lag profile without the highlight-reach correction has no appendix C "
                        "profile (%s)", exc)
    curv_flags = None
    if prof.H_flags_mm is not None:  # the flagged region's H at lag k: a second measure, for the systematics
        try:
            curv_flags = appendix_c(stitch(views, scene.scene.pixel_size_mm))
        except USER_ERRORS as exc:
            log.warning("the flagged region's profile has no appendix C profile (%s)", exc)
    q = flow_rate_exact(curv.X_mm, curv.H_mm, omega_rpm * RPM, radius_mm)
    timing["curvilinear"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    c = scene.closure
    closures = fit_drum(curv, omega_rpm, radius_mm, gamma_dot, slope_tol_deg=c.slope_tol_deg,
                        bin_deg=c.bin_deg, n_boot=c.n_boot, seed=c.seed, curv_zero_lag=curv0,
                        R_sys_zero_lag_mm=zero_lag_sys_mm(lag_models), curv_zero_lag_no_reach=curv0_no_reach,
                        curv_second=curv_flags)
    if prof0 is not None and curv0 is None and closures.scenarios.best != "undecided":
        closures = dataclasses.replace(
            closures, best_single_lag=closures.scenarios.best, scenarios=dataclasses.replace(
                closures.scenarios, best="undecided",
                reason="the profile extrapolated to zero lag could not be analysed: no check of the verdict"))
    timing["closures"] = time.perf_counter() - t0
    return DrumResult(profiles=prof, curv=curv, q_mm2_per_s=q, closures=closures, views=infos,
                      gamma_dot_per_s=gamma_dot, gamma_dot_source=gamma_src, omega_rpm=omega_rpm,
                      radius_mm=radius_mm, timing=timing, lag_models=lag_models)


def zero_lag_sys_mm(models) -> float:
    """The systematic error stated for the zero-lag profile's R (mm): the largest rms of
    H(2k) - H(k) about its lag-bias model over the views (0 when no model was fitted).  What the
    first-order model does not describe of the measured lag difference is taken as a smooth error
    of the extrapolated H, and so of R, in the scenario test (conservative: it includes the
    random part of the difference)."""
    r = [m.resid_rms_mm for m in models if math.isfinite(m.resid_rms_mm)]
    return max(r) if r else 0.0


def exchange_w_on(curv, X_mm: np.ndarray) -> np.ndarray:
    """w = X cos(theta) + H sin(theta) (mm, :func:`closures.fitting.exchange_w_mm`) of the appendix C
    profile, interpolated linearly onto the abscissae ``X_mm`` (NaN outside the profile)."""
    from closures.fitting import exchange_w_mm

    w = exchange_w_mm(curv.X_mm, curv.H_mm, curv.theta_rad, curv.omega_sign)
    ok = np.isfinite(w) & np.isfinite(curv.X_mm)
    if ok.sum() < 2:
        return np.full(np.shape(X_mm), np.nan)
    order = np.argsort(curv.X_mm[ok])
    return np.interp(X_mm, curv.X_mm[ok][order], w[ok][order], left=np.nan, right=np.nan)


def write_drum(f: h5py.File, result: DrumResult) -> list[str]:
    """Write the drum's HDF5 layout; return the groups written.

    ``/interfaces``: X_mm, H_mm, S_mm, H_std_mm, S_std_mm (one length, NaN where not seen), attrs
    n_bursts, omega_rpm, radius_mm, lag_frames, lag2_frames, H_lag_bias_rms_mm (rms of
    H(2k) - H(k)), H_zero_lag_mm (2 H(k) - H(2k)) when extracted, and per view its frames, centre_px, axis_from_rim, threshold,
    highlight_radius_px, and the lag-bias model lag_bias_beta, lag_bias_offset_mm, lag_bias_resid_rms_mm.  ``/interfaces/curvilinear``: x_mm, X_mm, H_mm, theta_deg, R_mm,
    q_mm2_per_s, valid; attrs x0_X_mm, x0_H_mm, x0_kind.  ``/closures``: see
    :func:`pipeline.store.drum_output.write_closures`, plus gamma_dot_source.
    """
    from pipeline.store.drum_output import write_closures, write_curvilinear

    p = result.profiles
    g = f.create_group("interfaces")
    write(g, "X_mm", p.X_mm, "mm")
    write(g, "H_mm", p.H_mm, "mm")
    write(g, "S_mm", p.S_mm, "mm")
    write(g, "H_std_mm", p.H_std_mm, "mm")
    write(g, "S_std_mm", p.S_std_mm, "mm")
    g.attrs["n_bursts"] = p.n_bursts
    g.attrs["omega_rpm"] = result.omega_rpm
    g.attrs["radius_mm"] = result.radius_mm
    g.attrs["n_views"] = len(result.views)
    g.attrs["lag_frames"] = p.lag_frames
    g.attrs["lag2_frames"] = p.lag2_frames  # 0: no second lag (no zero-lag check)
    flagged = p.H_flags_mm if p.H_flags_mm is not None else p.H_mm  # the H the lag check works on
    g.attrs["H_method"] = "velocity zero" if p.H_flags_mm is not None else "flagged region"
    if p.H_flags_mm is not None:
        write(g, "H_flags_mm", p.H_flags_mm, "mm")
    g.attrs["H_lag_bias_rms_mm"] = lag_bias_rms_mm(dataclasses.replace(p, H_mm=flagged))
    if p.H_lag2_mm is not None:
        write(g, "H_zero_lag_mm", 2.0 * flagged - p.H_lag2_mm, "mm")
    for i, v in enumerate(result.views):
        g.attrs[f"view{i}_frames"] = v.frames
        g.attrs[f"view{i}_centre_px"] = np.asarray(v.centre_px)
        g.attrs[f"view{i}_axis_from_rim"] = v.axis_from_rim
        g.attrs[f"view{i}_threshold"] = v.threshold
        g.attrs[f"view{i}_highlight_radius_px"] = v.highlight_radius_px
        g.attrs[f"view{i}_velocity_tracks"] = v.velocity_tracks
        write(g, f"view{i}_velocity_block_X_mm", v.velocity_blocks[0], "mm")
        write(g, f"view{i}_velocity_block_dH_mm", v.velocity_blocks[1], "mm")
    for i, m in enumerate(result.lag_models):  # the lag-bias model behind the zero-lag check
        g.attrs[f"view{i}_lag_bias_beta"] = m.beta
        g.attrs[f"view{i}_lag_bias_offset_mm"] = m.offset_mm
        g.attrs[f"view{i}_lag_bias_resid_rms_mm"] = m.resid_rms_mm
    gc = g.create_group("curvilinear")
    write_curvilinear(gc, result.curv, result.q_mm2_per_s)
    gcl = f.create_group("closures")
    write_closures(gcl, result.closures)
    if result.gamma_dot_per_s is not None:
        gcl.attrs["gamma_dot_source"] = result.gamma_dot_source
    return ["interfaces", "interfaces/curvilinear", "closures"]


def warm_up() -> None:
    """Run the drum stage's numba kernels once on tiny uint8 frames: compiled into numba's cache if
    not there yet, else loaded from it (:func:`pipeline.run.campaign.warm_up`); the cache files are
    verified before and recorded after (:func:`pipeline.kernel_cache.first_call`)."""
    from pipeline import kernel_cache
    from pipeline.drum import drum_kernels
    from pipeline.drum.interfaces import compare_pieces, turn

    rng = np.random.default_rng(0)
    prev, cur = (rng.integers(0, 255, (24, 32), dtype=np.uint8) for _ in range(2))
    c, s = math.cos(0.01), math.sin(0.01)
    turned = np.array([[c, -s, 0.5], [s, c, -0.5]])
    back = np.array([[c, s, -0.5], [-s, c, 0.5]])
    flags = np.zeros(prev.shape, np.uint8)

    def drum_calls():
        compare_pieces(prev, cur, [(0, 24, 0, 32, [turned, back])], np.full(256, 20, np.uint8), None, flags)
        turn(cur, turned, (32, 24))

    kernel_cache.first_call([drum_kernels], drum_calls)
