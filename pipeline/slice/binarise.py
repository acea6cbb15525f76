"""Binarise frames: bright beads become white blobs on a black background.

Uneven illumination is removed first with a morphological top-hat (the frame minus its opening by a
disc larger than a blob), so one global threshold serves the whole frame.  The threshold is automatic
by default (Otsu's level, lowered to keep dim beads: see :func:`auto_level`), Otsu's own, a fixed grey
level, or adaptive (local mean) on request.  ``invert`` handles dark particles on a bright background.

:func:`band_pass` is the extra preprocessing of the ``disc`` centroid estimator (large, blurry
particles on a noisy background, see :mod:`pipeline.slice.locate`): a Gaussian noise filter minus the local
mean over one particle size (Crocker & Grier 1996).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class BinariseSettings:
    """How frames are binarised (built from the scene's ``[binarise]`` table)."""

    method: str = "auto"          # "auto", "otsu", "fixed" or "adaptive"
    threshold: float | None = None  # grey level above background, for "fixed"
    invert: bool = False
    background_px: int = 15       # top-hat disc diameter (px), > blob size
    block_px: int = 21            # adaptive neighbourhood (px), odd


def disc(size_px: int) -> np.ndarray:
    size = max(3, int(size_px) | 1)
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size))


def remove_background(frame: np.ndarray, settings: BinariseSettings) -> np.ndarray:
    """The frame's signal above its local background (top-hat), as float32.

    Parameters
    ----------
    frame : (rows, cols) uint8, uint16 or float array
    settings : BinariseSettings

    Returns
    -------
    (rows, cols) float32 array, >= 0: bright blobs with the background removed.
    """
    integer = frame.dtype in (np.uint8, np.uint16)
    if integer and settings.invert:
        grey = frame.max() - frame  # exact in the frame's own dtype
    else:
        grey = frame
    img = grey.astype(np.float32, copy=False)
    if settings.invert and not integer:
        img = float(img.max()) - img
    if settings.background_px <= 0:
        return img - float(np.median(img))
    # the opening (erosion then dilation by a disc larger than a blob) is the local background; it
    # is blurred so that its steps do not shift the centres of the highlights that sit on it.  On
    # integer frames it is taken in their dtype: the same minima and maxima, ~3x faster in OpenCV
    k = disc(settings.background_px)
    background = cv2.morphologyEx(grey if integer else img, cv2.MORPH_OPEN, k).astype(np.float32, copy=False)
    size = k.shape[0]
    background = cv2.blur(background, (size, size))
    return img - background


def otsu_level(signal: np.ndarray, bins: int = 256) -> float:
    """Otsu's threshold of a float image (maximises the between-class variance)."""
    lo, hi = float(signal.min()), float(signal.max())
    if hi <= lo:
        return hi
    hist, edges = np.histogram(signal, bins=bins, range=(lo, hi))
    hist = hist.astype(np.float64)
    centres = (edges[:-1] + edges[1:]) / 2
    w0 = np.cumsum(hist)
    w1 = w0[-1] - w0
    m0 = np.cumsum(hist * centres)
    mu0 = m0 / np.maximum(w0, 1)
    mu1 = (m0[-1] - m0) / np.maximum(w1, 1)
    between = w0 * w1 * (mu0 - mu1) ** 2
    return float(centres[int(np.argmax(between))])


def auto_level(signal: np.ndarray) -> float:
    """Otsu's level lowered to keep dim highlights: half of it, but >= 5 noise RMS above the pedestal.

    Otsu splits background from the bright highlights; beads further from the glass are dimmer and
    would fall below it.  The background's pedestal and noise are the median and MAD of the pixels
    below Otsu's level.
    """
    otsu = otsu_level(signal)
    below = signal[signal < otsu]
    if below.size == 0:
        return otsu
    sample = below[:: max(1, below.size // 20000)]
    ped = float(np.median(sample))
    noise = 1.4826 * float(np.median(np.abs(sample - ped)))
    return max(0.5 * otsu, ped + 5.0 * noise)


def threshold(signal: np.ndarray, settings: BinariseSettings) -> np.ndarray:
    """Binary mask (uint8, 0/255) of the background-removed signal."""
    if settings.method == "fixed":
        level = float(settings.threshold)
        return np.where(signal > level, 255, 0).astype(np.uint8)
    if settings.method == "adaptive":
        block = max(3, int(settings.block_px) | 1)
        local = cv2.blur(signal, (block, block))
        floor = otsu_level(signal) * 0.5
        return np.where((signal > local) & (signal > floor), 255, 0).astype(np.uint8)
    level = otsu_level(signal) if settings.method == "otsu" else auto_level(signal)
    return np.where(signal > level, 255, 0).astype(np.uint8)


def binarise(frame: np.ndarray, settings: BinariseSettings) -> tuple[np.ndarray, np.ndarray]:
    """Binarise one frame.

    Returns
    -------
    mask : (rows, cols) uint8, 255 on beads
    signal : (rows, cols) float32, the background-removed grey levels (used to refine centres)
    """
    signal = remove_background(frame, settings)
    return threshold(signal, settings), signal


def band_pass(signal: np.ndarray, size_px: float, noise_px: float) -> np.ndarray:
    """Band-passed signal for centroiding large particles: noise filtered, local mean removed, >= 0.

    The signal is smoothed by a Gaussian of width ``noise_px`` (the camera noise's correlation
    length, ~1 px: it averages pixel noise and keeps any feature a few pixels across), and the mean
    over a ``size_px`` square box (the nearest odd size) is subtracted, which removes what varies
    more slowly than a particle (halos, out-of-focus neighbours, residual background).  Negative
    values are set to 0 so that they carry no weight in a centre of mass.

    Parameters
    ----------
    signal : (rows, cols) float array
        Background-removed grey levels (from :func:`remove_background`), particles bright.
    size_px : float
        Particle diameter (px).
    noise_px : float
        Gaussian noise-filter width sigma (px); 0 = no noise filter.

    Returns
    -------
    (rows, cols) float32 array, >= 0.
    """
    img = np.asarray(signal, np.float32)
    # beyond the frame, repeat the edge pixels (the local background for a particle whose window
    # fits in the frame): a mirrored border would add a phantom image of a particle next to the
    # edge, and a truncated average an asymmetric one, both biasing its centre
    edge = cv2.BORDER_REPLICATE
    smooth = cv2.GaussianBlur(img, (0, 0), noise_px, borderType=edge) if noise_px > 0 else img
    box = max(3, int(round(size_px)) | 1)
    local_mean = cv2.blur(img, (box, box), borderType=edge)
    return np.maximum(smooth - local_mean, 0.0)
