"""Frame preparation for real footage: region of interest, static background, flat field,
flickering illumination, dead pixels, frame times.

Rendered frames need none of this and every step is off by default: a :class:`Preparation` with
nothing to do is never applied (:attr:`Preparation.active`), so the synthetic path keeps its speed.
Each step is a small pure function on numpy arrays; :func:`prepare_frame` applies the steps a
:class:`Preparation` holds, in the order

1. dead pixels: each replaced by the median of its 8 neighbours (:func:`fix_dead_pixels`);
2. per-frame gain (flickering illumination): the frame divided by
   median(frame) / median(reference), medians taken inside the ROI (:func:`frame_gain`);
3. static background subtracted (bright beads on a dark, fixed background; clipped at 0), or for
   ``invert`` the frame subtracted from it (:func:`subtract_background`);
4. flat field (uneven illumination): the frame divided by a smooth field of mean 1
   (:func:`flat_field`), the background's low-pass;
5. region of interest: pixels outside set to a neutral level (the median inside the ROI of the
   reference frame, after the steps before), so that no blob straddles the mask edge; features
   whose centre falls outside are dropped afterwards (:func:`inside`).

A prepared frame is float32 as soon as a grey-level step (2-4) runs; with only a ROI or dead
pixels it keeps its dtype.  Grey levels are not rescaled: 12-bit data stored in 16-bit containers
keeps its values, and thresholds (``binarise.threshold``) are in the file's grey levels
(:func:`effective_bit_depth` says which bits a movie uses).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from pipeline.errors import InputError
from pipeline.frames.reader import FrameReader

MASK_SUFFIXES = (".png", ".tif", ".tiff", ".bmp", ".mat", ".npy")


# ------------------------------------------------------------------------------ region of interest


def circle_mask(shape: tuple[int, int], cx_px: float, cy_px: float, r_px: float) -> np.ndarray:
    """(rows, cols) bool, True at pixels whose centre lies within ``r_px`` of (cx_px, cy_px)."""
    y, x = np.ogrid[:shape[0], :shape[1]]
    return (x - cx_px) ** 2 + (y - cy_px) ** 2 <= r_px ** 2


def polygon_mask(shape: tuple[int, int], vertices_px: Sequence[Sequence[float]]) -> np.ndarray:
    """(rows, cols) bool, True at pixels whose centre is inside the polygon (vertices (x, y) px).

    Drawn with OpenCV at 1/256 px resolution; a pixel centre exactly on an edge counts as inside.
    """
    import cv2

    v = np.asarray(vertices_px, np.float64)
    if v.ndim != 2 or v.shape[1] != 2 or len(v) < 3 or not np.isfinite(v).all():
        raise InputError(f"polygon_px: need at least 3 finite [x, y] vertices, got {np.asarray(vertices_px).tolist()!r}")
    out = np.zeros(shape, np.uint8)
    cv2.fillPoly(out, [np.round(v * 256).astype(np.int32)], 1, lineType=cv2.LINE_8, shift=8)
    return out.astype(bool)


def load_mask_file(path: str | Path) -> np.ndarray:
    """A (rows, cols) bool mask from an image (non-zero = inside), a ``.npy`` array or a MATLAB
    ``.mat`` file (its only 2-D numeric variable, or the one named ``roi``/``mask``)."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: ROI mask not found (give an image, .mat or .npy file, or polygon_px / circle_px)")
    suffix = path.suffix.lower()
    if suffix == ".mat":
        from scipy.io import loadmat

        try:
            data = loadmat(str(path))
        except Exception as exc:  # scipy raises several types for a bad file
            raise InputError(f"{path}: not a readable MATLAB file ({exc})") from None
        arrays = {k: v for k, v in data.items() if not k.startswith("__") and isinstance(v, np.ndarray)
                  and v.ndim == 2 and v.dtype.kind in "biuf" and min(v.shape) > 1}
        named = [k for k in arrays if k.lower() in ("roi", "mask", "im_roi")]
        if len(named) == 1 or len(arrays) == 1:
            return np.asarray(arrays[named[0] if len(named) == 1 else next(iter(arrays))]) != 0
        raise InputError(f"{path}: expected one 2-D array in the .mat file, found {sorted(arrays) or 'none'}")
    if suffix == ".npy":
        arr = np.load(path, allow_pickle=False)
    else:
        import cv2

        arr = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if arr is None:
            raise InputError(f"{path}: not a readable image (expected {', '.join(MASK_SUFFIXES)})")
        if arr.ndim == 3:
            arr = arr.max(axis=2)
    if arr.ndim != 2:
        raise InputError(f"{path}: a mask must be one 2-D image, got shape {arr.shape}")
    return arr != 0


def roi_mask(spec, shape: tuple[int, int], base: str | Path = ".") -> np.ndarray:
    """The region of interest as a (rows, cols) bool mask for frames of ``shape``.

    Parameters
    ----------
    spec : str, Path, dict or array
        A mask file (:func:`load_mask_file`; relative to ``base``), ``{"polygon_px": [[x, y], ...]}``,
        ``{"circle_px": [cx, cy, r]}`` (px, pixel-centre coordinates), or a (rows, cols) array
        (non-zero = inside).
    shape : (rows, cols) of the frames
    base : folder relative paths are taken from (the config's)

    Raises
    ------
    InputError
        The file is missing or unreadable, the mask's size differs from the frames', or the ROI
        is empty.
    """
    if isinstance(spec, (str, Path)):
        p = Path(spec)
        mask = load_mask_file(p if p.is_absolute() else Path(base) / p)
        what = str(spec)
    elif isinstance(spec, dict) and set(spec) == {"polygon_px"}:
        mask, what = polygon_mask(shape, spec["polygon_px"]), "polygon_px"
    elif isinstance(spec, dict) and set(spec) == {"circle_px"}:
        c = np.asarray(spec["circle_px"], np.float64).ravel()
        if c.size != 3 or not np.isfinite(c).all() or c[2] <= 0:
            raise InputError(f"circle_px: expected [cx, cy, r] with r > 0 (px), got {spec['circle_px']!r}")
        mask, what = circle_mask(shape, *c), "circle_px"
    elif isinstance(spec, np.ndarray):
        mask, what = spec != 0, "roi array"
    else:
        raise InputError(f"roi: expected a mask file, {{polygon_px = [[x, y], ...]}} or {{circle_px = [cx, cy, r]}}, "
                         f"got {spec!r}")
    if mask.shape != tuple(shape):
        raise InputError(f"{what}: ROI mask is {mask.shape[1]}x{mask.shape[0]} px, the frames {shape[1]}x{shape[0]}: "
                         "give a mask of the frames' size")
    if not mask.any():
        raise InputError(f"{what}: the region of interest is empty (no pixel inside)")
    return mask


def inside(mask: np.ndarray, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
    """(n,) bool: whether each centre's pixel (nearest pixel centre) is in the mask; centres off
    the frame are outside."""
    c = np.floor(np.asarray(x_px, np.float64) + 0.5)
    r = np.floor(np.asarray(y_px, np.float64) + 0.5)
    ok = (c >= 0) & (r >= 0) & (c < mask.shape[1]) & (r < mask.shape[0])
    out = np.zeros(c.shape, bool)
    out[ok] = mask[r[ok].astype(np.int64), c[ok].astype(np.int64)]
    return out


# ------------------------------------------------------------------------------------ background


def spread_indices(n_frames: int, count: int) -> np.ndarray:
    """``min(count, n_frames)`` frame indices spread evenly over a movie of ``n_frames`` frames."""
    count = max(1, min(int(count), int(n_frames)))
    return np.unique(np.round(np.linspace(0, n_frames - 1, count)).astype(np.int64))


def sample_frames(frames, count: int) -> np.ndarray:
    """(m, rows, cols) stack of ``count`` frames spread over a frame source (:func:`spread_indices`)."""
    idx = spread_indices(len(frames), count)
    return np.stack([np.asarray(frames[int(i)]) for i in idx])


def median_background(stack: np.ndarray) -> np.ndarray:
    """(rows, cols) float32 per-pixel median of a (m, rows, cols) stack of frames: what does not
    move (beads moving through a pixel in fewer than half the frames leave no trace)."""
    stack = np.asarray(stack)
    if stack.ndim != 3 or len(stack) == 0:
        raise InputError(f"background: need a stack of frames (m, rows, cols), got shape {stack.shape}")
    return np.median(stack, axis=0).astype(np.float32)


def subtract_background(frame: np.ndarray, background: np.ndarray, invert: bool = False) -> np.ndarray:
    """float32 ``frame - background`` clipped at 0 (``background - frame`` for dark beads,
    ``invert``); the result is bright beads on 0 for invert=False, dark beads on 0 for invert=True
    turned bright, so binarise with ``invert = false`` afterwards."""
    f = frame.astype(np.float32, copy=False)
    d = (background - f) if invert else (f - background)
    return np.maximum(d, 0, out=d)


def flat_field(image: np.ndarray, sigma_px: float, mask: np.ndarray | None = None) -> np.ndarray:
    """(rows, cols) float32 smooth illumination field of mean 1 inside ``mask``: a Gaussian
    low-pass (``sigma_px``) of ``image`` (a median background, or one frame), normalised.

    Dividing a frame by it evens out uneven lighting at scales above ``sigma_px`` (choose several
    bead diameters, so that beads are not smoothed into the field).  Masked-out pixels do not
    leak into the field (normalised convolution).
    """
    import cv2

    if not sigma_px > 0:
        raise InputError(f"flat_field: sigma_px must be > 0, got {sigma_px!r}")
    img = np.asarray(image, np.float32)
    w = np.ones_like(img) if mask is None else mask.astype(np.float32)
    num = cv2.GaussianBlur(img * w, (0, 0), float(sigma_px), borderType=cv2.BORDER_REFLECT)
    den = cv2.GaussianBlur(w, (0, 0), float(sigma_px), borderType=cv2.BORDER_REFLECT)
    field = num / np.maximum(den, 1e-6)
    sel = w > 0
    mean = float(field[sel].mean()) if sel.any() else 0.0
    if not mean > 0:
        raise InputError("flat_field: the illumination image is black (nothing to divide by)")
    field /= mean
    return np.maximum(field, 1e-3).astype(np.float32)


def frame_gain(frame: np.ndarray, reference_level: float, mask: np.ndarray | None = None, step: int = 4) -> float:
    """The frame's gain relative to a reference: median(frame) / ``reference_level``.

    The median is taken on every ``step``-th pixel of each axis (inside ``mask``): beads are a
    minority of the pixels, so it follows the illumination, not the beads.  A gain of 1 when the
    frame or the reference is black.
    """
    sub = frame[::step, ::step]
    if mask is not None:
        sub = sub[mask[::step, ::step]]
    level = float(np.median(sub)) if sub.size else 0.0
    return level / reference_level if reference_level > 0 and level > 0 else 1.0


# ------------------------------------------------------------------------------------ dead pixels


def find_dead_pixels(stack: np.ndarray, min_excess: float | None = None) -> np.ndarray:
    """(rows, cols) bool: pixels stuck over a (m, rows, cols) stack of frames spread over the movie.

    A pixel is dead when it is constant over all the frames (m >= 3) and differs from the median
    of its 8 neighbours (in the stack's median) by more than ``min_excess`` grey levels (default:
    8 robust noise sigmas of that difference, at least 1 grey level): a hot or cold pixel, not a
    flat region of the image.
    """
    stack = np.asarray(stack)
    if stack.ndim != 3 or len(stack) < 3:
        raise InputError(f"dead pixels: need at least 3 frames spread over the movie, got shape {stack.shape}")
    constant = (stack.max(0) == stack.min(0))
    med = np.median(stack, axis=0).astype(np.float32)
    diff = np.abs(med - neighbour_median(med))
    if min_excess is None:
        d = diff[~constant] if (~constant).any() else diff.ravel()
        min_excess = max(1.0, 8 * 1.4826 * float(np.median(d)))
    return constant & (diff > min_excess)


def neighbour_median(img: np.ndarray, at: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """The median of the 8 neighbours of each pixel (edges reflected); only at pixels ``at``
    ((rows, cols) index arrays) if given, returning those values (float64)."""
    img = np.asarray(img)
    rows, cols = img.shape
    if at is None:
        from scipy.ndimage import median_filter

        ring = np.ones((3, 3), bool)
        ring[1, 1] = False  # of 8 values scipy takes the upper middle one
        return median_filter(img.astype(np.float32), footprint=ring, mode="mirror")
    r, c = at
    reflect = lambda i, n: np.abs(np.where(i >= n, 2 * (n - 1) - i, i))
    neigh = [img[reflect(r + dr, rows), reflect(c + dc, cols)] for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    return np.median(np.stack(neigh).astype(np.float64), axis=0)


def dead_pixel_mask(shape: tuple[int, int], pixels_xy: Sequence[Sequence[int]]) -> np.ndarray:
    """(rows, cols) bool with the listed [x, y] (column, row) pixels set."""
    p = np.asarray(pixels_xy, np.int64).reshape(-1, 2)
    bad = (p[:, 0] < 0) | (p[:, 1] < 0) | (p[:, 0] >= shape[1]) | (p[:, 1] >= shape[0])
    if bad.any():
        raise InputError(f"dead_pixels: pixel {p[bad][0].tolist()} is outside the {shape[1]}x{shape[0]} frame")
    out = np.zeros(shape, bool)
    out[p[:, 1], p[:, 0]] = True
    return out


def fix_dead_pixels(frame: np.ndarray, dead: np.ndarray | tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """A copy of ``frame`` with the ``dead`` pixels ((rows, cols) bool mask, or a (rows, cols)
    tuple of index arrays) replaced by the median of their 8 neighbours (same dtype)."""
    at = dead if isinstance(dead, tuple) else np.nonzero(dead)
    out = frame.copy()
    if at[0].size:
        out[at] = neighbour_median(frame, at).astype(frame.dtype)
    return out


def effective_bit_depth(stack: np.ndarray) -> int:
    """The bits a movie's grey levels use: 8, 10, 12, 14 or 16 for integer frames (12-bit data in
    16-bit containers: 12), from the largest value of a (m, rows, cols) sample of frames."""
    top = int(np.asarray(stack).max()) if np.asarray(stack).size else 0
    for bits in (8, 10, 12, 14, 16):
        if top < 2 ** bits:
            return bits
    return int(np.ceil(np.log2(top + 1)))


# ------------------------------------------------------------------------------------ frame times


def read_timestamps(path: str | Path, n_frames: int | None = None) -> np.ndarray:
    """(n,) frame times (s) from a text file: one time per line, or two columns ``frame, time``
    (comma, tab or space separated; ``#`` comments and a non-numeric header line skipped).

    With two columns the times are placed at their frame numbers (0-based; every frame must be
    listed once).  ``n_frames``: the movie's length, checked against the file.  Times must
    increase strictly.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: timestamp file not found")
    rows = []
    for line in path.read_text(errors="replace").splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.replace(",", " ").replace(";", " ").split()
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            if rows:
                raise InputError(f"{path}: not a number in line {line!r} (expected one time per line, "
                                 "or frame, time)") from None
            continue  # a header line
    if not rows or len({len(r) for r in rows}) != 1 or len(rows[0]) not in (1, 2):
        raise InputError(f"{path}: expected one time (s) per line, or two columns frame, time")
    arr = np.asarray(rows, np.float64)
    if arr.shape[1] == 2:
        frame = arr[:, 0].astype(np.int64)
        if not np.array_equal(np.sort(frame), np.arange(len(frame))):
            raise InputError(f"{path}: the frame column must list each frame 0..{len(frame) - 1} once")
        t = np.empty(len(frame))
        t[frame] = arr[:, 1]
    else:
        t = arr[:, 0]
    if not np.isfinite(t).all() or (np.diff(t) <= 0).any():
        raise InputError(f"{path}: frame times must be finite and increase strictly")
    if n_frames is not None and len(t) != n_frames:
        raise InputError(f"{path}: {len(t)} frame times for {n_frames} frames")
    return t


# ------------------------------------------------------------------------------------ together


@dataclass(frozen=True, eq=False)
class Preparation:
    """What :func:`prepare_frame` does to each frame; None: that step is off.

    Attributes
    ----------
    roi : (rows, cols) bool, the region of interest
    background : (rows, cols) float32, the static background to subtract
    flat : (rows, cols) float32, the illumination field (mean 1) to divide by
    gain_reference : median grey level of the reference frame (per-frame gain correction)
    dead : (rows, cols) bool, the dead pixels to replace
    invert : dark beads on a bright background (the background is subtracted the other way)
    fill : the grey level put outside the ROI
    """

    roi: np.ndarray | None = None
    background: np.ndarray | None = None
    flat: np.ndarray | None = None
    gain_reference: float | None = None
    dead: np.ndarray | None = None
    invert: bool = False
    fill: float = 0.0

    def _once(self, name: str, make):
        if name not in self.__dict__:
            object.__setattr__(self, name, make())
        return self.__dict__[name]

    @property
    def outside(self) -> np.ndarray | None:
        """(rows, cols) bool, the complement of the ROI (computed once)."""
        return None if self.roi is None else self._once("_outside", lambda: ~self.roi)

    @property
    def dead_flat(self) -> tuple[np.ndarray, np.ndarray] | None:
        """(k,) flat indices of the dead pixels and (8, k) of their neighbours (edges reflected),
        computed once."""
        if self.dead is None:
            return None

        def make():
            rows, cols = self.dead.shape
            r, c = np.nonzero(self.dead)
            reflect = lambda i, n: np.abs(np.where(i >= n, 2 * (n - 1) - i, i))
            neigh = np.stack([reflect(r + dr, rows) * cols + reflect(c + dc, cols)
                              for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc])
            return r * cols + c, neigh

        return self._once("_dead_flat", make)

    @property
    def active(self) -> bool:
        """Whether any step is on (an inactive preparation is not applied at all)."""
        return any(v is not None for v in (self.roi, self.background, self.flat, self.gain_reference, self.dead))

    @property
    def inverts(self) -> bool:
        """Whether the prepared frames have dark beads turned bright (background subtracted with invert)."""
        return self.invert and self.background is not None


def prepare_frame(frame: np.ndarray, prep: Preparation) -> np.ndarray:
    """One (rows, cols) frame with the steps of ``prep`` applied (module docstring, in that order)."""
    out = frame
    if prep.dead is not None:  # fix_dead_pixels with the indices found once
        at, neigh = prep.dead_flat
        out = np.ascontiguousarray(frame).copy()
        flat = out.reshape(-1)
        flat[at] = np.median(flat[neigh], axis=0).astype(out.dtype)
    if prep.gain_reference is not None:
        g = frame_gain(out, prep.gain_reference, prep.roi)
        out = out.astype(np.float32) / np.float32(g)
    if prep.background is not None:
        out = subtract_background(out, prep.background, prep.invert)
    if prep.flat is not None:
        out = out.astype(np.float32, copy=False) / prep.flat
    if prep.roi is not None:
        out = out.copy() if out is frame else out
        np.putmask(out, prep.outside, np.asarray(prep.fill).astype(out.dtype))
    return out


def build_preparation(frames, *, roi=None, background: str = "none", background_frames: int = 50,
                      flat_field_px: float = 0.0, gain: str = "none", dead_pixels="none", invert: bool = False,
                      base: str | Path = ".") -> Preparation:
    """A :class:`Preparation` for a movie from its settings (the ``[prepare]`` table).

    Parameters
    ----------
    frames : frame source (``len``, ``frames[i]``); read only for the steps that need a sample
    roi : mask file, ``{"polygon_px": ...}``, ``{"circle_px": ...}``, array or None (:func:`roi_mask`)
    background : "none" or "median" (:func:`median_background` of ``background_frames`` frames)
    background_frames : frames spread over the movie for the background, the reference gain level
        and the dead-pixel search
    flat_field_px : > 0: divide by the low-pass (sigma, px) of the background (or the median of
        the sample frames when no background is subtracted) (:func:`flat_field`)
    gain : "none" or "per_frame" (:func:`frame_gain` against the sample's median level)
    dead_pixels : "none", "auto" (:func:`find_dead_pixels` on the sample) or a list of [x, y] pixels
    invert : dark beads on a bright background
    base : folder of relative paths
    """
    if background not in ("none", "median"):
        raise InputError(f"prepare.background must be \"none\" or \"median\", got {background!r}")
    if gain not in ("none", "per_frame"):
        raise InputError(f"prepare.gain must be \"none\" or \"per_frame\", got {gain!r}")
    shape = tuple(np.asarray(frames[0]).shape)
    mask = None if roi is None else roi_mask(roi, shape, base)
    needs_sample = background == "median" or flat_field_px > 0 or gain == "per_frame" or dead_pixels == "auto"
    stack = sample_frames(frames, max(3, int(background_frames))) if needs_sample else None
    dead = None
    if isinstance(dead_pixels, str):
        if dead_pixels not in ("none", "auto"):
            raise InputError(f"prepare.dead_pixels must be \"none\", \"auto\" or a list of [x, y] pixels, got {dead_pixels!r}")
        if dead_pixels == "auto":
            dead = find_dead_pixels(stack)
            dead = dead if dead.any() else None
    elif dead_pixels is not None and len(dead_pixels):
        dead = dead_pixel_mask(shape, dead_pixels)
    if dead is not None and stack is not None:
        stack = np.stack([fix_dead_pixels(f, dead) for f in stack])
    med = median_background(stack) if stack is not None else None
    ref = None
    if gain == "per_frame":
        ref = float(np.median(med[mask] if mask is not None else med))
        ref = ref if ref > 0 else None
    bg = med if background == "median" else None
    flat = None
    if flat_field_px > 0:  # after a background subtraction it evens out the beads' brightness
        flat = flat_field(med, flat_field_px, mask)
    prep = Preparation(roi=mask, background=bg, flat=flat, gain_reference=ref, dead=dead, invert=invert)
    if mask is not None:  # the neutral level: the median inside the ROI of a prepared frame
        first = prepare_frame(np.asarray(frames[int(spread_indices(len(frames), 1)[0])]),
                              Preparation(None, bg, flat, ref, dead, invert))
        prep = Preparation(mask, bg, flat, ref, dead, invert, float(np.median(first[mask])))
    return prep


class PreparedFrames(FrameReader):
    """A frame source whose frames are another's with a :class:`Preparation` applied, lazily.

    ``roi`` is the preparation's mask (None without one): :func:`pipeline.batch` drops the
    features outside it.  ``fps`` and ``timestamps_s`` are the source's unless given.
    """

    def __init__(self, source, prep: Preparation, timestamps_s: np.ndarray | None = None):
        self.source = source
        self.prep = prep
        self.roi = prep.roi
        self.fps = getattr(source, "fps", None)
        stamps = getattr(source, "timestamps_s", None) if timestamps_s is None else timestamps_s
        self.timestamps_s = None if stamps is None else np.asarray(stamps, np.float64)
        if self.timestamps_s is not None and len(self.timestamps_s) != len(source):
            raise InputError(f"{len(self.timestamps_s)} frame times for {len(source)} frames")
        numbers = getattr(source, "frame_numbers", None)
        if numbers is not None:
            self.frame_numbers = numbers
        first = self.get_frame(0)
        self.shape, self.dtype = first.shape, first.dtype

    def __len__(self) -> int:
        return len(self.source)

    def get_frame(self, i: int) -> np.ndarray:
        return prepare_frame(np.asarray(self.source[i]), self.prep)

    def name(self, i: int) -> str:
        return self.source.name(i) if hasattr(self.source, "name") else f"frame {i}"

    def close(self) -> None:
        if hasattr(self.source, "close"):
            self.source.close()
