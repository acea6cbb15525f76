"""Running one scene: decode its frames, analyse them, write the HDF5 output.

A run starts decoding its frames in background threads (:func:`early_frames`) before it imports
the analysis (h5py, scipy, the numba kernels), so that on two cores the decoding overlaps the
start-up, and then the analysis of the frames already decoded.
"""
from __future__ import annotations

import dataclasses
import logging
import time
from pathlib import Path

from pipeline.errors import InputError
from pipeline.frames.readahead import Prefetcher, decode_workers, frames_ahead, prefetch
from pipeline.frames import open_frames
from pipeline.config.scene import Scene, scene_views

log = logging.getLogger("drumflow")


PREFETCH_MIN_FRAMES = 24  # below this, decoding ahead gains nothing (once the analysis is imported)


def frame_stream(source, progress: bool, desc: str, wanted=None):
    """The source's frames in order, decoded ahead in a thread for all but tiny movies; frames not
    ``wanted`` are not decoded (None in their place).  ``source`` may be a running :class:`Prefetcher`."""
    if isinstance(source, Prefetcher):
        if wanted is not None:
            source.set_wanted(wanted)
        frames = source
    elif len(source) >= PREFETCH_MIN_FRAMES or wanted is not None:
        frames = prefetch(source, wanted=wanted)
    else:
        frames = iter(source)
    if not progress:
        return frames
    from tqdm import tqdm

    return iter(tqdm(frames, total=len(source), desc=desc, unit="frame", leave=False))


LOCATE_THREADS = 2  # threads locating the frames of one run (the kernels release the GIL)


def run_settings(settings, locate_threads: int):
    """``settings`` (a :class:`pipeline.slice.slice_stage.SliceSettings`) with ``locate_threads``: how many threads
    :func:`pipeline.slice.slice_stage.locate_frames` locates the frames in (the results do not depend on it)."""
    return dataclasses.replace(settings, locate_threads=locate_threads)


def early_frames(scene: Scene) -> Prefetcher | None:
    """Start decoding a scene's frames now, in background threads (None for a drum scene of several
    views, whose frames are read view by view).

    Called before the analysis is imported, so that the decoding overlaps the start-up.  At most
    :data:`pipeline.frames.readahead.AHEAD_BUDGET_MB` of decoded frames are held; the caller closes it.
    """
    if scene.scene.kind == "drum" and scene_views(scene):
        return None
    source = open_frames(scene.frames_path)
    return Prefetcher(source, ahead=frames_ahead(source), workers=decode_workers(source))


def run_slice(scene: Scene, f, progress: bool, steps: list | None = None, previous: Path | None = None,
              frames: Prefetcher | None = None,
              locate_threads: int = 1) -> tuple[list[str], dict, str, dict[str, str]]:
    """Analyse a slice scene into the open HDF5 file ``f``; returns (groups, timing, summary,
    digests), ``digests`` the values checksums of the columns written here
    (:meth:`pipeline.store.writer.ColumnWriter.digests`) for :func:`write_stages`.

    With ``steps`` from :func:`pipeline.run.planner.plan` saying ``track: reuse``, the tracks, features and
    centre histogram are taken from ``previous`` instead of the frames.  ``frames``: the scene's
    frames already being decoded (:func:`early_frames`); ``locate_threads``: threads locating them.
    """
    import h5py

    from pipeline.store.writer import ColumnWriter
    from pipeline.slice.slice_stage import (NoFlowError, analyse_slice, analyse_tracking, read_tracking, slice_settings,
                                            write_slice, write_tracking)

    settings = run_settings(slice_settings(scene), locate_threads)
    actions = {s.stage: s.action for s in steps or []}
    groups: list[str] = []
    digests: dict[str, str] = {}
    t0 = time.perf_counter()
    if actions.get("track") == "reuse":
        with h5py.File(previous, "r") as old:
            tracking = read_tracking(old)
            for name, wanted in (("features", scene.output.features), ("tracks", scene.output.tracks)):
                if wanted:
                    old.copy(old[name], f, name)
                    groups.append(name)
        try:
            res = analyse_tracking(tracking, settings)
        except NoFlowError as exc:
            exc.stored_groups = tuple(groups)
            raise
    else:
        source = frames.source if frames is not None else open_frames(scene.frames_path)
        if len(source) < settings.link.min_length:
            raise InputError(f"{scene.frames_path}: {len(source)} frames, too few to track "
                             f"(a track needs {settings.link.min_length})")
        fsink = tsink = None
        writers = []
        if scene.output.features:
            fw = ColumnWriter(f.create_group("features"), {"frame": ("i4", "1"), "x_px": ("f4", "px"),
                                                           "y_px": ("f4", "px")})
            fsink = fw.append
            writers.append(fw)
            groups.append("features")
        if scene.output.tracks:
            tw = ColumnWriter(f.create_group("tracks"), {"frame": ("i4", "1"), "x_px": ("f4", "px"),
                                                         "y_px": ("f4", "px"), "track": ("i8", "1")})
            tsink = tw.append
            writers.append(tw)
            groups.append("tracks")
        from pipeline.slice.slice_stage import needed_frames

        wanted = needed_frames(len(source), settings)
        try:
            res = analyse_slice(frame_stream(frames if frames is not None else source, progress, "slice",
                                             None if wanted.all() else wanted),
                                source.shape, settings, fsink, tsink, frame_name=source.name)
        except NoFlowError as exc:  # the features and tracks found are still stored
            for writer in writers:
                writer.flush()
            exc.stored_groups = tuple(groups)
            raise
        for writer in writers:
            writer.flush()
            digests.update(writer.digests())
    wall = time.perf_counter() - t0
    groups += write_slice(f, res, settings)
    write_tracking(f, res.tracking)
    o, fit = res.orientation, res.fit
    write_slice_systematics(f["slice"], fit)
    summary = (f"theta = {o.theta_deg:.2f} +- {o.theta_deg_ci95:.2f} deg (flow_direction {o.flow_direction:+d})\n"
               f"gamma_dot = {stat_sys(fit, 'gamma_dot_per_s')} 1/s\n"
               f"R = {stat_sys(fit, 'R_mm')} mm\n"
               f"lambda_creep = {stat_sys(fit, 'lambda_creep_mm')} mm "
               f"(creep floor {fit.creep_floor_mm_per_s:.3f} mm/s)\n"
               f"{res.n_tracks} tracks over {res.n_frames} frames, {res.n_frames / wall:.0f} frames/s; "
               f"links {res.tracking.link_predict}, {res.tracking.ambiguous_fraction:.1%} of candidates ambiguous")
    if not res.steady:
        log.warning(f"warning: the profiles of the two halves of the movie disagree (chi-square p = {res.steady_p:.2g}): "
                    "the flow may not be steady")
    return groups, res.timing, summary, digests


def stat_sys(fit, name: str, digits: int = 2) -> str:
    """``"value +- ci95 (stat) +- sys (sys)"`` of a fitted scalar of ``fit`` (NAME, NAME_ci95, NAME_sys)."""
    from pipeline.store.results import with_sys

    return with_sys(getattr(fit, name), getattr(fit, name + "_ci95"), getattr(fit, name + "_sys", None), digits)


def write_slice_systematics(group, fit) -> None:
    """Write NAME_sys beside NAME and NAME_ci95 for every fitted slice scalar that has one."""
    from pipeline.store.writer import write_fitted

    for name, sys_value in fit.systematics().items():
        write_fitted(group, name, getattr(fit, name), getattr(fit, name + "_ci95"), sys_value)


def write_closure_systematics(group, closures) -> None:
    """Write NAME_sys beside NAME and NAME_ci95 for the drum's closure scalars that have one
    (:meth:`closures.fitting.DrumClosures.systematics`)."""
    from pipeline.store.writer import write_fitted

    for name, sys_value in closures.systematics().items():
        if name in group.attrs and name + "_ci95" in group.attrs:
            write_fitted(group, name, group.attrs[name], group.attrs[name + "_ci95"], sys_value)


def write_stages(f, steps: list, timing: dict, digests: dict[str, str] | None = None) -> None:
    """Record each stage's action, reason and settings hash in ``/stages/<name>``, and
    ``data_sha256``: the checksum of the data the stage stored (:func:`pipeline.run.stages.stored_data`,
    :func:`pipeline.store.writer.data_sha256`), which ``--update`` verifies before reusing the stage.

    Called once every product is in ``f``, so the checksums cover the data as written; ``digests``
    (by full dataset path) are values checksums the writer computed as it wrote, used instead of
    reading those datasets back."""
    from pipeline.run.stages import stored_data
    from pipeline.store.writer import data_sha256

    parts = stored_data()
    g = f.create_group("stages")
    for s in steps:
        if s.action == "skip":
            continue
        sg = g.create_group(s.stage)
        sg.attrs["settings_hash"] = s.settings_hash
        sg.attrs["action"] = s.action
        sg.attrs["reason"] = s.reason
        if s.stage in parts:
            try:
                sg.attrs["data_sha256"] = data_sha256(f, parts[s.stage], digests)
            except KeyError:  # the stage stored nothing to verify: no checksum, never reused
                pass


def warm_up(kinds: set[str]) -> None:
    """Run the numba kernels of each kind of scene ("slice", "drum") once on a tiny input: compiled
    into numba's on-disk cache if not there yet, else loaded from it.  The cache files are verified
    before and recorded after (:func:`pipeline.kernel_cache.first_call`)."""
    import numpy as np

    if "slice" in kinds:  # imported per kind: a drum run needs none of the slice's modules (scipy.special)
        from pipeline import kernel_cache
        from pipeline.slice import link_kernels, locate_kernels
        from pipeline.slice.link import LinkSettings, link_window
        from pipeline.config.scene import scene_from_doc
        from pipeline.slice.slice_stage import locate_frame, slice_settings

        yy, xx = np.mgrid[0:64, 0:64]
        img = np.zeros((64, 64))
        for cx, cy in ((20.3, 20.7), (40.2, 30.1), (25.5, 45.5)):
            img += 150 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 1.35 ** 2))
        frame = (img + 15).astype(np.uint8)
        scene = scene_from_doc({"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227},
                                "beads": {"diameter_mm": 3.0}})

        def slice_kernels():
            feats = locate_frame(frame, slice_settings(scene))
            pts = np.stack([feats.x_px, feats.y_px], 1)
            link_window([pts + [k, 0] for k in range(10)], LinkSettings())

        kernel_cache.first_call([locate_kernels, link_kernels], slice_kernels)
    if "drum" in kinds:
        try:
            from pipeline.drum.drum_stage import warm_up as drum_warm_up
        except ImportError:
            return
        drum_warm_up()


def resolve_fps(scene: Scene, source=None) -> tuple[Scene, str]:
    """Fill ``scene.fps`` from the camera file when the config omits it; returns (scene, "config"|"file").

    ``source``: the scene's frame source if already open."""
    from pipeline.config.scene import with_fps

    if scene.scene.fps is not None:
        return scene, "config"
    source = source if source is not None else open_frames(scene.frames_path)
    fps = getattr(source, "fps", None)
    if not fps:
        raise InputError(f"scene.fps is not set and {scene.frames_path} carries no frame rate: give [scene] fps")
    return with_fps(scene, fps), "file"


def write_frames_info(f, scene: Scene, fps_source: str, source=None) -> None:
    """``/frames``: the frame rate used and where it came from, and the file's own time stamps if any
    (``source``: the scene's frame source if already open)."""
    from pipeline.store.writer import write

    g = f.create_group("frames")
    g.attrs["fps"] = float(scene.scene.fps)
    g.attrs["fps_source"] = fps_source
    try:
        source = source if source is not None else open_frames(scene.frames_path)
    except InputError:
        return
    g.attrs["n_frames"] = len(source)
    stamps = getattr(source, "timestamps_s", None)
    if stamps is not None:
        write(g, "timestamps_s", stamps, "s")


def analyse_into(scene: Scene, f, *, progress: bool = False, steps: list | None = None,
                 previous: Path | None = None, frames: Prefetcher | None = None,
                 locate_threads: int = 1) -> str:
    """Analyse ``scene`` into the open (writable) HDF5 file ``f``; returns the summary text.

    ``steps`` is the plan (:func:`pipeline.run.planner.plan`); ``previous`` the output whose reusable stages
    it names.  The file may be on disk or in memory (batch workers return the bytes to the parent).
    ``frames``: the scene's frames already being decoded (:func:`early_frames`); the caller closes it.
    ``locate_threads``: threads locating a slice's frames (1 where processes run scenes side by side).
    """
    from pipeline.store.writer import write_root_attrs
    from pipeline.run.planner import plan

    source = frames.source if frames is not None else None
    scene, fps_source = resolve_fps(scene, source)
    steps = steps if steps is not None else plan(scene, Path("/nonexistent"), update=False)
    if scene.scene.kind == "slice":
        from pipeline.slice.slice_stage import NoFlowError

        try:
            groups, timing, summary, digests = run_slice(scene, f, progress, steps, previous, frames, locate_threads)
        except NoFlowError as exc:
            write_no_fit(f, scene, fps_source, source, exc)
            raise
        f.attrs["fit_status"] = "ok"
    else:
        from pipeline.drum.drum_stage import analyse_drum, write_drum

        result = analyse_drum(scene, progress=progress, frames=frames)
        groups = write_drum(f, result)
        write_closure_systematics(f["closures"], result.closures)
        timing = dict(result.timing)
        digests = {}
        summary = result.summary() if hasattr(result, "summary") else "drum scene analysed"
    t = f.create_group("timing")
    for k, v in timing.items():
        t.attrs[k] = float(v)
    t.attrs["units"] = "s"
    groups.append("timing")
    if scene.scene.kind == "slice":
        write_frames_info(f, scene, fps_source, source)
        groups.append("frames")
    write_stages(f, steps, timing, digests)
    write_root_attrs(f, config_text=scene.text, config_hash=scene.hash, source=str(scene.frames_path),
                     products=groups)
    return summary


FIT_NOT_POSSIBLE = "not possible"
"""The root attr ``fit_status`` of a slice output stored without a fit (``"ok"`` with one)."""


def write_no_fit(f, scene: Scene, fps_source: str, source, exc: Exception) -> None:
    """Finish an output whose slice fit was not possible: the frames info and root attrs, with
    ``fit_status`` = :data:`FIT_NOT_POSSIBLE` and ``fit_problem`` the one-line reason; its
    products are the groups already written (features, tracks)."""
    from pipeline.store.writer import write_root_attrs

    groups = list(getattr(exc, "stored_groups", ()))
    write_frames_info(f, scene, fps_source, source)
    write_root_attrs(f, config_text=scene.text, config_hash=scene.hash, source=str(scene.frames_path),
                     products=groups + ["frames"])
    f.attrs["fit_status"] = FIT_NOT_POSSIBLE
    f.attrs["fit_problem"] = str(exc)


def run_scene(scene: Scene, out: str | Path, *, force: bool = False, progress: bool = False,
              update: bool = False) -> str:
    """Analyse ``scene`` and write ``out`` atomically; returns the printed summary.

    ``update``: reuse the stages of an existing ``out`` whose inputs and settings are unchanged
    and whose stored data verify against their checksums (the file is still rewritten
    atomically).  An update rewrites only an output of the same scene (the same kind and frames,
    :func:`pipeline.run.planner.scene_identity`); any other file at ``out`` is refused unless
    ``force``.  "Up to date" means every stage is reused and the stored config has the same
    values (:func:`pipeline.run.planner.values_hash`: ``3`` and ``3.0`` alike).  The update
    replaces ``out`` only if it is still the file read (a concurrent rewrite is refused).  A
    scene's frames are decoded from the start (:func:`early_frames`), and a slice's located in
    :data:`LOCATE_THREADS` threads.

    Raises
    ------
    InputError
        ``out`` exists (without ``force`` or ``update``), is not an output of this scene (with
        ``update``), or a stage to recompute lacks its frames.
    pipeline.slice.slice_stage.NoFlowError
        A slice scene without a flowing layer to fit (too few tracks, no drift, no velocity
        gradient): ``out`` is still written, with the features and tracks found and root attr
        ``fit_status`` = ``"not possible"``; the message is one line with the numbers.
    """
    import os

    from pipeline.store.writer import check_target

    out = Path(out)
    update = update and out.exists()
    if not update:
        out = check_target(out, force)
    # decode from now on, while the analysis is imported (an update may reuse the frames' stage)
    frames = None if update else early_frames(scene)
    try:
        from pipeline.store.writer import atomic_h5
        from pipeline.run.planner import FRAME_STAGES, plan

        replaces = None
        if update:
            replaces = os.stat(out)
        steps = plan(scene, out, update, force=force)
        if update:
            for s in steps:
                if s.unverified:
                    log.warning(f"warning: {out}: stage {s.stage} is recomputed: {s.reason}")
            if all(s.action in ("reuse", "skip") for s in steps) and stored_values_match(out, scene):
                return f"{out}: up to date (nothing to recompute)"
            track = [s for s in steps if s.stage in FRAME_STAGES and s.action == "run" and scene.scene.kind == "slice"]
            if track and not Path(scene.frames_path).exists():
                raise InputError(f"{out}: stage {track[0].stage} must be recomputed ({track[0].reason}) but its frames "
                                 f"{scene.frames_path} are not there")
            if track:
                frames = early_frames(scene)
        from pipeline.slice.slice_stage import NoFlowError

        no_fit = None
        with atomic_h5(out, force, replaces=replaces) as f:
            try:
                summary = analyse_into(scene, f, progress=progress, steps=steps, previous=out if update else None,
                                       frames=frames, locate_threads=LOCATE_THREADS)
            except NoFlowError as exc:  # published without a fit, then reported
                no_fit = exc
    finally:
        if frames is not None:
            frames.close()
    if no_fit is not None:
        kept = [f"/{g}" for g in no_fit.stored_groups] or ["no features or tracks"]
        error = NoFlowError(f"{no_fit}; {out} written with {' and '.join(kept)}, fit_status '{FIT_NOT_POSSIBLE}'")
        error.stored_groups = no_fit.stored_groups
        raise error
    reused = [s.stage for s in steps if s.action == "reuse"]
    return summary + (f"\nreused: {', '.join(reused)}" if reused else "") + f"\nwritten {out}"


def stored_values_match(out: Path, scene: Scene) -> bool:
    """Whether the config stored in ``out`` has the values of ``scene``'s config
    (:func:`pipeline.run.planner.same_values`)."""
    import h5py

    from pipeline.run.planner import same_values

    try:
        with h5py.File(out, "r") as f:
            text = f.attrs.get("config", "")
    except OSError:
        return False
    return same_values(scene, text.decode() if isinstance(text, bytes) else str(text))
