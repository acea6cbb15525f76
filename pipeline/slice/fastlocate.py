"""The fast path of binarise + locate: a few numba passes over the frame, one small kernel per bead
(the kernels are in :mod:`pipeline.slice.locate_kernels`).

It measures what :func:`pipeline.slice.binarise.binarise` followed by :func:`pipeline.slice.locate.locate` with
the ``gaussian`` estimator measures (the same fixed point of the same Gaussian-weighted centre of
mass, one centre per blob), at ~0.4 ms per 480 x 234 frame of ~400 beads on one core instead of
~5 ms.  All steps run in one compiled call (:func:`fast_locate`):

1. background (:func:`smooth_background`): the minimum over blocks of ``background_px`` (an
   erosion on a coarse grid), the maximum over 3 x 3 blocks of that (the dilation: together an
   opening), interpolated bilinearly between block centres.  It is smooth, so it cannot shift a
   highlight's centre; the signal is the frame minus it (float32).
2. level (:func:`signal_level`): the automatic level of :func:`pipeline.slice.binarise.auto_level`
   (Otsu's level, lowered to keep dim beads, >= 5 noise RMS above the pedestal) from one fine
   histogram of every third pixel in each direction; ``otsu`` and ``fixed`` as in binarise.
3. seeds: the local maxima of the signal above the level (found branch-free on whole rows).
4. blobs: a seed's area is the number of pixels above the level within ``round(size_px / 2) + 1``
   px, its mass their summed signal (areas outside [min_area_px, max_area_px] are dropped).  A seed
   near the border is flood-filled: a blob that touches the frame's outermost pixels is a bead cut
   by the border and is dropped (its centre is then within ~3 px of the edge for 5 px highlights).
   Of two seeds joined by a straight path above the level (one blob, e.g. a back bead touching a
   front bead) only the brighter is kept, as the blob estimators keep one centre per blob: the
   dimmer one's centre would be pulled ~0.5 px towards its neighbour.
5. refine: the Gaussian-weighted centre of mass (width ``size_px / 3.7``) iterated to its fixed
   point, as :func:`pipeline.slice.locate.gaussian_centres` (each step twice the distance to the window's
   centre of mass), from the seed moved by a 3-point parabola; separable weights in a window of
   +-ceil(2.5 sigma) px, clipped at the frame border (the weights beyond are < 0.2 %); it stops
   when a step is below ``REFINE_TOL_PX`` (2.1 steps per bead on average).  Seeds that converge
   onto one bead (within ``size_px / 4``) are merged, the brighter kept.

6. deblending (``deblend=True``, off by default): beads crowd as the flow develops (a back bead's
   highlight 3.5-6 px from a front bead's: ~5 % of the beads after a few tens of frames), and one
   centre per blob then misses ~2 % of the beads and pulls the kept centre of a merged pair by
   ~0.3 px.  With it, two maxima of one blob are two beads when the signal between them dips below
   ``DIP`` x the dimmer peak and they are at least ``MIN_PAIR_PX`` apart; every bead with a
   neighbour within 2 half-windows is refined again with its neighbours' spots (Gaussians of the
   window's width, amplitudes from the fixed-point masses) subtracted from the window's sums
   analytically (``DEBLEND_ROUNDS`` passes); and a window still elongated (covariance eigenvalue
   difference > ``SPLIT_EXCESS_PX2``) is split into two spots refined against each other, kept
   when they settle ``MIN_SPLIT_PX`` apart.  On 100 frames of the default movie: 99.7 % of the
   beads found at 0.028 px RMS instead of 97.7 % at 0.034 px, at ~0.7 ms per frame.  The extra
   (deep, crowded) beads raise the centre density below the layer, which moves the free surface
   of :func:`pipeline.slice.profiles.free_surface` ~0.1 mm down and costs the slice fit ~0.1 mm in R.

Coordinates follow OpenCV/trackpy: the centre of the top-left pixel is (0, 0); x is the column.
Optional ``row_spans`` restrict the work to a band of columns per row (cropping the empty area
above the free surface, see :func:`crop_spans`); the background is still estimated everywhere.
"""
from __future__ import annotations

import math

import numpy as np

from pipeline.slice.binarise import BinariseSettings
from pipeline.errors import InputError
from pipeline.slice.locate import Features, LocateSettings, kernels
from pipeline.slice.locate_kernels import LEVEL_STEP

REFINE_TOL_PX = 5e-3   # the refine stops when a step is below this (px); the error left is < 1e-3 px
REFINE_ITERS = 8       # and after this many steps in any case
FAST_METHODS = ("auto", "otsu", "fixed")  # binarise methods the fast path implements


KERNEL_DTYPES = (np.dtype(np.uint8), np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))


def kernel_image(img: np.ndarray) -> np.ndarray:
    """``img`` as a C-ordered array of one of :data:`KERNEL_DTYPES`: other integer frames become
    float64 (exact to 2^53 grey levels; the kernels work in float32 whatever the input), so that
    numba compiles (and caches) one specialisation per dtype of these four only."""
    img = np.ascontiguousarray(img)
    return img if img.dtype in KERNEL_DTYPES else img.astype(np.float64)


def supports(bset: BinariseSettings, lset: LocateSettings) -> bool:
    """True when :func:`fast_locate` measures what binarise + locate would with these settings."""
    return lset.method == "gaussian" and bset.method in FAST_METHODS and bset.background_px > 0


# ------------------------------------------------------------------------------------ background


def smooth_background(frame: np.ndarray, block_px: int, invert: bool = False) -> np.ndarray:
    """The smooth local background (rows, cols) float32 of a frame (step 1 of the module docstring)."""
    img = kernel_image(frame)
    top = np.float32(img.max()) if invert else np.float32(0)
    grey = top - img.astype(np.float32) if invert else img.astype(np.float32)
    return grey - kernels().frame_signal(img, max(int(block_px), 3), bool(invert), top, full_spans(*img.shape))


# ------------------------------------------------------------------------------------ level



def signal_level(signal: np.ndarray, method: str = "auto", step: int = LEVEL_STEP) -> float:
    """The threshold of :func:`pipeline.slice.binarise.auto_level` (or Otsu's) from one fine histogram.

    Parameters
    ----------
    signal : (rows, cols) float32, background removed
    method : "auto" (Otsu lowered to keep dim beads) or "otsu"
    step : every ``step``-th pixel in each direction is sampled
    """
    sig = np.ascontiguousarray(signal, np.float32)
    return float(kernels().signal_level(sig, int(step), method == "otsu", full_spans(*sig.shape))[0])


# ------------------------------------------------------------------------------------ the path

def refine_window(size_px: float) -> tuple[float, int]:
    """Gaussian width (px) and half-width of the refine window (px) for highlights of ``size_px``."""
    sigma = max(size_px / 3.7, 0.6)
    return sigma, int(math.ceil(2.5 * sigma))


def full_spans(rows: int, cols: int) -> np.ndarray:
    """Row spans covering the whole frame: (rows, 2) int64 [0, cols)."""
    span = np.zeros((rows, 2), np.int64)
    span[:, 1] = cols
    return span


def _running(reduce, a: np.ndarray, m: int) -> np.ndarray:
    """``reduce`` (np.min or np.max) over the window a[i - m : i + m + 1], the ends repeated beyond
    the array (scipy.ndimage's minimum/maximum_filter1d of size 2 m + 1, mode "nearest")."""
    padded = np.pad(a, m, mode="edge")
    return reduce(np.lib.stride_tricks.sliding_window_view(padded, 2 * m + 1), axis=1)


def crop_spans(x_px: np.ndarray, y_px: np.ndarray, shape: tuple[int, int], margin_px: float) -> np.ndarray:
    """Row spans (rows, 2) [lo, hi) holding every given bead centre with ``margin_px`` to spare.

    For each row, the columns from the leftmost to the rightmost centre within ``margin_px`` rows,
    widened by ``margin_px``: the empty area beyond the free surface is left out.  Rows no centre
    reaches get an empty span.
    """
    rows, cols = shape
    m = int(math.ceil(margin_px))
    r = np.clip(np.rint(y_px).astype(np.int64), 0, rows - 1)
    c = np.rint(x_px).astype(np.int64)
    lo = np.full(rows, cols + m, np.int64)
    hi = np.full(rows, -m - 1, np.int64)
    np.minimum.at(lo, r, c)  # per row, the outermost centres; then spread over +- m rows
    np.maximum.at(hi, r, c)
    lo = _running(np.min, lo, m) - m
    hi = _running(np.max, hi, m) + m + 1
    lo, hi = np.clip(lo, 0, cols), np.clip(hi, 0, cols)
    hi = np.maximum(hi, lo)
    return np.stack([lo, hi], 1)


def fast_locate(frame: np.ndarray, bset: BinariseSettings, lset: LocateSettings,
                row_spans: np.ndarray | None = None, deblend: bool = False) -> Features:
    """Bead centres of one frame by the fast path (see the module docstring).

    Parameters
    ----------
    frame : (rows, cols) uint8, uint16 or float array
    bset : binarise settings (method auto, otsu or fixed; ``background_px`` > 0)
    lset : locate settings (the estimator is the Gaussian window whatever ``lset.method`` says)
    row_spans : (rows, 2) int, optional
        Columns [lo, hi) searched in each row (:func:`crop_spans`); default the whole frame.
    deblend : bool
        Resolve touching highlights (step 6 of the module docstring) instead of keeping one centre
        per blob: more beads found, crowded ones more accurate, at ~1.8 x the cost.

    Returns
    -------
    Features: centres (x_px, y_px) in px; ``area_px`` the number of pixels above the level within
    ``round(size_px / 2) + 1`` px of the peak (the blob's area for an isolated highlight: the area
    cut ``max_area_px`` applies to this windowed area), ``mass`` their summed signal.
    """
    img = kernel_image(frame)
    if img.ndim != 2:
        raise ValueError(f"fast_locate needs a grey frame, got shape {img.shape}")
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        raise InputError("a frame has NaN or infinite grey levels: bead centres need finite pixel values")
    if bset.method not in FAST_METHODS:
        raise ValueError(f"fast_locate implements binarise methods {FAST_METHODS}, not {bset.method!r}")
    rows, cols = img.shape
    if row_spans is None:
        row_spans = full_spans(rows, cols)
    top = np.float32(img.max()) if bset.invert else np.float32(0)
    mode = {"fixed": 0, "auto": 1, "otsu": 2}[bset.method]
    sigma, half = refine_window(lset.size_px)
    area_half = max(2, int(round(lset.size_px / 2))) + 1
    x, y, mass, area, _ = kernels().locate(
        img, max(int(bset.background_px), 3), bool(bset.invert), top, mode, float(bset.threshold or 0.0),
        np.ascontiguousarray(row_spans, np.int64), int(lset.min_area_px), int(lset.max_area_px), area_half,
        2 * half, float(sigma), half, REFINE_ITERS, REFINE_TOL_PX, lset.size_px / 4, bool(deblend))
    return Features(x, y, mass, area)


def add_centres(hist: np.ndarray, x_px: np.ndarray, y_px: np.ndarray, oversample: int) -> None:
    """Add bead centres to a histogram of ``oversample`` cells per pixel, in place.

    Cell (r, c) holds the centres with ``floor((y + 1/2) oversample) = r`` and likewise for x (the
    pixel (0, 0) covers [-1/2, 1/2]^2); centres beyond the edge go to the edge cells, as
    ``np.add.at`` with clipped indices would put them, at a tenth of its cost.

    Parameters
    ----------
    hist : (rows * oversample, cols * oversample) float array, updated in place
    x_px, y_px : (n,) centres (px)
    """
    kernels().add_centres(hist, np.ascontiguousarray(x_px, np.float64), np.ascontiguousarray(y_px, np.float64),
                          int(oversample))
