"""Synthetic elementary-slice movies rendered from the model, with their ground truth.

The scene (section IV of the paper): a quasi-2D packing of beads of diameter d seen through the
glass.  In flow coordinates (x along the flow, z out of the pile, z = 0 at the free surface) the
flowing layer of thickness R moves with

    v_x(z) = gamma_dot (z + R) + v_c               for -R <= z <= 0,
    v_x(z) = v_c exp((z + R) / lambda_creep)        below (creep),

plus random velocity fluctuations.  Beads sit in rows (the layer dilated, the bed nearly
hexagonal); each row carries front beads (against the glass: bright, large highlights) and back
beads (dimmer, smaller highlights, ~d/2 to the side, seen only in part: the porthole effect).  Beads
hop in and out of view, and a back bead is hidden while a front bead covers its centre (the
porthole rule of appendix A); highlights are motion-blurred over the shutter; illumination is uneven and
the camera adds noise.  If ``[drum] omega_rpm`` and ``centre_px`` are given, the bed (z < -R) also
turns rigidly about the drum axis (the layer's velocities are lab-frame velocities).

The free surface is the top of the topmost beads: the top row's centres sit d/2 below z = 0 (their
fluctuations reflected there, as under a lid), so the density of bead centres steps from its layer value to zero at z = -d/2, and the pipeline's
definition (z = 0 lies d/2 above the height where that density falls to half its mean in the
layer) reads z = 0 here, as it does on the independent renderer's disordered packing.

:class:`SliceMovie` yields each frame with its ground truth; :func:`render` writes a movie folder
(``frames/frame_NNNNN.png``, ``scene.toml`` and ``truth.h5``, laid out as :mod:`synthetic.movie` says).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import cv2
import h5py
import numpy as np

from closures.params import check_params, param

from synthetic.movie import RenderError
from synthetic.movie import MovieScene, from_table, write_dataset, write_scene_toml
from synthetic.spots import camera, draw_spots, illumination_field


@dataclass(frozen=True, kw_only=True)
class SliceRender:
    """The ``[render]`` table of a slice scene: the model and the camera.

    The parameters are keyword-only; their names are the ``[render]`` keys, and a value out of
    range raises :class:`~synthetic.movie.RenderError`.  Lengths on the glass are in mm, in the
    image in px; grey levels are those of an 8-bit frame.

    Parameters
    ----------
    seed : int
        Random seed (packing, fluctuations, hops, noise), >= 0; default 0.
    n_frames : int
        Frames to render, >= 1 (a run needs at least two); default 300.
    width_px, height_px : int
        Frame size (px), >= 32; default 480 x 234.
    theta_deg : float
        Slope of the layer (deg), in [0, 80]; default 35.
    flow_direction : {1, -1}
        +1: the flow goes towards increasing column; -1 the other way.
    gamma_dot_per_s : float
        Shear rate in the layer (1/s), > 0; default 34.
    R_mm : float
        Layer thickness R (mm), > 0; default 12.
    lambda_creep_mm : float
        Creep decay length below the layer (mm), > 0; default 7.6.
    v_creep_mm_per_s : float
        Creep velocity v_c at the interface z = -R (mm/s), >= 0; default 3.
    surface_row_px : float
        Image row (px) where the free surface crosses the centre column; default 80.
    layer_row_spacing_d : float
        Row spacing in the layer (bead diameters), >= 0.87; default 1.1.
    layer_gap_d, bed_gap_d : float
        Mean extra gap between front beads of a layer row and of a bed row (bead diameters),
        >= 0; defaults 0.25 and 0.04.
    back_visible : float
        Fraction of back beads seen through the glass (1), in [0, 1]; default 0.2.
    fluct_mm_per_s : float
        RMS velocity fluctuation at the surface (mm/s), >= 0; default 20.
    fluct_frames : float
        Correlation time of the fluctuations (frames), > 0; default 3.
    hop_per_s : float
        Rate at which a layer bead hops out of view (1/s), >= 0; default 4.
    hidden_frames : float
        Mean time a hopped bead stays hidden (frames), > 0; default 15.
    peak_grey : float
        Peak grey level of a front highlight, > 0; default 150.
    back_brightness : float
        Brightness of back highlights relative to front ones (1), in (0, 1]; default 0.6.
    brightness_spread : float
        Relative RMS spread of bead brightness (1), in [0, 0.5]; default 0.12.
    sigma_px : float
        Gaussian width of a front highlight (px), in (0.3, 3]; default 1.35.
    background_grey : float
        Dark background level (grey levels), >= 0; default 18.
    illumination : float
        Strength of the uneven illumination (relative), in [0, 0.8]; default 0.35.
    noise_grey : float
        Camera read noise RMS (grey levels), >= 0; default 2.
    shutter_s : float
        Exposure time (s), >= 0, over which highlights are motion-blurred; default 1e-4.
    bit_depth : {8, 16}
        PNG bit depth; default 8.

    Examples
    --------
    >>> p = SliceRender(R_mm=10.0)
    >>> p.R_mm, p.gamma_dot_per_s
    (10.0, 34.0)
    """

    seed: int = param(0, doc="random seed", min=0)
    n_frames: int = param(300, doc="frames to render (a run needs at least two; one frame serves tests of a single frame)", min=1)
    width_px: int = param(480, doc="frame width (px)", min=32)
    height_px: int = param(234, doc="frame height (px)", min=32)
    theta_deg: float = param(35.0, doc="slope of the layer (deg)", min=0, max=80)
    flow_direction: int = param(1, doc="+1 flow towards increasing column, -1 the other way", choices=(1, -1))
    gamma_dot_per_s: float = param(34.0, doc="shear rate in the layer (1/s)", gt=0)
    R_mm: float = param(12.0, doc="layer thickness (mm)", gt=0)
    lambda_creep_mm: float = param(7.6, doc="creep decay length (mm)", gt=0)
    v_creep_mm_per_s: float = param(3.0, doc="creep velocity at the interface (mm/s)", min=0)
    surface_row_px: float = param(80.0, doc="image row where the free surface crosses the centre column")
    layer_row_spacing_d: float = param(1.1, doc="row spacing in the layer (bead diameters)", min=0.87)
    layer_gap_d: float = param(0.25, doc="mean extra gap between front beads of a layer row (d)", min=0)
    bed_gap_d: float = param(0.04, doc="mean extra gap between front beads of a bed row (d)", min=0)
    back_visible: float = param(0.2, doc="fraction of back beads seen through the glass", min=0, max=1)
    fluct_mm_per_s: float = param(20.0, doc="RMS velocity fluctuation at the surface (mm/s)", min=0)
    fluct_frames: float = param(3.0, doc="correlation time of the fluctuations (frames)", gt=0)
    hop_per_s: float = param(4.0, doc="rate at which a layer bead hops out of view (1/s)", min=0)
    hidden_frames: float = param(15.0, doc="mean time a hopped bead stays hidden (frames)", gt=0)
    peak_grey: float = param(150.0, doc="peak grey level of a front highlight", gt=0)
    back_brightness: float = param(0.6, doc="brightness of back highlights relative to front ones", gt=0, max=1)
    brightness_spread: float = param(0.12, doc="relative RMS spread of bead brightness", min=0, max=0.5)
    sigma_px: float = param(1.35, doc="Gaussian width of a front highlight (px)", gt=0.3, max=3)
    background_grey: float = param(18.0, doc="dark background level", min=0)
    illumination: float = param(0.35, doc="strength of the uneven illumination (relative)", min=0, max=0.8)
    noise_grey: float = param(2.0, doc="camera read noise RMS (grey levels)", min=0)
    shutter_s: float = param(1e-4, doc="exposure time (s)", min=0)
    bit_depth: int = param(8, doc="8 or 16 bit PNG", choices=(8, 16))

    def __post_init__(self):
        check_params(self, "render", RenderError)


def model_velocity(z_mm: np.ndarray, p: SliceRender) -> np.ndarray:
    """The model's mean v_x(z) (mm/s), z from the free surface (negative into the pile)."""
    z = np.asarray(z_mm, float)
    layer = p.gamma_dot_per_s * (z + p.R_mm) + p.v_creep_mm_per_s
    creep = p.v_creep_mm_per_s * np.exp((z + p.R_mm) / p.lambda_creep_mm)
    return np.where(z >= -p.R_mm, layer, creep)


@dataclass(frozen=True)
class Packing:
    """Beads of the slice in flow coordinates at t = 0 (all arrays (n,))."""

    x0_mm: np.ndarray      # position along the flow at t = 0
    z_mm: np.ndarray       # row height (from the free surface)
    u_mm_per_s: np.ndarray  # mean velocity of the bead's row
    front: np.ndarray      # True: against the glass
    bed: np.ndarray        # True: below the layer (turns with the drum)
    x_range: tuple[float, float]  # periodic domain along x


def flow_axes(theta_deg: float, direction: int) -> tuple[np.ndarray, np.ndarray]:
    """Unit vectors e_x (along the flow) and e_z (out of the pile) in lab (X right, Y up) coordinates."""
    th = math.radians(theta_deg)
    ex = np.array([direction * math.cos(th), -math.sin(th)])
    ez = np.array([direction * math.sin(th), math.cos(th)])
    return ex, ez


def frame_origin_mm(p: SliceRender, px: float) -> np.ndarray:
    """Lab position (X, Y up, mm) of the free surface point at the frame's centre column."""
    return np.array([(p.width_px - 1) / 2 * px, -p.surface_row_px * px])


def build_packing(p: SliceRender, d: float, px: float, rng: np.random.Generator) -> Packing:
    """Rows of beads covering the frame (rotated into flow coordinates) with a margin."""
    ex, ez = flow_axes(p.theta_deg, p.flow_direction)
    o = frame_origin_mm(p, px)
    corners = np.array([[c * px, -r * px] for c in (-0.5, p.width_px - 0.5) for r in (-0.5, p.height_px - 0.5)]) - o
    xs, zs = corners @ ex, corners @ ez
    x_lo, x_hi = xs.min() - 4 * d, xs.max() + 4 * d
    z_lo = zs.min() - 2 * d
    a_layer = p.layer_row_spacing_d * d
    a_bed = math.sqrt(3) / 2 * d
    rows = []
    z = -d / 2  # the top row's centres: the tops of its beads are the free surface
    while z > z_lo:
        rows.append(z)
        z -= a_layer if z - a_layer > -p.R_mm else a_bed
    length = x_hi - x_lo
    x0, zz, front, bed = [], [], [], []
    for k, zr in enumerate(rows):
        in_bed = zr < -p.R_mm
        gap = p.bed_gap_d if in_bed else p.layer_gap_d
        n = int(length / (d * (1 + gap)))
        steps = d * (1 + rng.exponential(gap, n)) if gap > 0 else np.full(n, d)
        steps *= length / steps.sum()  # the row closes on itself over the periodic domain
        phase = (0.5 * d * (k % 2)) if in_bed else rng.uniform(0, d)
        xf = x_lo + phase + np.concatenate([[0.0], np.cumsum(steps)[:-1]])
        # back beads sit in the hollows between front beads, half a row lower
        xb = xf + steps / 2 + rng.uniform(-0.08, 0.08, n) * d
        back = rng.random(n) < p.back_visible
        drop = (a_layer if zr - a_layer > -p.R_mm else a_bed) / 3
        for xv, zv, fr in ((xf, zr, True), (xb[back], zr - drop, False)):
            x0.append(xv)
            zz.append(np.full(xv.size, zv))
            front.append(np.full(xv.size, fr))
            bed.append(np.full(xv.size, zv < -p.R_mm))  # a bead below -R is in the bed
    zz = np.concatenate(zz)
    return Packing(np.concatenate(x0), zz, model_velocity(zz, p), np.concatenate(front), np.concatenate(bed),
                   (x_lo, x_hi))


POSITION_RELAX_FRAMES = 20.0  # position fluctuations relax back to the row over ~20 frames


def height_fluctuation_mm(fluct_mm_per_s: np.ndarray, fps: float, fluct_frames: float,
                          relax_frames: float) -> np.ndarray:
    """Stationary RMS (mm) of a bead's position fluctuation about its row.

    Per frame xi <- c xi + dv dt with c = 1 - 1/relax_frames, and dv an AR(1) velocity of RMS
    ``fluct_mm_per_s`` and coefficient a = exp(-1/fluct_frames):
    Var(xi) = dt^2 s^2 (1 + a c) / ((1 - c^2)(1 - a c)).
    """
    c, a, dt = 1 - 1 / relax_frames, math.exp(-1 / fluct_frames), 1 / fps
    return np.asarray(fluct_mm_per_s) * dt * math.sqrt((1 + a * c) / ((1 - c * c) * (1 - a * c)))


def reflected_mean_mm(z_mm: np.ndarray, sigma_mm: np.ndarray, lid_mm: float) -> np.ndarray:
    """Mean of N(z, sigma^2) reflected at ``lid_mm`` (values above it mirrored below it)."""
    from scipy.stats import norm

    z, s = np.asarray(z_mm, float), np.maximum(np.asarray(sigma_mm, float), 1e-12)
    u = (z - lid_mm) / s
    excess = (z - lid_mm) * norm.cdf(u) + s * norm.pdf(u)  # E[(Z - lid)+]
    return z - 2 * excess


class SliceMovie:
    """Frame-by-frame rendering of a slice movie (deterministic for a seed; memory flat).

    Iterate to get ``(image, truth)`` per frame: ``image`` is a (height_px, width_px) uint8 array
    (uint16 for ``bit_depth = 16``); ``truth`` is a dict of (n,) arrays for every bead of the
    packing: ``id`` (a bead that wraps around the periodic domain gets a new one), ``x_px``,
    ``y_px`` (its centre in the image, px), ``visible`` (drawn in this frame), ``front`` (against
    the glass) and ``z_mm`` (height from the free surface, negative into the pile, mm).

    Parameters
    ----------
    p : SliceRender
        The model and the camera.
    fps : float
        Frame rate (Hz).
    pixel_size_mm : float
        Size of one pixel on the glass (mm/px).
    diameter_mm : float
        Bead diameter d (mm).
    omega_rpm : float or None
        Drum rotation speed (rpm); with ``centre_px`` the bed turns rigidly about the axis.
    centre_px : tuple of float or None
        Drum axis in image pixels (column, row).

    Examples
    --------
    >>> movie = SliceMovie(SliceRender(n_frames=2, width_px=64, height_px=48, surface_row_px=10.0),
    ...                    fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)
    >>> frames = list(movie)
    >>> frames[0][0].shape, sorted(frames[0][1])
    ((48, 64), ['front', 'id', 'visible', 'x_px', 'y_px', 'z_mm'])
    """

    def __init__(self, p: SliceRender, *, fps: float, pixel_size_mm: float, diameter_mm: float,
                 omega_rpm: float | None = None, centre_px: tuple[float, float] | None = None):
        self.p, self.fps, self.px, self.d = p, fps, pixel_size_mm, diameter_mm
        self.rng = np.random.default_rng(p.seed)
        self.pack = build_packing(p, diameter_mm, pixel_size_mm, self.rng)
        n = self.pack.z_mm.size
        self.n = n
        self.ex, self.ez = flow_axes(p.theta_deg, p.flow_direction)
        self.origin = frame_origin_mm(p, pixel_size_mm)
        self.gain = illumination_field((p.height_px, p.width_px), p.illumination)
        rel = np.clip(self.pack.u_mm_per_s / model_velocity(np.array([0.0]), p)[0], 0.0, 1.0)
        self.fluct_rms = p.fluct_mm_per_s * rel
        # the lid reflects the top row's height fluctuations and so lowers its mean height: those
        # beads move with the model's velocity at their mean height, as every other bead does
        sigma_z = height_fluctuation_mm(self.fluct_rms, fps, p.fluct_frames, POSITION_RELAX_FRAMES)
        z_mean = reflected_mean_mm(self.pack.z_mm, sigma_z, -diameter_mm / 2)
        self.pack = replace(self.pack, u_mm_per_s=model_velocity(z_mean, p))
        self.dv = self.rng.normal(0, 1, (n, 2)) * self.fluct_rms[:, None]
        self.xi = self.rng.normal(0, 1, (n, 2)) * sigma_z[:, None]  # fluctuations start in their steady state
        bright = np.where(self.pack.front, 1.0, p.back_brightness)
        self.amp = p.peak_grey * bright * np.clip(1 + p.brightness_spread * self.rng.normal(0, 1, n), 0.5, 1.3)
        self.sigma = p.sigma_px * np.where(self.pack.front, 1.0, 0.85)
        self.visible = np.ones(n, bool)
        self.hop = p.hop_per_s / fps * rel  # layer beads hop, the bed hardly
        self.omega = 0.0 if omega_rpm is None else omega_rpm * 2 * math.pi / 60
        self.centre_mm = None if centre_px is None else np.array([centre_px[0] * pixel_size_mm, -centre_px[1] * pixel_size_mm])

    def height_mm(self, xi: np.ndarray) -> np.ndarray:
        """(n,) heights z (mm) of the centres: row height plus fluctuation, reflected at the lid
        z = -d/2, so no centre rises above it and the bead tops never cross the free surface."""
        z = self.pack.z_mm + xi[:, 1]
        lid = -self.d / 2
        return np.where(z > lid, 2 * lid - z, z)

    def positions_mm(self, t_s: float, xi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Lab positions (n, 2) (X right, Y up, mm) at time t and the wrap count of each bead."""
        pk = self.pack
        x_lo, x_hi = pk.x_range
        length = x_hi - x_lo
        xu = pk.x0_mm + pk.u_mm_per_s * t_s + xi[:, 0] - x_lo
        wraps = np.floor(xu / length)
        x = x_lo + xu - wraps * length
        z = self.height_mm(xi)
        lab = self.origin + x[:, None] * self.ex + z[:, None] * self.ez
        if self.omega and self.centre_mm is not None:
            a = self.omega * t_s
            c, s = math.cos(a), math.sin(a)
            rel = lab[pk.bed] - self.centre_mm
            lab[pk.bed] = self.centre_mm + np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], 1)
        return lab, wraps.astype(np.int64)

    def hidden_behind(self, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
        """Back beads whose centre a front bead covers (the porthole rule of appendix A): the
        centre seen through the glass within d/2 of a front bead's centre."""
        from scipy.spatial import cKDTree

        front = self.pack.front
        hidden = np.zeros(self.n, bool)
        back = np.flatnonzero(~front)
        if back.size and front.any():
            d, _ = cKDTree(np.stack([x_px[front], y_px[front]], 1)).query(
                np.stack([x_px[back], y_px[back]], 1), distance_upper_bound=self.d / self.px / 2)
            hidden[back] = np.isfinite(d)
        return hidden

    def __iter__(self):
        p, dt = self.p, 1.0 / self.fps
        a = math.exp(-1.0 / p.fluct_frames)
        relax = 1.0 / POSITION_RELAX_FRAMES  # beads stay in their rows
        for k in range(p.n_frames):
            t = k * dt
            lab, wraps = self.positions_mm(t, self.xi)
            if p.shutter_s > 0:
                ahead, _ = self.positions_mm(t + p.shutter_s / 2, self.xi + self.dv * p.shutter_s / 2)
                behind, _ = self.positions_mm(t - p.shutter_s / 2, self.xi - self.dv * p.shutter_s / 2)
                blur = ((ahead - behind)[:, 0] / self.px, -(ahead - behind)[:, 1] / self.px)
            else:
                blur = None
            x_px = lab[:, 0] / self.px
            y_px = -lab[:, 1] / self.px
            show = self.visible & ~self.hidden_behind(x_px, y_px)
            signal = draw_spots((p.height_px, p.width_px), x_px[show], y_px[show], self.amp[show], self.sigma[show],
                                None if blur is None else (blur[0][show], blur[1][show]))
            image = camera(signal, self.gain, p.background_grey, p.noise_grey, self.rng, p.bit_depth)
            truth = {"id": np.arange(self.n) + self.n * wraps, "x_px": x_px, "y_px": y_px,
                     "visible": show, "front": self.pack.front, "z_mm": self.height_mm(self.xi)}
            yield image, truth
            # advance the fluctuations (OU velocity, relaxing position) and the hopping
            self.xi = self.xi * (1 - relax) + self.dv * dt
            self.dv = a * self.dv + math.sqrt(1 - a * a) * self.rng.normal(0, 1, (self.n, 2)) * self.fluct_rms[:, None]
            flip_out = self.visible & (self.rng.random(self.n) < self.hop)
            flip_in = ~self.visible & (self.rng.random(self.n) < 1.0 / p.hidden_frames)
            self.visible = (self.visible & ~flip_out) | flip_in


def in_frame(x_px: np.ndarray, y_px: np.ndarray, shape: tuple[int, int], margin: float) -> np.ndarray:
    """True for centres at least ``margin`` px inside the frame (beads not cut by the border)."""
    rows, cols = shape
    return (x_px >= margin - 0.5) & (x_px <= cols - 0.5 - margin) & (y_px >= margin - 0.5) & (y_px <= rows - 0.5 - margin)


def render_params(doc: dict) -> SliceRender:
    """The ``[render]`` table of a slice scene's TOML data, validated."""
    return from_table(SliceRender, doc.get("render"), "render")


def render(doc: dict, out_dir: Path, progress: bool = False) -> Path:
    """Render the slice scene ``doc`` (TOML data with a ``[render]`` table) into ``out_dir``.

    Writes ``out_dir/frames/frame_NNNNN.png``, ``out_dir/scene.toml`` (the scene, frames = "frames")
    and ``out_dir/truth.h5`` (``/beads`` columns frame, id, x_px, y_px, visible, front, z_mm; the
    model profile ``/profile/z_mm``, ``vx_mm_per_s``; attrs: every render parameter).  Returns the
    path of ``scene.toml``.

    Parameters
    ----------
    doc : dict
        Scene TOML data: ``[scene]`` with ``kind = "slice"``, ``fps`` (Hz) and ``pixel_size_mm``
        (mm/px), ``[beads] diameter_mm`` (mm), optionally ``[drum]`` ``omega_rpm`` (rpm) and
        ``centre_px`` (px), and a ``[render]`` table (:class:`SliceRender`).
    out_dir : Path
        The movie folder (created if needed; existing frames of the same names are overwritten).
    progress : bool
        Show a progress bar.

    Returns
    -------
    Path
        ``out_dir/scene.toml``, ready for ``drumflow run``.

    Raises
    ------
    RenderError
        If the scene is not a slice, lacks a required key, or a ``[render]`` value is unknown or
        out of range.

    Examples
    --------
    >>> import tempfile
    >>> doc = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227}, "beads": {"diameter_mm": 3.0},
    ...        "render": {"n_frames": 2, "width_px": 64, "height_px": 48, "surface_row_px": 10.0}}
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     render(doc, Path(tmp)).name
    'scene.toml'
    """
    from tqdm import tqdm

    scene = MovieScene.from_doc(doc)
    if scene.kind != "slice":
        raise RenderError("render: scene.kind must be \"slice\" for the slice renderer")
    p = render_params(doc)
    out_dir = Path(out_dir)
    frames = out_dir / "frames"
    frames.mkdir(parents=True, exist_ok=True)
    movie = SliceMovie(p, fps=scene.fps, pixel_size_mm=scene.pixel_size_mm, diameter_mm=scene.diameter_mm,
                       omega_rpm=scene.omega_rpm, centre_px=scene.centre_px)
    columns = {"frame": ("i4", "1"), "id": ("i8", "1"), "x_px": ("f8", "px"), "y_px": ("f8", "px"),
               "visible": ("u1", "1"), "front": ("u1", "1"), "z_mm": ("f4", "mm")}
    with h5py.File(out_dir / "truth.h5", "w") as f:
        g = f.create_group("beads")
        chunk = max(1024, min(65536, movie.n * 8))
        for name, (dtype, units) in columns.items():  # appended frame by frame: memory stays flat
            ds = g.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(chunk,),
                                  compression="gzip", compression_opts=1, shuffle=True)
            ds.attrs["units"] = units
        rows = 0
        for k, (image, truth) in enumerate(tqdm(movie, total=p.n_frames, disable=not progress, desc="render")):
            cv2.imwrite(str(frames / f"frame_{k:05d}.png"), image)
            truth = dict(truth, frame=np.full(movie.n, k, np.int32))
            for name in columns:
                ds = g[name]
                ds.resize((rows + movie.n,))
                ds[rows:] = truth[name]
            rows += movie.n
        for key, value in asdict(p).items():
            f.attrs[key] = value
        f.attrs["diameter_mm"] = scene.diameter_mm
        f.attrs["pixel_size_mm"] = scene.pixel_size_mm
        f.attrs["fps"] = scene.fps
        z = np.linspace(-60, 0, 601)
        pg = f.create_group("profile")
        write_dataset(pg, "z_mm", z, "mm")
        write_dataset(pg, "vx_mm_per_s", model_velocity(z, p), "mm/s")
    out_doc = dict(doc)
    out_doc["scene"] = dict(doc["scene"], frames="frames")
    return write_scene_toml(out_dir / "scene.toml", out_doc)
