"""Guess the locate parameters from the frames themselves: polarity, bead size and estimator.

:func:`guess_parameters` looks at up to ``MAX_FRAMES`` frames and returns a :class:`Guess` that says
what it chose and why.  The steps, one small function each:

1. polarity (:func:`polarity_scores`): both readings of the frame are tried, beads bright on a
   dark background and beads dark on a bright one.  For each, the frame minus its smooth background
   (:func:`pipeline.slice.separate.disc_signal`) is split at half its typical bead's peak and a circle is fitted to
   the free edge of every blob (:func:`pipeline.slice.separate.fit_discs`).  Real beads are round
   under the right reading; under the wrong one the "beads" are the gaps between them (triangles
   between touching discs, the irregular background around highlights) and fit circles badly.  The
   score of a reading is the area of its round blobs (circle residual below ``ROUND_RESIDUAL``
   of the radius + 0.25 px along at least ``ROUND_FREE_EDGE`` of the rim); the larger wins, and the ratio of the two is the confidence.
2. size (:func:`bead_diameter`): the median diameter of the round blobs of the chosen reading (at
   half their peak: a disc's diameter, a Gaussian spot's full width at half maximum).
   The disc's own scale is used to set the background filter: the scan is repeated at the first
   estimate until it settles (``SIZE_PASSES``).
3. estimator (:func:`choose_estimator`): bright beads below ``GAUSSIAN_MAX_PX`` are compact
   highlights (``gaussian``, the paper's path); dark ones, and any up to ``DISC_MAX_PX``, blurry
   particles (``disc``, trackpy's diameter: ``DISC_WINDOW`` x the blob's diameter, odd); larger beads
   are filmed discs, often touching (``dense``, :mod:`pipeline.slice.separate`).

:func:`polarity_warning` checks an explicit ``invert`` against the frames (one line, or None).

A ring-like transparent bead (a bright rim round a dark inside) reads as a dark disc, its inside:
the centre is the same.
"""
from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

MAX_FRAMES = 3          # frames looked at
FIRST_SIZE_PX = 12.0    # background-filter scale of the first pass (px)
SIZE_PASSES = 3         # passes re-estimating the size at the last estimate
ROUND_RESIDUAL = 0.05   # a blob is round when its edge fits a circle to this fraction of the radius + 0.25 px
ROUND_FREE_EDGE = 0.6   # along at least this fraction of its rim
MIN_ROUND_RADIUS_PX = 1.2  # and its radius is at least this
GAUSSIAN_MAX_PX = 8.0   # blobs smaller than this are highlights (the Gaussian window)
DISC_MAX_PX = 14.0      # blobs up to this are blurry particles (the band-passed disc); larger: dense discs
DISC_WINDOW = 1.6       # disc: trackpy's diameter over the blob's diameter (its full width at half peak)
HIGHLIGHT_SIZE = 1.57   # gaussian: the highlight's size (3.7 sigma) over its full width at half peak (2.355 sigma)
CONFIDENT_RATIO = 1.5   # the polarity is "clear" when one reading scores this many times the other


@dataclass(frozen=True)
class Guess:
    """Locate parameters guessed from the frames (:func:`guess_parameters`).

    Attributes
    ----------
    size_px : float
        Bead size for ``size_px`` / ``--size`` (px): the blob diameter for ``gaussian`` and
        ``dense``, trackpy's window diameter (odd) for ``disc``.
    invert : bool
        True: dark beads on a bright background.
    method : str
        The estimator: ``gaussian``, ``disc`` or ``dense``.
    reasons : str
        One line saying what was measured and why these were chosen.
    bead_diameter_px : float
        The median diameter of the round blobs (px).
    polarity_ratio : float
        Score of the chosen reading over the other's (>= 1; ``CONFIDENT_RATIO`` and above: clear).
    """

    size_px: float
    invert: bool
    method: str
    reasons: str
    bead_diameter_px: float = math.nan
    polarity_ratio: float = math.nan

    def __str__(self) -> str:
        flag = " --invert" if self.invert else ""
        return f"--size {self.size_px:g}{flag} --method {self.method}: {self.reasons}"


def as_frames(frame_or_frames) -> list[np.ndarray]:
    """Up to ``MAX_FRAMES`` grey 2-D frames from one 2-D array, an (n, rows, cols) array or a sequence."""
    from pipeline.errors import InputError
    from pipeline.frames.array import rgb_to_grey

    if isinstance(frame_or_frames, np.ndarray) and frame_or_frames.ndim == 2:
        items: Sequence = [frame_or_frames]
    elif isinstance(frame_or_frames, np.ndarray) and frame_or_frames.ndim == 3 and frame_or_frames.shape[-1] not in (3, 4):
        items = frame_or_frames
    elif isinstance(frame_or_frames, np.ndarray):
        items = [frame_or_frames]
    else:
        items = frame_or_frames
    out = []
    for k, f in enumerate(items):
        if k >= MAX_FRAMES:
            break
        img = rgb_to_grey(np.asarray(f))
        if img.ndim != 2 or min(img.shape) < 8:
            raise InputError(f"guess_parameters needs grey 2-D frames of at least 8 x 8 px, got shape {img.shape}")
        out.append(img)
    if not out:
        raise InputError("guess_parameters got no frames: pass a 2-D array or a sequence of them")
    return out


def round_blobs(frame: np.ndarray, invert: bool, scale_px: float) -> tuple[np.ndarray, float]:
    """Radii (px) of the round blobs of one reading of a frame, and their total area (px^2)."""
    from pipeline.slice.separate import disc_signal, fit_discs, bead_mask

    signal = disc_signal(frame, scale_px, invert)
    mask, level = bead_mask(signal, scale_px)
    fits = fit_discs(signal, level, mask, scale_px)
    from pipeline.slice.separate import EDGE_RAYS

    r = fits.radius_px
    ok = (fits.fitted & (fits.residual_px < ROUND_RESIDUAL * r + 0.25) & (r >= MIN_ROUND_RADIUS_PX)
          & (fits.n_edge >= ROUND_FREE_EDGE * EDGE_RAYS))
    return r[ok], float(np.sum(np.pi * r[ok] ** 2))


def polarity_scores(frames: list[np.ndarray], scale_px: float) -> tuple[float, float, np.ndarray, np.ndarray]:
    """(bright score, dark score, bright radii, dark radii): the round-blob area of each reading."""
    scores, radii = [0.0, 0.0], [[], []]
    for f in frames:
        for k, invert in enumerate((False, True)):
            r, area = round_blobs(f, invert, scale_px)
            scores[k] += area
            radii[k].append(r)
    return scores[0], scores[1], np.concatenate(radii[0]), np.concatenate(radii[1])


def bead_diameter(radii: np.ndarray) -> float:
    """The median diameter (px) of the round blobs; nan when there are none."""
    return float(2 * np.median(radii)) if radii.size else math.nan


def choose_estimator(diameter_px: float, invert: bool) -> tuple[str, float]:
    """(method, size_px) for beads whose binary blobs (at half the peak) are ``diameter_px`` across.

    Small bright blobs are highlights (the Gaussian window, whose size is 3.7 sigma of the highlight:
    ``HIGHLIGHT_SIZE`` x its full width at half peak); small dark blobs and
    mid-sized ones are blurry particles (the disc, whose window must hold the particle's dark core
    and its rim: ``DISC_WINDOW`` x the blob, odd, as trackpy's diameter); larger are discs.
    """
    if diameter_px < GAUSSIAN_MAX_PX and not invert:
        return "gaussian", round(max(HIGHLIGHT_SIZE * diameter_px, 3.0), 1)
    if diameter_px <= DISC_MAX_PX:
        return "disc", float(int(round(DISC_WINDOW * diameter_px)) | 1)
    return "dense", round(diameter_px, 1)


def guess_parameters(frame_or_frames) -> Guess:
    """Guess ``size_px``, ``invert`` and the estimator from the frames (see the module docstring).

    Parameters
    ----------
    frame_or_frames : (rows, cols) array, (n, rows, cols) array or sequence of 2-D arrays
        Grey (or RGB) frames; the first ``MAX_FRAMES`` are used.

    Returns
    -------
    Guess
        The chosen ``size_px``, ``invert``, ``method`` and a one-line ``reasons``.

    Raises
    ------
    pipeline.errors.InputError
        When neither reading holds any round blob (a blank or featureless frame).

    Examples
    --------
    Dark discs 30 px across on a bright backlight:

    >>> import numpy as np
    >>> from pipeline.slice.autoparams import guess_parameters
    >>> yy, xx = np.mgrid[0:200, 0:200]
    >>> frame = np.full((200, 200), 200.0)
    >>> for x, y in [(50, 50), (120, 60), (60, 140), (140, 140)]:
    ...     frame[np.hypot(xx - x, yy - y) < 15] = 60
    >>> g = guess_parameters(frame.astype(np.uint8))
    >>> g.invert, g.method, 26 <= g.size_px <= 32
    (True, 'dense', True)
    """
    from pipeline.errors import InputError

    frames = as_frames(frame_or_frames)
    scale = FIRST_SIZE_PX
    for _ in range(SIZE_PASSES):
        bright, dark, r_bright, r_dark = polarity_scores(frames, scale)
        invert = dark > bright
        diameter = bead_diameter(r_dark if invert else r_bright)
        if not math.isfinite(diameter):
            raise InputError("found no round particles in either polarity: check the frames "
                             "(blank, or out of focus), or give --size and --invert")
        settled = abs(diameter - scale) < 0.15 * scale
        scale = max(diameter, 3.0)
        if settled:
            break
    ratio = max(bright, dark) / max(min(bright, dark), 1e-9)
    method, size = choose_estimator(diameter, invert)
    n = (r_dark if invert else r_bright).size
    reading = "dark beads on a bright background" if invert else "bright beads on a dark background"
    clear = "clearly" if ratio >= CONFIDENT_RATIO else "marginally"
    kind = {"gaussian": "compact highlights", "disc": "blurry particles", "dense": "large discs"}[method]
    reasons = (f"{reading} ({clear}: round-blob area {ratio:.1f}x the other polarity's); "
               f"{n} round blobs of median diameter {diameter:.1f} px in {len(frames)} frame(s): {kind}, "
               f"method {method}")
    return Guess(size, bool(invert), method, reasons, diameter, ratio)


def polarity_warning(frame_or_frames, invert: bool, size_px: float) -> str | None:
    """One line when the frames clearly show the other polarity than ``invert`` says, else None.

    Both readings are scored at the given bead size (:func:`polarity_scores`); the warning is given
    only when the other reading scores ``CONFIDENT_RATIO`` times this one.
    """
    frames = as_frames(frame_or_frames)[:1]
    bright, dark, _, _ = polarity_scores(frames, max(float(size_px), 3.0))
    if invert and bright >= CONFIDENT_RATIO * max(dark, 1e-9) and bright > 0:
        return ("the particles look bright on a dark background, but invert is on: "
                "try without --invert (or --invert auto)")
    if not invert and dark >= CONFIDENT_RATIO * max(bright, 1e-9) and dark > 0:
        return "dark particles on a bright background: try --invert (or --invert auto)"
    return None


@functools.lru_cache(maxsize=16)
def _guess_for(path: str) -> Guess:
    from pipeline.frames import open_frames

    source = open_frames(path)
    return guess_parameters([source.get_frame(i) for i in range(min(len(source), MAX_FRAMES))])


def resolve_auto(frames_path, size_px, invert, method: str) -> tuple[float, bool, str]:
    """A scene's ``locate.size_px`` / ``binarise.invert`` of "auto" decided from its first frames.

    The guess is made once per frames path in a process (the settings are resolved several times
    in a run) and said once on the ``drumflow`` log.  ``method`` "auto" becomes the guessed
    estimator when the size was guessed too.

    Returns
    -------
    (size_px, invert, method)
    """
    from pipeline.errors import ConfigError

    if frames_path is None:
        raise ConfigError('locate.size_px = "auto" and binarise.invert = "auto" need the scene\'s frames '
                          "(scene.frames): give numbers instead")
    key = str(frames_path)
    fresh = _guess_for.cache_info().currsize
    g = _guess_for(key)
    size = g.size_px if size_px == "auto" else float(size_px)
    inv = g.invert if invert == "auto" else bool(invert)
    meth = g.method if (method == "auto" and size_px == "auto") else method
    if _guess_for.cache_info().currsize > fresh:
        logging.getLogger("drumflow").info(
            f"locate: chose size {size:g} px, invert {'on' if inv else 'off'}, method {meth} ({g.reasons})")
    return size, inv, meth
