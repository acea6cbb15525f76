"""Section V of the paper: the flowing layer's interface H(X) and free surface S(X) from a movie.

The method (fig. 7 of the paper), frame by frame and in bursts:

1. **Rotation compensation.**  The static bed turns rigidly with the drum: between frames i - k
   and i (k = ``lag_frames``, default :func:`auto_lag`: 8 at 3 rpm and 250 Hz) it turns by
   Omega k / fps about the axis.  Frame i - k is turned forward by that angle and frame i back by it
   (bicubic; bilinear blunts the highlights enough for the still bed to be flagged).
2. **Difference and binarisation.**  A pixel is flagged where a bead is in frame i and was not in
   the turned frame i - k, or was in frame i - k and is not in the turned-back frame i: each
   flowing bead at its true place at both times, the bed at neither.  (Comparing only against the
   turned frame i - k would also move the layer's beads with the drum, outward by Omega k / fps
   times w in the feeding half.)  "Is brighter by more than the threshold": by default 6 noise
   sigmas at that grey level (camera noise grows with brightness) and at least 15 % of a highlight.
   ``tolerance_px`` = t > 0 compares with the brightest pixel within t in the other frame.
3. **Bursts.**  The flags of the frames of a burst (``burst_frames``) are gathered (OR) into one
   image, smoothed by a dilation-erosion (a closing with a disc three bead diameters across), and
   the largest connected region inside the drum (a bead's margin from the rim) is the layer.
4. **Profiles.**  In each pixel column the region's lowest edge is H, its highest edge S (gravity
   frame: origin on the axis, X right, Z up, mm).  An edge that touches the frame, the rim margin
   or the band the turned frames do not cover is not a profile point (NaN).  The region is the
   layer grown by the reach r of a flagged highlight (measured on the frames), so H is moved up and
   S down by r along the normal (r / cos slope vertically).  H and S are averaged over ``bursts``
   bursts; the spread per point is the standard deviation over bursts.

The axis is ``[drum] centre_px`` or, if omitted, found from the rim (:func:`pipeline.drum.axis.find_axis`).  Memory
is flat in the movie's length (a ring of k frames and one burst image); the work per frame is two
bicubic warps and a few comparisons on the part of the frame inside the drum.

Known biases of H (measured in docs/drum.md): beads just above the interface move slowly, so the
lowest one detected sits above it (more so the shorter the lag, and most near the drum's centre
where the bed neither feeds nor takes back beads); beads changing between bed and layer during a
comparison are flagged where one frame still has them in the bed, below the interface by up to
|Omega| |w| k / fps.  The default lag balances the two; what remains is a few tenths of a mm to
~1 mm, mostly upward near the centre.
"""
from __future__ import annotations

import dataclasses
import logging
import math
import warnings
from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.drum.axis import ViewGeometry
from pipeline.errors import InputError

log = logging.getLogger("drumflow")

RPM = 2.0 * math.pi / 60.0
# bicubic: bilinear interpolation blunts the highlights enough for the still bed to be flagged
INTERPOLATION = cv2.INTER_CUBIC
MAX_CUBIC_U8_SIN = 0.7  # the compiled bicubic (:func:`turn_cubic_u8`) takes turns with |sin| below this
Q25_ABS_NORMAL = 0.31864  # first quartile of |N(0, 1)|: sigma from the quietest quarter of a bin
HIGHLIGHT_QUANTILE = 50.0  # the median isolated highlight
MIN_FLAGGED = 0.25  # least fraction of a layer region's pixels flagged in its burst


@dataclass(frozen=True)
class ExtractSettings:
    """Tuning of the extraction; the ``[interfaces]`` table (see :class:`pipeline.config.scene.InterfacesSection`)."""
    burst_frames: int = 25
    bursts: int = 20
    lag_frames: int = 0
    threshold: float = 0.0
    tolerance_px: int = 0
    closing_px: int = 0
    rim_margin_px: float = 0.0
    compensate_rotation: bool = True
    min_bursts: int = 0
    highlight_radius_px: float = 0.0
    lag_check: bool = True  # also extract H with lag 2k in the same pass (:func:`extrapolate_lag`)
    lag_check_every: int = 2  # ... in every n-th burst (the speed of the stage)


@dataclass(frozen=True)
class Profiles:
    """H(X), S(X) on one X grid (mm, ascending; NaN where not seen) and their spread over bursts.

    ``H_bursts_mm`` / ``S_bursts_mm`` are the per-burst profiles, shape (n_bursts, n);
    ``threshold`` the difference threshold at a highlight's grey level, ``centre_px`` the axis used,
    ``highlight_radius_px`` the reach removed from the edges, ``lag_frames`` the comparison lag.
    ``H_lag2_mm``: H from comparisons at twice the lag (``lag2_frames``, in a band about the
    interface; None when not extracted), for :func:`extrapolate_lag`.  ``H_reach_mm``: the
    vertical shift (mm, per column) by which :func:`remove_highlight_offset` moved H (and H(2k))
    up, for :func:`restore_highlight_offset`; None when not removed.  ``H_flags_mm``: the lower
    edge of the flagged region when H was moved to the zero of the velocity profile
    (:mod:`pipeline.drum.bead_velocity`); None otherwise.
    """
    X_mm: np.ndarray
    H_mm: np.ndarray
    S_mm: np.ndarray
    H_std_mm: np.ndarray
    S_std_mm: np.ndarray
    n_bursts: int
    threshold: float
    centre_px: tuple[float, float]
    H_bursts_mm: np.ndarray | None = None
    S_bursts_mm: np.ndarray | None = None
    highlight_radius_px: float = 0.0
    lag_frames: int = 0
    H_lag2_mm: np.ndarray | None = None
    lag2_frames: int = 0
    H_reach_mm: np.ndarray | None = None
    H_flags_mm: np.ndarray | None = None


# --------------------------------------------------------------------------------------------
# per-frame steps


def disc_mask(shape: tuple[int, int], geom: ViewGeometry, margin_px: float) -> np.ndarray:
    """Pixels inside the drum, ``margin_px`` away from the rim (bool, (rows, cols))."""
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
    return np.hypot(cc - geom.centre_px[0], rr - geom.centre_px[1]) < geom.radius_px - margin_px


def shift_warp(M: np.ndarray, x0: int, y0: int) -> np.ndarray:
    """The affine map M with its output moved so that pixel (x0, y0) is the output's origin."""
    out = M.copy()
    out[0, 2] -= x0
    out[1, 2] -= y0
    return out


def compare_turned(prev: np.ndarray, cur: np.ndarray, warps: list, box: tuple[int, int, int, int],
                   threshold, kernel) -> np.ndarray:
    """Flags in ``box`` = (x0, y0, x1, y1) of the crop for one comparison of frames i - k and i.

    ``warps``: [frame i - k turned forward onto frame i, frame i turned back onto frame i - k], each
    shifted to the box (:func:`shift_warp`); empty: no compensation.  A bead in frame i where the
    turned frame i - k has none, or in frame i - k where the turned-back frame i has none.
    """
    x0, y0, x1, y1 = box
    c, p = cur[y0:y1, x0:x1], prev[y0:y1, x0:x1]
    size = (x1 - x0, y1 - y0)
    prev_w = turn(prev, warps[0], size) if warps else p
    cur_b = turn(cur, warps[1], size) if warps else c
    return changed(prev_w, c, threshold, kernel) | changed(cur_b, p, threshold, kernel)


def kernels():
    """The numba kernels of this stage (:mod:`pipeline.drum.drum_kernels`), imported on first use: numba
    is loaded only by what compares frames.  Their cache files are verified first
    (:func:`pipeline.kernel_cache.verify`)."""
    from pipeline import kernel_cache
    from pipeline.drum import drum_kernels

    return kernel_cache.verify(drum_kernels)


def turn_cubic_u8(src: np.ndarray, M: np.ndarray, width: int, height: int) -> np.ndarray:
    """uint8 ``src`` (rows, cols) moved by the affine map M (2x3, source to output) onto (height, width):
    bicubic (Keys, a = -0.75), the border replicated; turns of less than 45 deg
    (:func:`pipeline.drum.drum_kernels.turn_cubic_u8`)."""
    c = np.ascontiguousarray
    return kernels().turn_cubic_u8(c(src), c(M, dtype=np.float64), int(width), int(height))


def pack_pieces(pieces: list) -> tuple[np.ndarray, np.ndarray] | None:
    """The pieces (y0, y1, x0, x1, [forward, back]) as :func:`pipeline.drum.drum_kernels.flag_turned_u8`
    takes them: boxes (n, 4) int64 and maps (n, 2, 2, 3); None when a piece lacks its two maps or
    one turns too far for the compiled bicubic (:data:`MAX_CUBIC_U8_SIN`).  A burst's pieces serve
    all its frames: packed once, not per frame."""
    if not pieces or not all(len(Ms) == 2 and all(abs(M[0, 1]) < MAX_CUBIC_U8_SIN for M in Ms) for *_, Ms in pieces):
        return None
    return np.array([p[:4] for p in pieces], np.int64), np.array([p[4] for p in pieces], np.float64)


def compare_pieces(prev: np.ndarray, cur: np.ndarray, pieces: list, threshold, kernel, flags: np.ndarray,
                   packed: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """OR into ``flags`` (uint8, the crop's shape) the flags of one comparison of frames i - k and i
    in every piece (y0, y1, x0, x1, warps) of the crop: :func:`compare_turned` on each.

    uint8 frames with a threshold table and no tolerance take one compiled call for all the pieces
    (:func:`pipeline.drum.drum_kernels.flag_turned_u8`; the work per piece is small enough for Python's
    per-call cost to count), given the pieces ``packed`` (:func:`pack_pieces`; packed here when not
    given).
    """
    if not pieces:
        return
    if kernel is None and cur.dtype == np.uint8 and isinstance(threshold, np.ndarray):
        packed = packed if packed is not None else pack_pieces(pieces)
        if packed is not None:
            kernels().flag_turned_u8(prev, cur, packed[0], packed[1], threshold, flags)
            return
    for y0, y1, x0, x1, Ms in pieces:
        flags[y0:y1, x0:x1] |= compare_turned(prev, cur, Ms, (x0, y0, x1, y1), threshold, kernel)


def turn(img: np.ndarray, M: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``img`` (rows, cols) moved by the affine map M (2x3, cv2's source-to-output convention) onto an
    output of ``size`` = (width, height): bicubic, the border replicated (as ``cv2.warpAffine`` with
    INTER_CUBIC and BORDER_REPLICATE, to one grey level).

    uint8 frames under a rotation of less than 45 deg take :func:`turn_cubic_u8`, several times
    faster than cv2's bicubic, which is not vectorised (``python -m pipeline.cli.bench.drum_bench``
    times both); other frames cv2.
    """
    if img.dtype == np.uint8 and abs(M[0, 1]) < MAX_CUBIC_U8_SIN and img.flags.c_contiguous:
        return turn_cubic_u8(img, M, size[0], size[1])
    return cv2.warpAffine(img, M, size, flags=INTERPOLATION, borderMode=cv2.BORDER_REPLICATE)


def band_rects(region: np.ndarray, margin_px: float, strip: int = 32) -> list[tuple[int, int, int, int]]:
    """Rectangles (y0, y1, x0, x1) covering the region grown by ``margin_px``, one per strip of rows.

    After the first burst only these are compared: the layer moves little from burst to burst,
    and most of a frame is bed or air.
    """
    size = 2 * int(math.ceil(margin_px)) + 1
    band = cv2.dilate(region.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    rects = []
    for y0 in range(0, band.shape[0], strip):
        cols = np.nonzero(band[y0:y0 + strip].any(axis=0))[0]
        if cols.size:
            rects.append((y0, min(y0 + strip, band.shape[0]), int(cols[0]), int(cols[-1]) + 1))
    return rects


def lower_edge_band(region: np.ndarray, up_px: float, down_px: float) -> np.ndarray:
    """Pixels from ``up_px`` above to ``down_px`` below the region's lowest pixel, per column (bool).

    Where the lag-2k comparisons are made: only H is wanted from them, and the layer's lower edge
    moves little from burst to burst.  ``up_px`` covers the closing disc (a closed pixel at the edge
    depends on flags up to one disc diameter above it).
    """
    rows_n = region.shape[0]
    has = region.any(axis=0)
    bottom = rows_n - 1 - np.argmax(region[::-1], axis=0)
    rr = np.arange(rows_n)[:, None]
    return has[None, :] & (rr >= bottom[None, :] - up_px) & (rr <= bottom[None, :] + down_px)


def auto_lag(geom: ViewGeometry) -> int:
    """The default comparison lag: 8 frames at 3 rpm and 250 Hz, scaled as fps / sqrt(|Omega|).

    Two biases of H pull against each other.  Beads just above the interface move slowly, so the
    lowest detectable one sits higher the shorter the lag (~1 / k); beads changing between bed and
    layer during a comparison are flagged where one of the frames still has them in the bed, up to
    |Omega| |w| k / fps below the interface (~k |Omega|).  The balance point goes as
    fps / sqrt(|Omega|); its constant was measured on rendered movies (docs/drum.md).
    """
    rpm = abs(geom.omega_rad_s) / RPM
    return max(1, int(round(8.0 * math.sqrt(3.0 / max(rpm, 1e-6)) * geom.fps / 250.0)))


def rotation_warp(geom: ViewGeometry, frames: int, crop: tuple[int, int]) -> np.ndarray:
    """2x3 affine matrix turning the bed forward by Omega * frames / fps about the axis (cropped frame).

    cv2's positive angle is counter-clockwise as displayed, which is the gravity frame's (Z up)
    counter-clockwise: omega > 0 (right side rising) is a positive angle.
    """
    angle_deg = math.degrees(geom.omega_rad_s * frames / geom.fps)
    cx, cy = geom.centre_px[0] - crop[1], geom.centre_px[1] - crop[0]
    return cv2.getRotationMatrix2D((cx, cy), angle_deg, 1.0)


def changed(prev_w: np.ndarray, cur: np.ndarray, threshold, kernel: np.ndarray | None) -> np.ndarray:
    """Pixels where a bead is in ``cur`` and not in ``prev_w`` (uint8 0/1): cur - prev_w > threshold.

    One direction only, so that a flagged bead is where ``cur`` really has it: the caller compares
    frame i with frame i - k turned forward, and frame i - k with frame i turned back.  With a
    kernel (a grey dilation of radius t) cur must be brighter than the brightest of prev_w within t.
    ``threshold`` is a number, or a table indexed by grey level (:func:`noise_threshold`) applied
    at the brighter of the two frames.
    """
    d = cv2.subtract(cur, prev_w if kernel is None else cv2.dilate(prev_w, kernel))
    if isinstance(threshold, np.ndarray):
        level = cv2.max(cur, prev_w)
        thr = cv2.LUT(level, threshold) if cur.dtype == np.uint8 else threshold[level]
        return (d > thr).astype(np.uint8)
    return (d > threshold).astype(np.uint8)


def changed_either_u8(prev_w, cur_b, cur, prev, x0, y0, table):
    """``changed(prev_w, c, table, None) | changed(cur_b, p, table, None)`` in one pass (the same flags,
    uint8 0/1), c and p the box of ``cur`` and ``prev`` (whole uint8 frames) at column x0, row y0 that
    ``prev_w`` and ``cur_b`` (the turned frames, shape of the box) cover; ``table``: the uint8
    threshold per grey level (:func:`noise_threshold`).  (Whole frames and an offset: one compiled
    signature for every box.)"""
    k = kernels()
    c = np.ascontiguousarray
    flags = np.zeros(cur.shape, np.uint8)
    k.or_changed_either_u8(c(prev_w), c(cur_b), c(cur), c(prev), int(x0), int(y0), k.flag_below(c(table)), flags)
    return flags[y0:y0 + prev_w.shape[0], x0:x0 + prev_w.shape[1]]


def noise_threshold(prev_w: np.ndarray, cur: np.ndarray, valid: np.ndarray, k: float = 6.0):
    """The difference threshold from the frames themselves, as a function of grey level.

    Camera noise grows with brightness (shot noise), so the threshold is k = 6 sigmas of a
    compensated difference at the brighter of the two frames' grey level I, sigma^2 = s0^2 + g I
    fitted to robust variances (sigma from the first quartile of |difference|, which tolerates up to
    three quarters of moving pixels in a bin) in 12 brightness bins (quantiles up to the 90th: the
    brightest pixels are mostly highlights, too many of them moving); and at least 15 % of a highlight above the median level.
    Most pixels in a bin are the still (compensated) bed or the empty drum, so the layer's motion
    does not set the noise.  Integer frames get a table (uint8: a cv2.LUT table), others a number.
    """
    a = cur[valid].astype(np.float32)
    b = prev_w[valid].astype(np.float32)
    d = np.abs(a - b)
    highlight = float(np.percentile(a, 99.5) - np.median(a))
    floor = max(0.15 * highlight, 1.0)
    if cur.dtype not in (np.uint8, np.uint16):
        return max(k * 1.4826 * float(np.median(d)), floor)
    level = np.maximum(a, b)
    edges = np.unique(np.percentile(level, np.linspace(0, 90, 13)))
    centres, var = [], []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (level >= lo) & (level < hi)
        if m.sum() >= 200:
            centres.append(float(np.median(level[m])))
            var.append((float(np.percentile(d[m], 25)) / Q25_ABS_NORMAL) ** 2)
    if len(centres) < 2:
        return max(k * 1.4826 * float(np.median(d)), floor)
    # read noise plus shot noise: sigma^2 = s0^2 + g I, fitted on the bins (g >= 0)
    g, s0 = np.polyfit(centres, var, 1)
    if g < 0:
        g, s0 = 0.0, float(np.mean(var))
    n_levels = 256 if cur.dtype == np.uint8 else 65536
    sigma = np.sqrt(np.maximum(s0 + g * np.arange(n_levels), min(var)))
    table = np.maximum(k * sigma, floor)
    if cur.dtype == np.uint8:
        return np.floor(np.minimum(table, 255)).astype(np.uint8)
    return table.astype(np.float32)


def threshold_at(threshold, level: float) -> float:
    """The threshold (grey levels) at one grey level: for reports."""
    if isinstance(threshold, np.ndarray):
        return float(threshold[int(np.clip(level, 0, len(threshold) - 1))])
    return float(threshold)


def highlight_radius(frame: np.ndarray, valid: np.ndarray, threshold: float, bead_px: float) -> float:
    """Radius (px) of a bead's highlight where it exceeds the difference threshold above its surroundings.

    A bead that appears or vanishes flags the pixels where its highlight exceeds the threshold, so the
    flagged region reaches this far beyond the outermost bead centres.  Measured on the frame's
    top-hat (the frame minus its grey opening by a bead-sized disc, i.e. each highlight above its
    local background) binarised at the threshold, as sqrt(area / pi) of the median isolated
    highlight's area (whole pixels, as the region's edges count them).
    """
    size = int(round(bead_px)) | 1
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))
    tophat = cv2.morphologyEx(frame, cv2.MORPH_TOPHAT, disc)
    thr = threshold[frame] if isinstance(threshold, np.ndarray) else threshold
    binary = ((tophat > thr) & valid).astype(np.uint8)
    n, _, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
    area = stats[1:, cv2.CC_STAT_AREA]
    area = area[area <= 0.5 * bead_px * bead_px]
    if area.size < 20:
        return 0.0
    return float(np.sqrt(np.percentile(area, HIGHLIGHT_QUANTILE) / np.pi))


def turned_coverage(warps: list[np.ndarray], size: tuple[int, int]) -> np.ndarray:
    """(rows, cols) bool: the pixels of a crop of ``size`` = (width, height) whose turned sources lie
    inside the crop, two pixels in, for every warp (2x3 affine) in ``warps``; only these are compared."""
    inside = np.ones((size[1], size[0]), bool)
    for M in warps:
        cover = cv2.warpAffine(np.full((size[1], size[0]), 255, np.uint8), M, size, flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside &= cv2.erode(cover, np.ones((5, 5), np.uint8)).astype(bool)
    return inside


def closing_disc(settings: ExtractSettings, bead_px: float) -> np.ndarray:
    """The closing's structuring element: a disc ``closing_px`` across, by default three bead
    diameters (odd), which joins the flagged beads of a burst into one layer region."""
    close_px = settings.closing_px if settings.closing_px > 0 else int(round(3 * bead_px)) | 1
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (close_px, close_px))


def layer_region(flags: np.ndarray, valid: np.ndarray, closing: np.ndarray) -> np.ndarray | None:
    """The layer in one burst image: closed (dilation-erosion), inside the drum, largest region (bool)."""
    m = cv2.morphologyEx(flags, cv2.MORPH_CLOSE, closing)
    m &= valid.astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    if n < 2:
        return None
    k = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return labels == k


def column_edges(region: np.ndarray, valid: np.ndarray, crop: tuple[int, int], width: int,
                 geom: ViewGeometry, reach_px: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel column of the full frame: Z of the region's lower (H) and upper (S) edges (mm, NaN if unseen).

    An edge is taken at the outer boundary of the extreme pixel (half a pixel out).  It is not a
    profile point if the pixel beyond it is outside the analysed area (frame border or rim margin),
    nor if it lies within ``reach_px`` (the closing's radius) of the border of ``region``'s array:
    the dilation-erosion there takes what lies beyond the array as set, so a sloping edge meeting
    the frame's side stays dilated, H up to a closing radius low (3 mm measured at the inner end of
    a left half, which turned the appendix C slope there to 1 deg).  (At the rim the flags beyond
    it are zeros inside the array: the closing sees both sides and P stays a profile point.)
    """
    rows_n = region.shape[0]
    has = region.any(axis=0)
    top = np.argmax(region, axis=0)
    bottom = rows_n - 1 - np.argmax(region[::-1], axis=0)
    cols = np.arange(region.shape[1])
    away = np.minimum(cols, region.shape[1] - 1 - cols) >= reach_px  # from the array's sides
    above_ok = (top > 0) & valid[np.maximum(top - 1, 0), cols] & away & (top >= reach_px)
    below_ok = (bottom < rows_n - 1) & valid[np.minimum(bottom + 1, rows_n - 1), cols] & away & \
        (bottom <= rows_n - 1 - reach_px)
    ps, cy = geom.pixel_size_mm, geom.centre_px[1] - crop[0]
    S = np.where(has & above_ok, (cy - (top - 0.5)) * ps, np.nan)
    H = np.where(has & below_ok, (cy - (bottom + 0.5)) * ps, np.nan)
    H_full = np.full(width, np.nan)
    S_full = np.full(width, np.nan)
    H_full[crop[1]:crop[1] + region.shape[1]] = H
    S_full[crop[1]:crop[1] + region.shape[1]] = S
    return H_full, S_full


def crop_box(valid: np.ndarray) -> tuple[int, int, int, int]:
    """(row0, col0, row1, col1) bounding the analysed pixels."""
    rows = np.nonzero(valid.any(axis=1))[0]
    cols = np.nonzero(valid.any(axis=0))[0]
    return int(rows[0]), int(cols[0]), int(rows[-1]) + 1, int(cols[-1]) + 1


# --------------------------------------------------------------------------------------------
# the stage


def frames_used(n_frames: int, settings: ExtractSettings) -> int:
    """How many of a movie's first frames the extraction reads: its whole bursts, at most
    ``settings.bursts`` of them (the frames after are never decoded)."""
    return min(settings.bursts, n_frames // settings.burst_frames) * settings.burst_frames


def extract_interfaces(src, geom: ViewGeometry, settings: ExtractSettings, *, bead_px: float,
                       where: str = "", progress: bool = False) -> Profiles:
    """H(X) and S(X) of one view, averaged over bursts.

    Parameters
    ----------
    src : FrameSource (:func:`pipeline.frames.open_frames`)
    geom : ViewGeometry of this view (axis, pixel size, radius, signed omega, fps)
    settings : ExtractSettings
    bead_px : bead diameter in pixels (sets the closing disc and the rim margin)
    where : name of the frame source for messages

    Returns
    -------
    Profiles on the view's pixel columns, X_mm = (col - centre_col) * pixel_size_mm.

    Raises
    ------
    InputError
        Too few frames for one burst, no flowing layer found, or the frame outside the drum.
    """
    s = settings
    B = s.burst_frames
    k = s.lag_frames if s.lag_frames > 0 else auto_lag(geom)
    if k >= B:
        raise InputError(f"{where}: interfaces.lag_frames = {k} must be smaller than interfaces.burst_frames = {B}")
    n_bursts = frames_used(len(src), s) // B
    if n_bursts < 1:
        raise InputError(f"{where}: {len(src)} frames, fewer than one burst of {B} (interfaces.burst_frames)")
    shape = src.shape
    margin = s.rim_margin_px if s.rim_margin_px > 0 else bead_px
    valid_full = disc_mask(shape, geom, margin)
    if valid_full.sum() < 0.02 * valid_full.size:
        raise InputError(f"{where}: the frame is (almost) outside the drum for centre_px = {list(geom.centre_px)}")
    r0, c0, r1, c1 = crop_box(valid_full)
    crop = (r0, c0)
    valid = valid_full[r0:r1, c0:c1]
    size = (c1 - c0, r1 - r0)
    # the second lag 2k (same pass, same ring) measures the bias linear in the lag; the ring of
    # 2k frames must run within the movie's bursts, so 2k < B
    lags = [k, 2 * k] if s.lag_check and 2 * k < B else [k]
    # per lag, the bed turned forward (frame i - lag onto frame i) and back (frame i onto i - lag)
    warps_of = [[rotation_warp(geom, L, crop), rotation_warp(geom, -L, crop)] if s.compensate_rotation else []
                for L in lags]
    warps = warps_of[0]
    # per lag: pixels whose turned sources lie inside the frame (others are not compared)
    valid_of = [valid & turned_coverage(W, size) for W in warps_of]
    valid = valid_of[0]
    t = s.tolerance_px
    kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * t + 1, 2 * t + 1)) if t > 0 else None
    closing = closing_disc(s, bead_px)
    H_b = np.full((len(lags), n_bursts, shape[1]), np.nan)
    S_b = np.full((len(lags), n_bursts, shape[1]), np.nan)
    threshold = s.threshold if s.threshold > 0 else None
    report_level = 0.0
    offset_px = s.highlight_radius_px
    it = range(n_bursts)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc=f"interfaces {where}", unit="burst")
    # the parts of the crop compared, per lag: for lag k the whole crop in burst 0, then the layer's
    # band; for lag 2k (only H is wanted) a band about burst 0's interface, from burst 1 on
    rects_of = [[(0, r1 - r0, 0, c1 - c0)]] + [[] for _ in lags[1:]]
    # the last 2k (or k) frames, carried from one burst into the next: every frame of a burst is
    # compared with its lag (a fresh ring per burst would leave k of its B frames uncompared)
    ring: deque = deque(maxlen=lags[-1])
    for b in it:
        flags = np.zeros((len(lags), r1 - r0, c1 - c0), np.uint8)
        active = [j == 0 or b % s.lag_check_every == 1 % s.lag_check_every for j in range(len(lags))]
        pieces_of = [[(y0, y1, x0, x1, [shift_warp(M, x0, y0) for M in W]) for y0, y1, x0, x1 in rects]
                     if on else [] for rects, W, on in zip(rects_of, warps_of, active)]
        packed_of = [pack_pieces(pieces) for pieces in pieces_of]
        for i in range(b * B, (b + 1) * B):
            cur = np.ascontiguousarray(src.get_frame(i)[r0:r1, c0:c1])
            if cur.dtype not in (np.uint8, np.uint16):
                cur = cur.astype(np.float32)
            if len(ring) >= k:
                prev = ring[-k]
                if threshold is None or offset_px <= 0:
                    # cv2's warp here, as before: the noise fit moves with a grey level of rounding
                    prev_w = cv2.warpAffine(prev, warps_of[0][0], size, flags=INTERPOLATION,
                                            borderMode=cv2.BORDER_REPLICATE) if warps else prev
                    if threshold is None:
                        threshold = noise_threshold(prev_w, cur, valid)
                        report_level = float(np.percentile(cur[valid], 99.5))
                        log.debug("%s: difference threshold %.1f grey levels at a highlight", where,
                                  threshold_at(threshold, report_level))
                    if offset_px <= 0:
                        offset_px = highlight_radius(cur, valid, threshold, bead_px)
                        log.debug("%s: highlight radius %.2f px", where, offset_px)
                for j, L in enumerate(lags):
                    if len(ring) < L:
                        continue
                    compare_pieces(ring[-L], cur, pieces_of[j], threshold, kernel, flags[j], packed_of[j])
            ring.append(cur)
        regions = [layer_region(f, v, closing) if pieces else None
                   for f, v, pieces in zip(flags, valid_of, pieces_of)]
        if regions[0] is None or regions[0].sum() < 4 * bead_px * bead_px:
            continue
        density = float(flags[0][regions[0]].mean())
        log.debug("%s: burst %d: layer of %d px, %.0f %% flagged", where, b, regions[0].sum(), 100 * density)
        if density < MIN_FLAGGED:  # isolated flags (noise) merged by the closing are not a layer
            continue
        if len(rects_of[0]) == 1 and b < n_bursts - 1:
            bands = [band_rects(regions[0], 4 * bead_px)]
            bands += [band_rects(lower_edge_band(regions[0], 3 * bead_px, 2 * bead_px), 0, strip=16)] * (len(lags) - 1)
            for j, rects in enumerate(bands):
                keep = np.zeros_like(valid)
                for y0, y1, x0, x1 in rects:
                    keep[y0:y1, x0:x1] = True
                valid_of[j] = valid_of[j] & keep  # an edge reaching the band's border is not a profile point
            rects_of = bands
            valid = valid_of[0]
        for j, region in enumerate(regions):
            if region is not None:
                H_b[j, b], S_b[j, b] = column_edges(region, valid_of[j], crop, shape[1], geom,
                                                    closing.shape[0] // 2)
    level = threshold_at(threshold, report_level)
    prof = average_bursts(H_b[0], S_b[0], geom, shape[1], level, s.min_bursts, where)
    prof = dataclasses.replace(prof, lag_frames=k)
    if len(lags) > 1:
        prof = dataclasses.replace(prof, H_lag2_mm=prof.H_mm + lag_difference(H_b[1], H_b[0]),
                                   lag2_frames=lags[1])
    return remove_highlight_offset(prof, offset_px * geom.pixel_size_mm, bead_px)


def lag_difference(H2_b: np.ndarray, H_b: np.ndarray) -> np.ndarray:
    """H(2k) - H(k) per column (mm), averaged over the bursts that have both (n_bursts, n) -> (n,).

    Taken burst by burst, so that the layer's own burst-to-burst changes cancel; a column needs
    half of the bursts that measured H(2k) anywhere (NaN otherwise).
    """
    d = H2_b - H_b
    n = np.sum(np.isfinite(d), axis=0)
    need = max(1, (int(np.sum(np.isfinite(H2_b).any(axis=1))) + 1) // 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.where(n >= need, np.nanmean(d, axis=0), np.nan)


def nan_smooth(y: np.ndarray, window: int) -> np.ndarray:
    """Moving average over ``window`` samples ignoring NaN (NaN where no sample is finite)."""
    ok = np.isfinite(y)
    ker = np.ones(window)
    num = np.convolve(np.where(ok, y, 0.0), ker, mode="same")
    den = np.convolve(ok.astype(float), ker, mode="same")
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ok, num / den, np.nan)


def remove_highlight_offset(prof: Profiles, offset_mm: float, bead_px: float) -> Profiles:
    """Move H up and S down by the highlight radius measured along the boundary's normal.

    The flagged region is the layer grown by a highlight's radius r in every direction, so its
    boundary is the parallel curve at distance r: vertically r / cos(slope), the slope taken from
    the burst-averaged profile smoothed over two bead diameters.
    """
    window = max(3, int(round(2 * bead_px)) | 1)
    fields = {}
    for name, sign in (("H_mm", 1.0), ("S_mm", -1.0)):
        Z = getattr(prof, name)
        slope = np.gradient(nan_smooth(Z, window), prof.X_mm)
        slope = np.where(np.isfinite(slope), slope, 0.0)
        shift = offset_mm * np.sqrt(1.0 + slope ** 2)
        fields[name] = Z + sign * shift
        bursts = getattr(prof, name.replace("_mm", "_bursts_mm"))
        fields[name.replace("_mm", "_bursts_mm")] = bursts + sign * shift[None, :]
        if name == "H_mm":
            fields["H_reach_mm"] = shift
            if prof.H_lag2_mm is not None:
                fields["H_lag2_mm"] = prof.H_lag2_mm + shift
    return dataclasses.replace(prof, highlight_radius_px=offset_mm / (prof.X_mm[1] - prof.X_mm[0]), **fields)


def restore_highlight_offset(prof: Profiles) -> Profiles:
    """H and H(2k) moved back down by the highlight reach :func:`remove_highlight_offset` took off.

    The reach correction assumes the lowest flowing beads' centres lie on the interface; measured
    against both renderers' truths they lie above it by about as much (docs/drum.md, "The reach
    correction as a systematic of the zero-lag check"),
    so the correction of H is a systematic of its own size, r / cos(slope), and of known sign.
    This profile is the other end of that range, for the zero-lag check
    (:func:`closures.fitting.check_zero_lag`); S keeps its correction (it agrees with the truth
    to ~0.1 mm).  Unchanged when no reach was removed.
    """
    if prof.H_reach_mm is None:
        return prof
    r = prof.H_reach_mm
    return dataclasses.replace(
        prof, H_mm=prof.H_mm - r, H_reach_mm=None,
        H_bursts_mm=None if prof.H_bursts_mm is None else prof.H_bursts_mm - r[None, :],
        H_lag2_mm=None if prof.H_lag2_mm is None else prof.H_lag2_mm - r)


def average_bursts(H_b, S_b, geom: ViewGeometry, width: int, threshold: float, min_bursts: int,
                   where: str) -> Profiles:
    """Mean and spread over bursts; a point needs ``min_bursts`` bursts (0: half of them)."""
    n_bursts = H_b.shape[0]
    need = min_bursts if min_bursts > 0 else max(1, (n_bursts + 1) // 2)
    X = (np.arange(width) - geom.centre_px[0]) * geom.pixel_size_mm

    def stat(A):
        n = np.sum(np.isfinite(A), axis=0)
        with warnings.catch_warnings():  # all-NaN columns are expected (no layer there)
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.where(n >= need, np.nanmean(A, axis=0), np.nan)
            std = np.where((n >= need) & (n >= 2), np.nanstd(A, axis=0, ddof=1), np.nan)
        return mean, std

    H, H_std = stat(H_b)
    S, S_std = stat(S_b)
    both = np.isfinite(H) | np.isfinite(S)
    if both.sum() < 10:
        raise InputError(f"{where}: no flowing layer found (no moving region in any burst)")
    return Profiles(X_mm=X, H_mm=H, S_mm=S, H_std_mm=H_std, S_std_mm=S_std, n_bursts=n_bursts,
                    threshold=float(threshold), centre_px=geom.centre_px, H_bursts_mm=H_b, S_bursts_mm=S_b)


def resample(X_src: np.ndarray, Y_src: np.ndarray, X_new: np.ndarray) -> np.ndarray:
    """Linear interpolation onto X_new between neighbouring samples; NaN next to a gap or outside."""
    out = np.full(X_new.shape, np.nan)
    j = np.searchsorted(X_src, X_new) - 1
    ok = (j >= 0) & (j < len(X_src) - 1)
    j = np.clip(j, 0, len(X_src) - 2)
    x0, x1 = X_src[j], X_src[j + 1]
    t = (X_new - x0) / np.where(x1 > x0, x1 - x0, 1.0)
    val = Y_src[j] * (1 - t) + Y_src[j + 1] * t
    exact = np.isclose(X_new, x0)
    val = np.where(exact, Y_src[j], val)
    out[ok] = val[ok]
    return out


def stitch(views: list[Profiles], pixel_size_mm: float) -> Profiles:
    """Profiles of several views on one X grid (step one pixel); the mean where views overlap.

    The spread where views overlap is the larger of the two (a conservative choice).
    """
    if len(views) == 1:
        return views[0]
    lo = min(np.nanmin(v.X_mm) for v in views)
    hi = max(np.nanmax(v.X_mm) for v in views)
    X = lo + pixel_size_mm * np.arange(int(math.floor((hi - lo) / pixel_size_mm)) + 1)
    fields = {}
    names = ["H_mm", "S_mm", "H_std_mm", "S_std_mm"]
    if all(v.H_lag2_mm is not None for v in views):
        names.append("H_lag2_mm")
        fields["lag2_frames"] = views[0].lag2_frames
    if all(v.H_flags_mm is not None for v in views):
        names.append("H_flags_mm")
    for name in names:
        stack = np.stack([resample(v.X_mm, getattr(v, name), X) for v in views])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            if name.endswith("std_mm"):
                fields[name] = np.where(np.isfinite(stack).any(0), np.nanmax(stack, axis=0), np.nan)
            else:
                fields[name] = np.where(np.isfinite(stack).any(0), np.nanmean(stack, axis=0), np.nan)
    return Profiles(X_mm=X, n_bursts=min(v.n_bursts for v in views), threshold=views[0].threshold,
                    centre_px=views[0].centre_px, lag_frames=views[0].lag_frames, **fields)


def extrapolate_lag(prof: Profiles) -> Profiles | None:
    """H extrapolated to zero lag: H0 = 2 H(k) - H(2k) (Richardson, first order in the lag).

    The part of H's bias linear in the lag k (bed beads crossing the interface during the lag,
    flagged up to |Omega| |w| k / fps below it where the bed feeds the layer, above it where the
    layer deposits) cancels; a bias independent of the lag (the slowest flowing beads above the
    interface, ~ +1.5 mm) stays, uncompensated by the first, so H0 is *less* accurate than H(k) on
    the whole (docs/drum.md): it serves only to check that a scenario verdict is not made by the
    lag's tilt.  S (its lag bias is a few tenths of a mm) is kept from lag k.  None without the
    lag-2k profiles.
    """
    if prof.H_lag2_mm is None:
        return None
    return dataclasses.replace(prof, H_mm=2.0 * prof.H_mm - prof.H_lag2_mm, H_lag2_mm=None,
                               H_bursts_mm=None, S_bursts_mm=None)


def lag_bias_rms_mm(prof: Profiles) -> float:
    """RMS over the seen columns of H(k) - H0 = H(2k) - H(k) (mm): the lag-linear bias of H(k)
    as the two lags measure it; NaN without the lag-2k profile."""
    if prof.H_lag2_mm is None:
        return float("nan")
    d = prof.H_lag2_mm - prof.H_mm
    d = d[np.isfinite(d)]
    return float(np.sqrt(np.mean(d ** 2))) if d.size else float("nan")


@dataclass(frozen=True)
class LagBiasModel:
    """The lag-linear bias of H(k) as measured by H(2k) - H(k), fitted as beta |Omega| |w| k / fps + c.

    beta : amplitude (dimensionless: mm of bias per mm the bed moves across the interface in one
        lag; about -1 to -2 on rendered movies, H(k) reading low); offset_mm : c, a lag-linear
        offset; resid_rms_mm : rms of H(2k) - H(k) about the model (how well the model describes
        the measured difference); n_columns : columns fitted.  All NaN / 0 when not fitted.
    """
    beta: float
    offset_mm: float
    resid_rms_mm: float
    n_columns: int


MIN_LAG_MODEL_COLUMNS = 20  # fewest columns with H(k), H(2k) and w for the lag-bias model


def fit_lag_bias(prof: Profiles, w_mm: np.ndarray, omega_rad_s: float, fps: float
                 ) -> tuple[Profiles, LagBiasModel]:
    """Replace the measured H(2k) by H(k) plus its lag-bias model fitted on H(2k) - H(k).

    Bed beads crossing the interface during a comparison are flagged up to |Omega| |w| lag / fps
    below it (w: the bed's velocity into the layer over |Omega|, :func:`closures.fitting.exchange_w_mm`),
    so to first order in the lag H(L) = H_true + beta |Omega| |w| L / fps + c L / k + (terms
    independent of L), and H(2k) - H(k) = beta m + c with m = |Omega| |w| k / fps.  beta and c are
    fitted by linear least squares on the columns where H(k), H(2k) and w are finite (one view:
    the bed there mostly feeds or mostly takes back beads, so one amplitude holds), and H(2k) is
    replaced by H(k) + beta m + c wherever H(k) and w are finite.  The zero-lag profile
    2 H(k) - H(2k) (:func:`extrapolate_lag`) is then H(k) - beta m - c: the Richardson
    extrapolation with the bias's known shape, two numbers measured from the whole profile instead
    of one noisy difference per column (H(2k) comes from every ``lag_check_every``-th burst only).

    Parameters
    ----------
    prof : one view's Profiles with ``H_lag2_mm``.
    w_mm : (n,) w on ``prof.X_mm`` (mm; NaN where unknown).
    omega_rad_s, fps : the drum's rotation (rad/s) and the frame rate (Hz).

    Returns
    -------
    (Profiles with the modelled ``H_lag2_mm``, LagBiasModel).  Without H(2k), or with fewer than
    ``MIN_LAG_MODEL_COLUMNS`` columns to fit, the profile is returned unchanged (the measured
    H(2k), if any) with a NaN model.
    """
    none = LagBiasModel(float("nan"), float("nan"), float("nan"), 0)
    if prof.H_lag2_mm is None:
        return prof, none
    m = abs(omega_rad_s) * np.abs(np.asarray(w_mm, dtype=float)) * prof.lag_frames / fps
    d = prof.H_lag2_mm - prof.H_mm
    ok = np.isfinite(d) & np.isfinite(m)
    if ok.sum() < MIN_LAG_MODEL_COLUMNS:
        return prof, none
    A = np.column_stack([m[ok], np.ones(ok.sum())])
    (beta, c), *_ = np.linalg.lstsq(A, d[ok], rcond=None)
    resid = d[ok] - A @ np.array([beta, c])
    model = LagBiasModel(float(beta), float(c), float(np.sqrt(np.mean(resid ** 2))), int(ok.sum()))
    return dataclasses.replace(prof, H_lag2_mm=prof.H_mm + beta * m + c), model
