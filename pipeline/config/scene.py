"""The scene config: what was filmed and how to analyse it.

A scene is a TOML file of tables, each a frozen dataclass below.  ``[scene]``, ``[beads]`` and
``[drum]`` describe the experiment; ``[binarise]``, ``[locate]``, ``[track]``, ``[profile]`` and
``[output]`` tune the analysis and all have defaults.  Paths are relative to the config file.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal
from pathlib import Path

from pipeline.config.schema import ConfigText, apply_overrides, check_tables, opt, read_toml, section
from pipeline.errors import ConfigError


@dataclass(frozen=True, kw_only=True)
class SceneSection:
    kind: str = opt(doc="slice or drum", choices=("slice", "drum"))
    frames: str = opt("frames", doc="directory of frames (natural sort of names), a multipage TIFF, "
                                     "or a camera file (.cine, .mraw/.cih, .avi)")
    fps: float | None = opt(None, doc="camera frame rate (Hz); may be omitted when the camera file carries it", gt=0, max=1e8)
    pixel_size_mm: float = opt(doc="size of one pixel on the glass (mm)", gt=0, max=1e3)


@dataclass(frozen=True, kw_only=True)
class BeadsSection:
    diameter_mm: float = opt(doc="bead diameter d (mm)", gt=0, max=1e3)
    porthole_factor: float | str = opt(1.61, doc="k = rho_real / rho_view, or \"auto\" (k(rho) from the packing simulation)",
                                      gt=0, max=100)


@dataclass(frozen=True, kw_only=True)
class DrumSection:
    gap_mm: float = opt(7.0, doc="gap between the glass plates (mm)", gt=0, max=1e3)
    diameter_mm: float = opt(450.0, doc="drum diameter (mm)", gt=0, max=1e5)
    omega_rpm: float | None = opt(None, doc="rotation speed (rpm); > 0: the right side rises", min=-1e4, max=1e4)
    centre_px: tuple[float, float] | None = opt(None, doc="drum axis in image pixels [COL, ROW]; may lie outside the frame",
                                                min=-1e7, max=1e7)


@dataclass(frozen=True, kw_only=True)
class BinariseSection:
    method: str = opt("auto", doc="auto (Otsu lowered to keep dim beads), otsu, fixed or adaptive",
                      choices=("auto", "otsu", "fixed", "adaptive"))
    threshold: float | None = opt(None, doc="grey level for method = fixed (after background removal)", min=0, max=1e6)
    invert: bool | Literal["auto"] = opt(False, doc="dark particles on a bright background; \"auto\": decided "
                                                    "from the first frames")
    background_px: int = opt(0, doc="size of the background (top-hat) filter; 0 = 3 x the blob size", min=0, max=1024)
    block_px: int = opt(0, doc="adaptive method: neighbourhood size (odd); 0 = 4 x the blob size", min=0, max=2048)


@dataclass(frozen=True, kw_only=True)
class LocateSection:
    method: str = opt("auto", doc="centroid estimator: auto (gaussian below 8 px, disc from 8 px, dense from 15 px; "
                                  "with size_px = \"auto\" the guessed one), binary, grey, gaussian, disc, dense "
                                  "(touching discs) or trackpy",
                      choices=("auto", "binary", "grey", "gaussian", "disc", "dense", "trackpy"))
    size_px: float | Literal["auto"] = opt(5.0, doc="typical blob (highlight, particle) diameter (px); \"auto\": "
                                                    "from the first frames", gt=0, max=300)
    min_area_px: int = opt(0, doc="smallest blob kept (px); 0 = size_px^2 / 10, at least 2", min=0, max=10**8)
    max_area_px: int = opt(0, doc="largest blob kept (px); 0 = 4 size_px^2 (not applied by disc)", min=0, max=10**8)
    noise_px: float = opt(1.0, doc="disc: width (sigma) of the Gaussian noise filter of the band-pass (px); 0 = none",
                          min=0, max=100)
    crop: bool = opt(True, doc="locate only where the previous window had beads (+ 2 d): skip the empty area "
                               "above the free surface")


@dataclass(frozen=True, kw_only=True)
class TrackSection:
    window: int = opt(10, doc="frames per disjoint tracking window", min=3, max=10_000)
    min_length: int = opt(5, doc="shortest track kept (frames)", min=2, max=10_000)
    stride: int = opt(1, doc="use one window in STRIDE", min=1, max=10**6)
    search_px: float = opt(0.0, doc="largest displacement per frame (px); 0 = d/2 (the paper's f_s d/2)", min=0,
                           max=1e4)
    tolerance_px: float = opt(0.0, doc="largest distance from the predicted position (px); 0 = d/6", min=0, max=1e4)
    predict: str = opt("auto", doc="where a bead's first step is searched: previous (around the bead, the paper's), "
                                   "field (around bead + the window's displacement field, for beads moving more than "
                                   "half a spacing per frame; search_px is then the field's uncertainty), off (= previous), "
                                   "auto (previous if it links the first window well, else the one linking more)",
                       choices=("auto", "off", "previous", "field"))
    field_tile_px: int = opt(64, doc="tile of the displacement field (px); measures up to half of it per frame",
                             min=8, max=4096)


@dataclass(frozen=True, kw_only=True)
class PrepareSection:
    """Frame preparation for real footage (pipeline.slice.prepare); every step off by default."""
    roi: str | dict | None = opt(None, doc="region of interest: a mask file (image, non-zero = inside; .mat; .npy), "
                                           "{polygon_px = [[x, y], ...]} or {circle_px = [cx, cy, r]}")
    background: str = opt("none", doc="none, or median: subtract the per-pixel median of background_frames frames",
                          choices=("none", "median"))
    background_frames: int = opt(50, doc="frames spread over the movie for the background, gain reference and dead pixels",
                                 min=3, max=100_000)
    flat_field_px: float = opt(0.0, doc="> 0: divide by the low-pass (sigma, px) of the median frame (uneven lighting)",
                               min=0, max=1e5)
    gain: str = opt("none", doc="none, or per_frame: divide each frame by its median / the reference median (flicker)",
                    choices=("none", "per_frame"))
    dead_pixels: str | list | None = opt(None, doc="\"auto\" (pixels stuck over the background frames) or a list of "
                                                   "[x, y] pixels, replaced by their neighbours' median")
    timestamps: str | None = opt(None, doc="frame times for uneven intervals: a file (one time in s per line, or "
                                           "frame, time) or \"camera\" (the camera file's own); track velocities are "
                                           "fitted against them")


@dataclass(frozen=True, kw_only=True)
class ProfileSection:
    layer_mm: float = opt(0.0, doc="layer width (mm); 0 = one bead diameter (narrower layers: see the memory budget)",
                          min=0, max=1e4)
    frame_fraction: float = opt(1.0, doc="fraction of the frames used for the profiles (one window in 10^6 at least)",
                                min=1e-6, max=1)


@dataclass(frozen=True, kw_only=True)
class OutputSection:
    features: bool = opt(True, doc="store every located bead in /features")
    tracks: bool = opt(True, doc="store every track point in /tracks")
    overlay: bool = opt(True, doc="drumflow run of a slice scene: write OUT.overlay.png beside OUT.h5, frame 0 with "
                                  "its detections and the tracks of the first window, to check by eye")


@dataclass(frozen=True, kw_only=True)
class InterfacesSection:
    """Whole-drum interface extraction (section V); extended by the drum stage."""
    burst_frames: int = opt(25, doc="frames per burst of differenced, binarised frames", min=2, max=10_000)
    bursts: int = opt(20, doc="bursts averaged into H(X), S(X)", min=1, max=10**6)
    lag_frames: int = opt(0, doc="frame i is compared with frame i - lag_frames; 0 = 8 x sqrt(3 rpm / |omega|) x fps / 250 Hz", min=0, max=10**6)
    threshold: float = opt(0.0, doc="grey-level change that flags a pixel; 0 = 6 noise sigmas (at least 15 % of a highlight)", min=0, max=1e6)
    tolerance_px: int = opt(0, doc="compare with the brightest pixel within this distance in the other frame", min=0, max=3)
    closing_px: int = opt(0, doc="diameter of the dilation-erosion disc (px); 0 = 3 bead diameters", min=0, max=4096)
    rim_margin_px: float = opt(0.0, doc="pixels this close to the rim are not analysed; 0 = one bead diameter", min=0, max=1e5)
    highlight_radius_px: float = opt(0.0, doc="reach of a flagged highlight beyond its bead centre (px); 0 = measured", min=0, max=1e4)
    compensate_rotation: bool = opt(True, doc="turn frame i - lag back with the drum before differencing")
    min_bursts: int = opt(0, doc="bursts a profile point needs; 0 = half of them", min=0, max=10**6)
    smoothing: float | str = opt("gcv", doc="smoothing of H and S for appendix C: \"gcv\" or a penalty weight", min=0, max=1e12)
    max_theta_std_deg: float = opt(3.0, doc="appendix C: points whose slope is less certain than this are not valid (deg)", gt=0, max=90)
    velocity_pairs: int = opt(128, doc="frame pairs whose beads are tracked to place H at the zero of the layer's velocity profile; 0 = H is the flagged region's lower edge", min=0, max=10**6)
    velocity_block_d: float = opt(8.0, doc="width along X of each velocity profile that places H (bead diameters)", gt=0, max=10**4)


@dataclass(frozen=True, kw_only=True)
class ClosureSection:
    """Where the closure fit takes gamma_dot from (a slice result or a value)."""
    slice: str | None = opt(None, doc="a slice result (HDF5) giving gamma_dot")
    gamma_dot_per_s: float | None = opt(None, doc="the shear rate, if no slice result is given", gt=0, max=1e6)
    slope_tol_deg: float = opt(1.5, doc="slope tolerance of the constant-slope range L_Omega (deg)", gt=0, max=90)
    bin_deg: float = opt(1.0, doc="target width of the F1/F2 fit's slope bins, chosen from the data (deg)", gt=0, max=90)
    n_boot: int = opt(1000, doc="bootstrap resamples of the closure intervals", min=10, max=10**6)
    seed: int = opt(0, doc="bootstrap seed", min=0, max=2**63 - 1)


@dataclass(frozen=True, kw_only=True)
class ViewSection:
    """One view of a two-half drum scene (``[[views]]``): its frames and its axis position."""
    frames: str = opt(doc="directory of frames or a multipage TIFF (relative to the config)")
    centre_px: tuple[float, float] | None = opt(None, doc="drum axis in this view's pixels [COL, ROW]; found from the rim if omitted")
    name: str = opt("", doc="a label for messages (e.g. left, right)")


def scene_views(scene: "Scene") -> list[ViewSection]:
    """The ``[[views]]`` of a drum scene, validated; empty for a single-view scene."""
    views = scene.doc.get("views")
    if views is None:
        return []
    where = f"{scene.source}: " if scene.source else ""
    if not isinstance(views, list) or not views or not all(isinstance(v, dict) for v in views):
        raise ConfigError(f"{where}[[views]] must be a non-empty array of tables (frames, centre_px)")
    return [section(ViewSection, v, f"views[{i}]", source=scene.source) for i, v in enumerate(views)]


TABLES = {
    "scene": SceneSection, "beads": BeadsSection, "drum": DrumSection, "binarise": BinariseSection,
    "locate": LocateSection, "track": TrackSection, "profile": ProfileSection, "output": OutputSection,
    "interfaces": InterfacesSection, "closure": ClosureSection, "prepare": PrepareSection,
}
REQUIRED = {"scene", "beads"}
EXTRA_TABLES: set[str] = {"truth", "render", "views"}  # read by other stages / the renderer


@dataclass(frozen=True, kw_only=True)
class Scene(ConfigText):
    """A validated scene config.  ``doc`` is the raw TOML data, ``base`` the config's folder."""

    scene: SceneSection
    beads: BeadsSection
    drum: DrumSection
    binarise: BinariseSection
    locate: LocateSection
    track: TrackSection
    profile: ProfileSection
    output: OutputSection
    interfaces: InterfacesSection
    closure: ClosureSection
    prepare: PrepareSection
    doc: dict = field(repr=False)
    base: Path = Path(".")
    source: str = ""

    @property
    def frames_path(self) -> Path:
        p = Path(self.scene.frames)
        return p if p.is_absolute() else self.base / p


def scene_from_doc(doc: dict, base: Path = Path("."), source: str = "") -> Scene:
    """Validate raw TOML data as a scene."""
    check_tables(doc, set(TABLES) | EXTRA_TABLES, source=source)
    for name in REQUIRED:
        if name not in doc:
            raise ConfigError(f"{source + ': ' if source else ''}missing table [{name}]")
    parts = {name: section(cls, doc.get(name), name, source=source) for name, cls in TABLES.items()}
    pf = parts["beads"].porthole_factor
    if isinstance(pf, str) and pf != "auto":
        raise ConfigError(f"{source + ': ' if source else ''}beads.porthole_factor must be a number or \"auto\", got {pf!r}")
    if isinstance(pf, float) and not pf > 0:
        raise ConfigError(f"{source + ': ' if source else ''}beads.porthole_factor = {pf} is out of range (must be > 0)")
    if parts["binarise"].method == "fixed" and parts["binarise"].threshold is None:
        raise ConfigError(f"{source + ': ' if source else ''}binarise.threshold is required when binarise.method = \"fixed\"")
    if parts["track"].min_length > parts["track"].window:
        raise ConfigError(f"{source + ': ' if source else ''}track.min_length must not exceed track.window")
    if parts["scene"].kind == "drum" and parts["drum"].omega_rpm is not None and parts["drum"].omega_rpm == 0:
        raise ConfigError(f"{source + ': ' if source else ''}drum.omega_rpm = 0: the drum must turn for a steady surface flow")
    out = Scene(**parts, doc=doc, base=base, source=source)
    views = scene_views(out)
    if views and parts["scene"].kind != "drum":
        raise ConfigError(f"{source + ': ' if source else ''}[[views]] is for drum scenes (scene.kind = \"drum\")")
    sm = parts["interfaces"].smoothing
    if isinstance(sm, str) and sm != "gcv":
        raise ConfigError(f"{source + ': ' if source else ''}interfaces.smoothing must be \"gcv\" or a number, got {sm!r}")
    if parts["interfaces"].lag_frames >= parts["interfaces"].burst_frames:
        raise ConfigError(f"{source + ': ' if source else ''}interfaces.lag_frames must be smaller than interfaces.burst_frames")
    return out


def with_fps(scene: Scene, fps: float) -> Scene:
    """The same scene with ``scene.fps`` set (from the camera file when the config omits it)."""
    doc = {k: (dict(v) if isinstance(v, dict) else v) for k, v in scene.doc.items()}
    doc["scene"]["fps"] = float(fps)
    return scene_from_doc(doc, scene.base, scene.source)


def load_scene(path: str | Path, overrides: list[str] | None = None) -> Scene:
    """Read, override (``--set``) and validate a scene config file."""
    path = Path(path)
    doc = apply_overrides(read_toml(path), overrides)
    return scene_from_doc(doc, base=path.parent.resolve(), source=str(path))
