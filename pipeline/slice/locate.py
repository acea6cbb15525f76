"""Locate bead centres: the centre of mass of each white blob, refined from the grey levels.

Estimators (``LocateSettings.method``), and when each applies:

* ``binary``: the blob's binary centroid, as in the paper; pixel-locked at ~0.1 px for a ~5 px
  highlight.
* ``grey``: the centre of mass of the background-removed grey levels over the blob grown by one
  pixel; a few hundredths of a pixel.
* ``gaussian``: a Gaussian-weighted centre of mass (width ``size_px / 3.7``) iterated to its fixed
  point: no pixel locking, near the noise limit for compact, Gaussian-like highlights (the
  synthetic slice's ~5 px highlights).  One centre per blob.
* ``disc``: for large, blurry particles on a cluttered background (microscope frames of ~11 px
  particles, where ``size_px`` is a generous window, as trackpy's ``diameter``).  Each blob is
  searched for the local maxima of the band-passed signal (:func:`pipeline.slice.binarise.band_pass`),
  so particles merged into one blob, or sitting on a faint halo or fibre, each get their own start;
  each start is refined by the centre of mass in a disc of the particle's size, iterated to its
  fixed point (:func:`disc_centres`).  Fixed points closer than ``size_px / 2`` are one particle.
* ``dense``: large beads filmed as discs (dark on a backlight with ``invert``, or bright), touching
  or overlapping so that binarising merges them: distance-transform maxima split the blobs and a
  circle is fitted to each bead's free edge (:mod:`pipeline.slice.separate`).  It works on the frame
  itself (:func:`pipeline.slice.separate.separate_discs`), not on this module's mask and signal.
* ``trackpy``: trackpy's own refinement from our starts (for comparison only).
* ``auto``: ``gaussian`` below ``DISC_MIN_SIZE_PX`` (8 px), ``disc`` from there to
  ``DENSE_MIN_SIZE_PX`` (15 px), ``dense`` from 15 px (:func:`choose_method`).  A Gaussian window of width size/3.7 is the matched filter of an
  isolated Gaussian spot (best there), but at size 11 its sigma = 3 px window reaches neighbours
  and clutter ~8 px away; the band-passed disc is robust to them (see docs/locate.md).

Border rule: a bead cut by the image border has a biased centroid, so it is dropped.  Blob
estimators drop every blob reaching the frame's outermost row or column (its highlight is cut at
the threshold level; the Gaussian window of a kept blob is clipped to the frame, where the signal
beyond the blob is ~0).  ``disc`` drops every feature whose window does not lie wholly inside the
frame.  Blobs outside the area range are dropped too (``disc`` applies only the smallest area: a
large blob is just a region holding several particles).

Coordinates follow OpenCV/trackpy: the centre of the top-left pixel is (0, 0); x is the column.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.slice.binarise import band_pass, disc

_CROSS = np.ones((3, 3), np.uint8)

METHODS = ("auto", "binary", "grey", "gaussian", "disc", "dense", "trackpy")
DISC_MIN_SIZE_PX = 8.0  # method "auto" switches from the Gaussian window to the disc at this size
DENSE_MIN_SIZE_PX = 15.0  # and from the disc to the dense discs' separation at this size


@dataclass(frozen=True)
class LocateSettings:
    """Blob selection and centroid estimator (from the scene's ``[locate]`` table)."""

    method: str = "auto"      # one of METHODS
    min_area_px: int = 5
    max_area_px: int = 100
    size_px: float = 5.0      # particle (highlight) diameter (px)
    noise_px: float = 1.0     # disc: Gaussian noise-filter width of the band-pass (px)


@dataclass(frozen=True)
class Features:
    """Beads located in one frame; all arrays (n,)."""

    x_px: np.ndarray
    y_px: np.ndarray
    mass: np.ndarray      # summed background-removed grey level (disc: window-weighted band-passed)
    area_px: np.ndarray   # binary blob area (disc: of the blob the particle was found in)
    diameter_px: np.ndarray | None = None  # dense: each bead's diameter (px), 2 sqrt(area / pi)
    resolved: np.ndarray | None = None     # dense: int8, 0 alone in its blob, 1 split out of a merged blob

    def __len__(self) -> int:
        return self.x_px.size


def _empty() -> Features:
    z = np.zeros(0)
    return Features(z, z, z, np.zeros(0, np.int32))


def choose_method(method: str, size_px: float) -> str:
    """The estimator a ``method`` setting stands for: ``auto`` picks by particle size.

    Below ``DISC_MIN_SIZE_PX`` (compact highlights, ~5 px) the matched Gaussian window is near the
    noise limit and one blob is one bead.  At and above it (large, blurry particles with halos,
    neighbours merged into one blob) the ``disc`` estimator on the band-passed signal applies; from
    ``DENSE_MIN_SIZE_PX`` on, beads are discs many pixels across whose edges locate them (``dense``).
    """
    if method not in METHODS:
        raise ValueError(f"unknown locate method {method!r} (expected one of {', '.join(METHODS)})")
    if method != "auto":
        return method
    if size_px >= DENSE_MIN_SIZE_PX:
        return "dense"
    return "disc" if size_px >= DISC_MIN_SIZE_PX else "gaussian"


def grow_labels(labels: np.ndarray) -> np.ndarray:
    """Grow each label by one pixel (8-neighbourhood) without merging neighbours.

    A background pixel next to exactly one label joins it; one touching two labels stays background.
    """
    lab = labels.astype(np.float32)
    hi = cv2.dilate(lab, _CROSS)
    lo = -cv2.dilate(np.where(labels > 0, -lab, -np.float32(3e7)), _CROSS)
    ring = (labels == 0) & (hi > 0) & (hi == lo)
    return np.where(ring, hi.astype(np.int32), labels)


def blobs(mask: np.ndarray, settings: LocateSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Label the blobs, grow them by one pixel and select them.

    Returns
    -------
    labels : (rows, cols) int32, 0 = background; each blob grown by a one-pixel ring
    keep : (m + 1,) bool, per label: inside the area range and not reaching the outermost
        row or column of the frame (a blob that does is a highlight cut by the border)
    area : (m + 1,) int, binary (ungrown) area per label
    centroid : (m + 1, 2) float, binary centroid (x, y) per label
    """
    n, labels, stats, centroid = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    rows, cols = mask.shape
    x0, y0, w, h, area = stats[:, 0], stats[:, 1], stats[:, 2], stats[:, 3], stats[:, 4]
    inside = (x0 > 0) & (y0 > 0) & (x0 + w < cols) & (y0 + h < rows)
    keep = inside & (area >= settings.min_area_px) & (area <= settings.max_area_px)
    keep[0] = False
    return grow_labels(labels), keep, area, centroid


def grey_centres(labels: np.ndarray, signal: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass of ``signal`` (clipped at 0) per label; returns ((n, 2) centres, (n,) mass)."""
    flat = labels.ravel()
    idx = np.flatnonzero(flat)
    lab = flat[idx]
    w = np.maximum(signal.ravel()[idx], 0).astype(np.float64)
    cols = labels.shape[1]
    ys, xs = np.divmod(idx, cols)
    m = np.bincount(lab, weights=w, minlength=n)
    sx = np.bincount(lab, weights=w * xs, minlength=n)
    sy = np.bincount(lab, weights=w * ys, minlength=n)
    safe = np.maximum(m, 1e-12)
    return np.stack([sx / safe, sy / safe], 1), m


def kernels():
    """The numba kernels of the Gaussian and disc estimators (:mod:`pipeline.slice.locate_kernels`),
    imported on first use: numba is loaded only by what locates beads.  Their cache files are verified
    first (:func:`pipeline.kernel_cache.verify`)."""
    from pipeline import kernel_cache
    from pipeline.slice import locate_kernels

    return kernel_cache.verify(locate_kernels)


def gaussian_centres(signal: np.ndarray, start: np.ndarray, size_px: float, iters: int = 8) -> np.ndarray:
    """Gaussian-weighted centre of mass, iterated to its fixed point (no pixel locking).

    The window is a Gaussian of width ``size_px / 3.7`` (the width of a ``size_px`` highlight)
    centred on the current estimate; at the fixed point the estimate is the spot's centre, and a
    uniform pedestal or a distant neighbour contributes no bias.

    Parameters
    ----------
    signal : (rows, cols) float array, background removed
    start : (n, 2) starting centres (x, y)
    size_px : float
        Typical highlight diameter (px).

    Returns
    -------
    (n, 2) refined centres (x, y).
    """
    sigma = max(size_px / 3.7, 0.6)
    half = int(np.ceil(3 * sigma))
    return kernels().gauss_refine(np.ascontiguousarray(signal, np.float32), np.ascontiguousarray(start[:, 0], np.float64),
                         np.ascontiguousarray(start[:, 1], np.float64), float(sigma), half, iters)


def trackpy_centres(signal: np.ndarray, start: np.ndarray, size_px: float) -> np.ndarray:
    """trackpy's own centre-of-mass refinement from our starting positions (for comparison)."""
    from trackpy.refine import refine_com

    radius = max(2, int(round(size_px / 2)) + 1)
    coords = start[:, ::-1].copy()  # trackpy wants (row, col)
    out = refine_com(signal, signal, radius, coords)
    return out[["x", "y"]].to_numpy()


def disc_centres(signal: np.ndarray, start: np.ndarray, size_px: float, iters: int = 100,
                 tol_px: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre of mass in a disc of the particle's size, iterated to its fixed point.

    The window is the disc of radius ``r = (size_px - 1) / 2`` (for an odd size, the pixels within
    ``r`` of a centred pixel) with its outer pixel ring tapered linearly: weight
    ``clip(r - distance, 0, 1)``.  The taper makes the centre of mass a continuous function of the
    window's (sub-pixel) position, so the iteration ``c <- centre_of_mass(window at c)`` has a
    well-defined fixed point, which for a radially symmetric particle is its centre (no pixel
    locking; a pedestal or halo symmetric about the centre adds no bias).  The map contracts
    towards the particle (linear convergence, ratio q); iteration stops when the estimated distance
    to the fixed point, ``step * max(q / (1 - q), 1)`` with q the ratio of the last two steps, is
    below ``tol_px``.

    Parameters
    ----------
    signal : (rows, cols) float array, >= 0 (the band-passed signal)
    start : (n, 2) float array
        Starting centres (x, y) in px.
    size_px : float
        Particle diameter (px).
    iters, tol_px : iteration limit and convergence tolerance (px)

    Returns
    -------
    centres : (n, 2) float array, (x, y) px
    mass : (n,) float array, the window-weighted signal at the fixed point
    valid : (n,) bool array
        True where the iteration converged with the window wholly inside the frame and holding
        signal; False for cut beads (window crosses the border), empty windows, and starts that
        did not settle within ``iters`` steps.
    """
    radius = max((size_px - 1.0) / 2.0, 1.0)
    start = np.asarray(start, np.float64).reshape(-1, 2)
    return kernels().disc_refine(np.ascontiguousarray(signal, np.float32), np.ascontiguousarray(start[:, 0]),
                        np.ascontiguousarray(start[:, 1]), float(radius), int(iters), float(tol_px))


def peak_starts(mask: np.ndarray, smooth: np.ndarray, size_px: float, min_area_px: int
                ) -> tuple[np.ndarray, np.ndarray]:
    """Starting centres for the disc estimator: the local maxima of ``smooth`` inside the blobs.

    A local maximum is a pixel with positive signal, no smaller than every pixel within the disc
    of diameter ``size_px`` around it, inside a blob of at least ``min_area_px`` pixels.  A blob
    holding several particles (merged, or on a fibre) thus yields one start per particle.

    Parameters
    ----------
    mask : (rows, cols) uint8, 255 on particles
    smooth : (rows, cols) float32, >= 0, the band-passed signal
    size_px : float, particle diameter (px)
    min_area_px : int, smallest blob searched

    Returns
    -------
    starts : (n, 2) float array, (x, y) px of the maxima
    area : (n,) int32, binary area of the blob each maximum lies in
    """
    _, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    big = stats[:, cv2.CC_STAT_AREA] >= min_area_px
    big[0] = False
    peak = (smooth > 0) & (smooth >= cv2.dilate(smooth, disc(int(round(size_px))))) & big[labels]
    rows, cols = np.nonzero(peak)
    return np.stack([cols, rows], 1).astype(np.float64), stats[labels[rows, cols], cv2.CC_STAT_AREA].astype(np.int32)


def merge_close(centres: np.ndarray, mass: np.ndarray, distance_px: float) -> np.ndarray:
    """Keep one feature of each group closer than ``distance_px``: the heaviest (greedy by mass).

    Returns the (n,) indices kept, heaviest first.
    """
    order = np.argsort(-mass, kind="stable")
    keep = np.ones(order.size, bool)
    # pairs (i, j), i < j in mass order: i is the heavier; visiting them sorted by i makes keep[i] final
    from scipy.spatial import cKDTree  # here: importing it costs a run's start-up ~0.1 s

    pairs = cKDTree(centres[order]).query_pairs(distance_px, output_type="ndarray")
    if len(pairs):
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    for i, j in pairs:
        if keep[i]:
            keep[j] = False
    return order[keep]


def locate_disc(mask: np.ndarray, signal: np.ndarray, settings: LocateSettings) -> Features:
    """The ``disc`` estimator: band-pass, local maxima in the blobs, disc centre of mass.

    Features whose fixed points lie closer than ``size_px / 2`` (overlapping by more than half a
    diameter: one particle) are merged, keeping the heavier.  ``mass`` is the window-weighted
    band-passed signal; ``area_px`` the binary area of the blob the particle was found in.
    """
    smooth = band_pass(signal, settings.size_px, settings.noise_px)
    starts, area = peak_starts(mask, smooth, settings.size_px, settings.min_area_px)
    if len(starts) == 0:
        return _empty()
    centres, mass, valid = disc_centres(smooth, starts, settings.size_px)
    centres, mass, area = centres[valid], mass[valid], area[valid]
    if len(centres) == 0:
        return _empty()
    k = merge_close(centres, mass, settings.size_px / 2)
    return Features(centres[k, 0].copy(), centres[k, 1].copy(), mass[k], area[k])


def locate(mask: np.ndarray, signal: np.ndarray, settings: LocateSettings) -> Features:
    """Bead centres in one binarised frame, by the estimator ``settings.method`` names.

    ``auto`` is resolved by :func:`choose_method`; ``disc`` goes to :func:`locate_disc`; the others
    take one centre per selected blob (:func:`blobs`).

    Parameters
    ----------
    mask : (rows, cols) uint8, 255 on beads (from :func:`pipeline.slice.binarise.binarise`)
    signal : (rows, cols) float32, background-removed grey levels
    settings : LocateSettings

    Returns
    -------
    Features with centres (x_px, y_px) in pixels.
    """
    method = choose_method(settings.method, settings.size_px)
    if method == "dense":
        raise ValueError("the dense estimator works on the frame itself: call "
                         "pipeline.slice.separate.separate_discs(frame, size_px, invert)")
    if method == "disc":
        return locate_disc(mask, signal, settings)
    labels, keep, area, centroid = blobs(mask, settings)
    n = keep.size
    if not keep.any():
        return _empty()
    if method == "binary":
        centres = centroid
        _, mass = grey_centres(labels, signal, n)
    else:
        centres, mass = grey_centres(labels, signal, n)
        if method == "gaussian":
            centres = centres.copy()
            centres[keep] = gaussian_centres(signal, centres[keep], settings.size_px)
        elif method == "trackpy":
            centres = centres.copy()
            centres[keep] = trackpy_centres(signal, centres[keep], settings.size_px)
    k = keep
    return Features(centres[k, 0].copy(), centres[k, 1].copy(), mass[k], area[k].astype(np.int32))
