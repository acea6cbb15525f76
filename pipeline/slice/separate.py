"""Separate touching and overlapping beads: large discs packed so densely that they merge into one blob.

The ``dense`` estimator of :mod:`pipeline.slice.locate`, for beads many pixels across (~10-60 px)
filmed as discs (dark on a backlight, inverted first, or bright), whose neighbours touch or overlap
slightly so that binarising merges them into blobs of hundreds of beads.  Steps (one small function
each):

1. signal (:func:`disc_signal`): the frame (inverted for dark beads) minus its smooth background
   (:func:`pipeline.slice.fastlocate.smooth_background`'s block opening, blocks of three diameters:
   every such block holds some backlight between the beads);
2. mask (:func:`bead_mask`): the signal above half the typical bead's peak, which for a disc's
   blurred edge lies half-way up the edge, at the disc's boundary;
3. starts (:func:`distance_peaks`): the maxima of the mask's distance transform within
   ``MIN_SEPARATION`` diameters (the centre of a disc is its point farthest from the background, and
   for two touching or slightly overlapping discs the neck between them is a saddle of the distance
   map, not a maximum), at least ``DT_MIN_FRACTION`` of the radius deep; maxima closer than
   ``MERGE_FRACTION`` of a diameter are one, the deeper kept;
4. refine (:func:`fit_discs`, kernel :func:`pipeline.slice.locate_kernels.edge_circle_refine`): rays
   cast from the start find where the signal falls through the level going out; a ray that runs
   into a touching neighbour finds no such crossing and is left out, so the circle fitted to the
   crossings is the bead's own free edge: its centre is unbiased by the neighbours (a centre of mass
   would be pulled towards them) and sub-pixel; the fit is repeated ``EDGE_ITERS`` times from the new
   centre, and a start with fewer than ``EDGE_MIN_RAYS`` free-edge points is not a bead;
5. diameter: twice the fitted radius; how each bead was resolved (:data:`ISOLATED`: alone in its
   binary blob; :data:`SPLIT`: cut out of a blob holding several); and, over many beads, the bead
   populations (:func:`classify_sizes`: one or two).

Beads whose window (radius + 1.5 px) leaves the frame are dropped (a cut bead's centre is biased),
as are distance maxima deeper than ``MAX_DEPTH_FACTOR`` x their median (a dark frame border or a
large stain, not a bead).

Coordinates follow OpenCV/trackpy: the centre of the top-left pixel is (0, 0); x is the column.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.slice.binarise import disc

ISOLATED = 0   # ``resolved`` code: the bead was alone in its binary blob
SPLIT = 1      # ``resolved`` code: the bead was cut out of a blob holding several
RESOLVED_NAMES = {ISOLATED: "isolated", SPLIT: "split"}
DT_MIN_FRACTION = 0.35   # a start lies at least this fraction of size_px / 2 from the background
MIN_SEPARATION = 0.45    # distance maxima are searched within this fraction of size_px (diameter)
MERGE_FRACTION = 0.33    # maxima closer than this fraction of size_px are one bead
MAX_DEPTH_FACTOR = 2.0   # maxima deeper than this times the median depth are not beads
PEAK_FLOOR = 0.2        # bead_mask: maxima below this fraction of the 99.5th percentile are noise
MIN_CLASS_SHARE = 0.1   # classify_sizes: each population holds at least this share of the beads
CLASS_SEPARATION = 4.0  # and their median diameters differ by this many robust spreads
MIN_CLASS_RATIO = 1.1   # and by at least this ratio
EDGE_RAYS = 48          # rays cast from each centre to find its edge
EDGE_ITERS = 3          # circle fits, each from the last centre
EDGE_STEP_PX = 0.5      # sampling step along a ray (px); the crossing is interpolated linearly
EDGE_MIN_RAYS = 10      # fewer free-edge points: not a bead (a blob's interior, a stain)


def disc_signal(frame: np.ndarray, size_px: float, invert: bool) -> np.ndarray:
    """The frame (``max - frame`` if ``invert``) minus its smooth background, (rows, cols) float32.

    The background is the block opening of :func:`pipeline.slice.fastlocate.smooth_background`
    with blocks of three diameters.
    """
    from pipeline.slice.fastlocate import full_spans, kernel_image
    from pipeline.slice.locate import kernels

    img = kernel_image(frame)
    top = np.float32(img.max()) if invert else np.float32(0)
    block = max(int(round(3 * size_px)), 3)
    return kernels().frame_signal(img, block, bool(invert), top, full_spans(*img.shape))


def one_per_plateau(peak: np.ndarray, value: np.ndarray) -> np.ndarray:
    """Thin local maxima (bool, in place) so that a plateau of equal values counts once or a few times:
    a maximum whose upper or left neighbour is as high is dropped (the plateau keeps its upper-left
    rim).  Returns ``peak``."""
    peak[1:, :] &= value[1:, :] > value[:-1, :]
    peak[:, 1:] &= value[:, 1:] > value[:, :-1]
    return peak


def bead_mask(signal: np.ndarray, size_px: float) -> tuple[np.ndarray, float]:
    """(mask uint8 0/255, level): the signal above half the typical bead's peak.

    The typical peak is the median of the maxima of the lightly smoothed signal (one per bead: within
    ``MIN_SEPARATION`` diameters) that reach ``PEAK_FLOOR`` of its 99.5th percentile.  Half of it is
    the edge of a uniform disc; a median is not moved by a few much brighter areas (a dark frame
    border read inverted), which pull Otsu's level above the beads.
    """
    sig = np.asarray(signal, np.float32)
    # on a frame halved in each direction when the beads are large: the level needs no finer grid
    half = size_px >= 16 and min(sig.shape) >= 16
    small = cv2.pyrDown(sig) if half else sig
    scale = 2.0 if half else 1.0
    smooth = cv2.GaussianBlur(small, (0, 0), max(size_px / 8 / scale, 0.7))
    window = max(3, int(round(MIN_SEPARATION * size_px / scale)) | 1)
    top = float(np.percentile(smooth[::2, ::2], 99.5))
    peak = (smooth >= cv2.dilate(smooth, disc(window))) & (smooth > PEAK_FLOOR * top)
    values = smooth[one_per_plateau(peak, smooth)]
    level = 0.5 * float(np.median(values)) if values.size else top
    return np.where(sig > level, np.uint8(255), np.uint8(0)), level


def distance_peaks(mask: np.ndarray, size_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Starting centres of the discs: maxima of the mask's distance transform.

    Parameters
    ----------
    mask : (rows, cols) uint8, 255 on beads
    size_px : float, typical bead diameter (px)

    Returns
    -------
    starts : (n, 2) float, (x, y) px of the maxima
    depth : (n,) float32, the distance to the background there (px, ~ the radius)
    blob : (n,) int32, the label of the mask's connected blob each lies in (8-connected)
    """
    from pipeline.slice.locate import merge_close

    dist = cv2.distanceTransform(mask, cv2.DIST_L2, cv2.DIST_MASK_5)
    window = max(3, int(round(MIN_SEPARATION * size_px)) | 1)
    peak = (dist >= cv2.dilate(dist, disc(window))) & (dist >= DT_MIN_FRACTION * size_px / 2)
    one_per_plateau(peak, dist)
    row, col = np.nonzero(peak)
    if row.size == 0:
        return np.zeros((0, 2)), np.zeros(0, np.float32), np.zeros(0, np.int32)
    starts = np.stack([col, row], 1).astype(np.float64)
    depth = dist[row, col]
    keep = merge_close(starts, depth.astype(np.float64), MERGE_FRACTION * size_px)
    starts, depth, row, col = starts[keep], depth[keep], row[keep], col[keep]
    # far deeper than the typical bead: a dark frame border or a stain
    ok = depth <= MAX_DEPTH_FACTOR * float(np.median(depth))
    starts, depth, row, col = starts[ok], depth[ok], row[ok], col[ok]
    _, labels = cv2.connectedComponents(mask, connectivity=8, ltype=cv2.CV_32S)
    return starts, depth, labels[row, col]


def resolved_codes(blob: np.ndarray) -> np.ndarray:
    """(n,) int8: :data:`SPLIT` where another bead shares the blob, else :data:`ISOLATED`."""
    counts = np.bincount(blob)
    return np.where(counts[blob] > 1, SPLIT, ISOLATED).astype(np.int8)


@dataclass(frozen=True)
class DiscFits:
    """Circles fitted to the disc-like blobs of one signal; all arrays (n,) but ``centres`` (n, 2)."""

    centres: np.ndarray    # (x, y) px
    radius_px: np.ndarray  # fitted radius (px; the start's depth where no fit)
    fitted: np.ndarray     # bool: enough free-edge points, radius within a factor 2 of the start's depth
    n_edge: np.ndarray     # free-edge points of the fit (of EDGE_RAYS)
    residual_px: np.ndarray  # RMS distance of the edge points from the circle (px)
    depth_px: np.ndarray   # the distance map at the start (px): ~ the radius for a disc
    mass: np.ndarray       # signal summed over the disc
    blob: np.ndarray       # label of the binary blob the start lay in


def fit_discs(signal: np.ndarray, level: float, mask: np.ndarray, size_px: float) -> DiscFits:
    """Steps 3-4 of the module docstring on a background-removed signal and its mask.

    ``n_edge`` counts the free-edge points of each fit (out of ``EDGE_RAYS``).
    """
    from pipeline.slice.locate import kernels

    starts, depth, blob = distance_peaks(mask, size_px)
    radius = np.ascontiguousarray(depth, np.float64) + 0.5
    centres, edge_radius, n_edge, mass, resid = kernels().edge_circle_refine(
        np.ascontiguousarray(signal, np.float32), np.float32(level), np.ascontiguousarray(starts[:, 0]),
        np.ascontiguousarray(starts[:, 1]), radius, EDGE_RAYS, EDGE_ITERS, EDGE_STEP_PX)
    fitted = (n_edge >= EDGE_MIN_RAYS) & (edge_radius > 0.5 * radius) & (edge_radius < 2.0 * radius)
    return DiscFits(centres, np.where(fitted, edge_radius, radius), fitted, n_edge, resid, depth, mass, blob)


def separate_discs(frame: np.ndarray, size_px: float, invert: bool, min_area_px: int = 0):
    """Centres, diameters and resolution of the disc-like beads of one frame (steps 1-5 above).

    Parameters
    ----------
    frame : (rows, cols) grey array (uint8, uint16 or float)
    size_px : float, typical bead diameter (px); populations from ~0.6 to ~2 x it are found
    invert : bool, dark beads on a bright background
    min_area_px : int, smallest bead area kept (px; 0: (size_px / 4)^2)

    Returns
    -------
    Features with ``diameter_px`` (px) and ``resolved`` (int8 codes :data:`ISOLATED`, :data:`SPLIT`).
    """
    from pipeline.slice.locate import Features, _empty

    signal = disc_signal(frame, size_px, invert)
    mask, level = bead_mask(signal, size_px)
    fits = fit_discs(signal, level, mask, size_px)
    if len(fits.centres) == 0:
        return _empty()
    rows, cols = signal.shape
    x, y, r = fits.centres[:, 0], fits.centres[:, 1], fits.radius_px
    inside = (x - r - 1.5 >= 0) & (y - r - 1.5 >= 0) & (x + r + 1.5 <= cols - 1) & (y + r + 1.5 <= rows - 1)
    area = np.pi * r * r
    keep = fits.fitted & inside & (area >= (min_area_px or (size_px / 4) ** 2))
    return Features(x[keep].copy(), y[keep].copy(), fits.mass[keep], np.rint(area[keep]).astype(np.int32),
                    diameter_px=2 * r[keep], resolved=resolved_codes(fits.blob)[keep])


def classify_sizes(diameter_px: np.ndarray) -> tuple[np.ndarray, tuple[float, ...]]:
    """Split beads into two populations by diameter when there are two, else one.

    Otsu's split of the diameters gives two classes; they are two populations when each holds at
    least ``MIN_CLASS_SHARE`` of the beads and their medians differ by more than
    ``CLASS_SEPARATION`` times the pooled robust spread (MAD x 1.48) and by ``MIN_CLASS_RATIO``.

    Parameters
    ----------
    diameter_px : (n,) float array

    Returns
    -------
    klass : (n,) int64, 0 for the smaller population, 1 for the larger (all 0 for one population)
    diameters : the median diameter of each class (px), smaller first
    """
    d = np.asarray(diameter_px, np.float64)
    if d.size < 4 or not np.all(np.isfinite(d)):
        return np.zeros(d.size, np.int64), ((float(np.median(d)),) if d.size else ())
    # Otsu's split of the sorted diameters, exact: the largest between-class variance w0 w1 (m0 - m1)^2
    v = np.sort(d)
    k = np.arange(1, v.size)
    head = np.cumsum(v)[:-1]
    between = k * (v.size - k) * (head / k - (v.sum() - head) / (v.size - k)) ** 2
    i = int(np.argmax(between))
    cut = 0.5 * (v[i] + v[i + 1])
    small, large = d[d <= cut], d[d > cut]
    one = np.zeros(d.size, np.int64), (float(np.median(d)),)
    if min(small.size, large.size) < MIN_CLASS_SHARE * d.size:
        return one
    spread = 1.4826 * np.sqrt(0.5 * (np.median(np.abs(small - np.median(small))) ** 2
                                     + np.median(np.abs(large - np.median(large))) ** 2))
    lo, hi = float(np.median(small)), float(np.median(large))
    if hi - lo <= CLASS_SEPARATION * max(spread, 0.25) or hi < MIN_CLASS_RATIO * lo:
        return one
    return (d > cut).astype(np.int64), (lo, hi)
