"""H(X) as the zero of the flowing layer's velocity profile, from beads tracked over frame pairs.

The flagged region's lower edge (:func:`pipeline.drum.interfaces.extract_interfaces`) is where
something moved during a lag, which is not quite where the layer starts: bed beads crossing the
interface during the lag are flagged below it (a tilt along X, proportional to the lag and to
the exchange |Omega| |w|) and the slowest flowing beads, just above it, are not (an offset).
Both biases depend on the movie. The velocity profile has neither: in the layer the velocity
along the interface grows linearly with the height above it and is zero at the interface (the
boundary of the flowing beads' centres, docs/conventions.md), so a straight line fitted to the
lower part of the profile, in the lab frame, crosses zero at H.

Steps, each a small function:

1. ``pair_velocities``: the beads of frames i and i + 1 (located as :func:`pipeline.locate` does),
   each bead of frame i linked to the nearest bead of frame i + 1 within 0.45 d of where the drum's
   rotation carries it (bed beads barely move in that frame, so the link is unambiguous below the
   fast top of the layer); the lab velocity at the midpoint.
2. ``bead_velocities``: step 1 over ``n_pairs`` pairs spread over the frames.
3. ``velocity_zero_offsets``: per block of X, the mean downhill velocity in bins of height above
   the flagged-region H; a line through the bins between 15 % and 60 % of the block's fastest bin
   (below it); its zero, as a vertical offset from that H.
4. ``interface_offsets``: step 3 again from the moved interface, three passes in all (the bins
   then line up with the interface); ``move_interface``: H moved by the offsets, smoothed along
   the view by one quadratic in X (``smooth_offsets``).
"""
from __future__ import annotations

import dataclasses
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import cKDTree

from pipeline.drum.axis import ViewGeometry
from pipeline.drum.interfaces import Profiles, nan_smooth

LINK_RADIUS_D = 0.45       # nearest-neighbour links up to this many bead diameters from the rigid prediction
BIN_MM = 0.5               # bins of height above the interface
MIN_PER_BIN = 20           # tracks a bin needs
FIT_RANGE = (0.15, 0.60)   # the bins fitted, as fractions of the block's fastest bin
MIN_BINS = 3               # bins a block's line needs
OFFSET_DEGREE = 2          # the blocks' offsets along a view: one polynomial of this degree
PASSES = 3                 # fits of the blocks' zeros, each from the interface the last one moved
OUTLIER_MM = 1.5           # a block this far (or 3 robust sigmas) off the others' curve is left out


def image_to_drum_mm(x_px: np.ndarray, y_px: np.ndarray, geom: ViewGeometry) -> tuple[np.ndarray, np.ndarray]:
    """Pixel positions to (X_mm, Z_mm): origin on the axis, X right, Z up."""
    cx, cy = geom.centre_px
    return (x_px - cx) * geom.pixel_size_mm, -(y_px - cy) * geom.pixel_size_mm


def layer_band(prof: Profiles, geom: ViewGeometry, shape: tuple[int, int], below_mm: float = 5.0,
               above_mm: float = 2.0) -> np.ndarray:
    """(rows, cols) mask of the pixels from ``below_mm`` under H to ``above_mm`` over S, column by
    column (False where the profile has no H or S): the only beads the velocity profile uses.

    Locating only there skips the bed's beads, most of a frame's (a third of the time per frame)."""
    rows = np.arange(shape[0], dtype=float)[:, None]
    cols = np.arange(shape[1])
    X = (cols - geom.centre_px[0]) * geom.pixel_size_mm
    H = np.interp(X, prof.X_mm, prof.H_mm, left=np.nan, right=np.nan)
    S = np.interp(X, prof.X_mm, prof.S_mm, left=np.nan, right=np.nan)
    Z = -(rows - geom.centre_px[1]) * geom.pixel_size_mm
    with np.errstate(invalid="ignore"):
        return (Z >= H[None, :] - below_mm) & (Z <= S[None, :] + above_mm)


def pair_velocities(frame_a: np.ndarray, frame_b: np.ndarray, geom: ViewGeometry, bead_px: float,
                    band: np.ndarray | None = None) -> np.ndarray:
    """Lab velocities of the beads linked between two consecutive frames.

    Parameters
    ----------
    frame_a, frame_b : (H, W) frames i and i + 1.
    geom : the view's geometry (axis, pixel size, signed omega in rad/s, fps).
    bead_px : bead diameter (px).
    band : optional (H, W) bool mask (:func:`layer_band`); beyond it the frames are set to their
        median grey (their background), so that no bead is found there.

    Returns
    -------
    (n, 4) array of X_mm, Z_mm (the midpoint of the two positions) and vX, vZ (mm/s, lab frame).
    """
    from pipeline.slice.slice_stage import frame_settings, locate_image

    settings = frame_settings(float(bead_px))  # the defaults of pipeline.locate
    if band is not None:  # beyond the band, the frame's background grey (black would move the auto threshold)
        frame_a, frame_b = (np.where(band, f, np.median(f[::4, ::4]).astype(f.dtype)) for f in (frame_a, frame_b))
    a, b = locate_image(frame_a, *settings), locate_image(frame_b, *settings)
    if len(a.x_px) == 0 or len(b.x_px) == 0:
        return np.empty((0, 4))
    Xa, Za = image_to_drum_mm(np.asarray(a.x_px, float), np.asarray(a.y_px, float), geom)
    Xb, Zb = image_to_drum_mm(np.asarray(b.x_px, float), np.asarray(b.y_px, float), geom)
    turn = geom.omega_rad_s / geom.fps  # counter-clockwise in (X, Z) for omega > 0: the right side rises
    c, s = np.cos(turn), np.sin(turn)
    dist, j = cKDTree(np.column_stack([Xb, Zb])).query(
        np.column_stack([c * Xa - s * Za, s * Xa + c * Za]),
        distance_upper_bound=LINK_RADIUS_D * bead_px * geom.pixel_size_mm)
    ok = np.isfinite(dist)
    j = j[ok]
    return np.column_stack([0.5 * (Xa[ok] + Xb[j]), 0.5 * (Za[ok] + Zb[j]),
                            (Xb[j] - Xa[ok]) * geom.fps, (Zb[j] - Za[ok]) * geom.fps])


def pair_starts(n_frames: int, n_pairs: int) -> np.ndarray:
    """First frames of ``n_pairs`` pairs (i, i + 1) spread evenly over ``n_frames`` frames."""
    n_pairs = max(0, min(n_pairs, n_frames - 1))
    return np.unique(np.linspace(0, n_frames - 2, n_pairs).round().astype(int)) if n_pairs else np.empty(0, int)


def bead_velocities(src, geom: ViewGeometry, bead_px: float, n_frames: int, n_pairs: int,
                    band: np.ndarray | None = None, workers: int = 2) -> np.ndarray:
    """:func:`pair_velocities` of ``n_pairs`` pairs among the first ``n_frames`` frames of ``src``
    (a frame source with ``get_frame``), within ``band``, stacked: (n, 4) X_mm, Z_mm, vX, vZ.

    The frames are read here, in order, and the pairs located on ``workers`` threads (the locate
    kernels release the GIL), a few pairs ahead of the reading: memory holds a few frames, not the
    pairs."""
    parts: list[np.ndarray] = []
    with ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="velocity") as pool:
        ahead: deque = deque()
        for i in pair_starts(n_frames, n_pairs):
            ahead.append(pool.submit(pair_velocities, src.get_frame(int(i)), src.get_frame(int(i) + 1), geom,
                                     bead_px, band))
            if len(ahead) > 2 * workers:
                parts.append(ahead.popleft().result())
        parts += [f.result() for f in ahead]
    return np.concatenate(parts) if parts else np.empty((0, 4))


def interface_frame(X_mm: np.ndarray, H_mm: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The seen columns of an interface profile: X, H and the slope dH/dX (smoothed over ``window``
    columns), each (m,)."""
    ok = np.isfinite(H_mm)
    slope = np.gradient(nan_smooth(H_mm, window), X_mm)
    ok &= np.isfinite(slope)
    return X_mm[ok], H_mm[ok], slope[ok]


def line_zero(h_mm: np.ndarray, u_mm_s: np.ndarray) -> float:
    """Height (mm) where a line through the lower part of one block's velocity profile is zero.

    ``h_mm``: heights above the interface guess; ``u_mm_s``: downhill velocities. NaN when the
    profile has fewer than ``MIN_BINS`` bins in ``FIT_RANGE`` or does not grow with height."""
    edges = np.arange(np.floor(h_mm.min() / BIN_MM) * BIN_MM, h_mm.max() + BIN_MM, BIN_MM)
    if len(edges) < 2:
        return float("nan")
    idx = np.digitize(h_mm, edges) - 1
    count = np.bincount(idx, minlength=len(edges) - 1)[: len(edges) - 1]
    total = np.bincount(idx, weights=u_mm_s, minlength=len(edges) - 1)[: len(edges) - 1]
    full = count >= MIN_PER_BIN
    if full.sum() < MIN_BINS:
        return float("nan")
    mean = np.where(full, total / np.maximum(count, 1), np.nan)
    centre = 0.5 * (edges[1:] + edges[:-1])
    top = int(np.nanargmax(mean))
    lo, hi = FIT_RANGE[0] * mean[top], FIT_RANGE[1] * mean[top]
    sel = full & (mean > lo) & (mean < hi) & (np.arange(len(mean)) < top)
    if sel.sum() < MIN_BINS:
        return float("nan")
    slope, intercept = np.polyfit(centre[sel], mean[sel], 1)
    return float(-intercept / slope) if slope > 0 else float("nan")


def velocity_zero_offsets(vel: np.ndarray, prof: Profiles, omega_sign: float, block_mm: float,
                          bead_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Per block of X, the vertical offset from ``prof.H_mm`` to the zero of the velocity profile.

    Parameters
    ----------
    vel : (n, 4) X_mm, Z_mm, vX, vZ of :func:`bead_velocities`.
    prof : the view's profile (its H is the guess the heights are measured from).
    omega_sign : +1 or -1, the drum's sense of rotation (the layer flows down to the left for +1).
    block_mm : width of a block along X (mm).
    bead_px : bead diameter (px; the slope of H is smoothed over two diameters).

    Returns
    -------
    (X_mm, dH_mm): the blocks' centres and offsets (mm, vertical; H + dH is the zero), blocks
    without a line left out.
    """
    window = max(3, int(round(2 * bead_px)) | 1)
    Xh, Hh, sh = interface_frame(prof.X_mm, prof.H_mm, window)
    if Xh.size < 2 or vel.size == 0:
        return np.empty(0), np.empty(0)
    X, Z, vX, vZ = vel.T
    inside = (X >= Xh[0]) & (X <= Xh[-1])
    X, Z, vX, vZ = X[inside], Z[inside], vX[inside], vZ[inside]
    H = np.interp(X, Xh, Hh)
    slope = np.interp(X, Xh, sh)
    cos_a = 1.0 / np.sqrt(1.0 + slope ** 2)
    h = (Z - H) * cos_a                                  # height above H along its normal
    u = -omega_sign * (vX + slope * vZ) * cos_a          # velocity along the interface, downhill > 0
    centres, offsets = [], []
    n_blocks = max(1, int(round((Xh[-1] - Xh[0]) / block_mm)))  # equal blocks: no sliver at the end
    edges = np.linspace(Xh[0], Xh[-1], n_blocks + 1)
    for x0, x1 in zip(edges[:-1], edges[1:]):
        m = (X >= x0) & (X < x1)
        if m.sum() < MIN_BINS * MIN_PER_BIN:
            continue
        h0 = line_zero(h[m], u[m])
        if np.isfinite(h0):
            centres.append(float(np.mean(X[m])))
            offsets.append(h0 / float(np.median(cos_a[m])))
    return np.array(centres), np.array(offsets)


def interface_offsets(vel: np.ndarray, prof: Profiles, omega_sign: float, block_mm: float, bead_px: float,
                      passes: int = PASSES) -> tuple[np.ndarray, np.ndarray]:
    """:func:`velocity_zero_offsets` repeated from the moved interface, ``passes`` times in all:
    the blocks' total offsets from ``prof.H_mm`` (X_mm, dH_mm; empty when no block has a line).

    Heights are measured from the guess, so where it is off by a millimetre or two, the bins next
    to the true interface mix bed beads (moving up with the drum) with the slowest layer beads and
    shrink the offset by a third or so; measuring again from the moved interface aligns the bins.
    Two more passes reach the noise of the blocks' zeros (~0.1-0.3 mm)."""
    moved, X_last = prof, np.empty(0)
    for _ in range(passes):
        X_mm, dH_mm = velocity_zero_offsets(vel, moved, omega_sign, block_mm, bead_px)
        if X_mm.size == 0:
            break
        X_last = X_mm
        moved = dataclasses.replace(prof, H_mm=moved.H_mm + smooth_offsets(X_mm, dH_mm, prof.X_mm))
    if X_last.size == 0:
        return np.empty(0), np.empty(0)
    ok = np.isfinite(prof.H_mm)
    return X_last, np.interp(X_last, prof.X_mm[ok], moved.H_mm[ok] - prof.H_mm[ok])


def kept_blocks(X_mm: np.ndarray, dH_mm: np.ndarray, degree: int) -> np.ndarray:
    """Mask of the blocks kept for the polynomial: a block whose line failed (a thin end of the
    layer, few beads) lies far off the curve through the others, and is dropped, one at a time,
    while the largest leave-one-out residual exceeds ``OUTLIER_MM`` and 3 robust sigmas of the
    other blocks about their own curve, and ``degree`` + 3 blocks remain."""
    keep = np.ones(X_mm.size, bool)
    while keep.sum() >= degree + 3:
        idx = np.flatnonzero(keep)
        loo = np.array([dH_mm[i] - np.polyval(np.polyfit(X_mm[idx[idx != i]], dH_mm[idx[idx != i]], degree), X_mm[i])
                        for i in idx])
        worst = int(np.argmax(np.abs(loo)))
        rest = idx[idx != idx[worst]]
        sigma = 1.4826 * float(np.median(np.abs(dH_mm[rest] - np.polyval(np.polyfit(X_mm[rest], dH_mm[rest], degree),
                                                                          X_mm[rest]))))
        if abs(loo[worst]) <= max(OUTLIER_MM, 3.0 * sigma):
            break
        keep[idx[worst]] = False
    return keep


def smooth_offsets(X_mm: np.ndarray, dH_mm: np.ndarray, X_new: np.ndarray,
                   degree: int = OFFSET_DEGREE) -> np.ndarray:
    """The blocks' offsets as one polynomial in X (least squares, degree at most ``degree`` and
    below the number of blocks), evaluated at ``X_new``; beyond the outer blocks' centres it runs
    on for twice their spacing and is held constant further out.

    One smooth curve, not a line from block to block: the flagged region's error is smooth along a
    view (a tilt with the exchange |w| and an offset), while each block's zero carries ~0.1-0.3 mm
    of noise, whose kinks between blocks would show in theta(x) as slope steps of ~1 deg.  Failed
    blocks are left out (:func:`kept_blocks`)."""
    deg = min(degree, X_mm.size - 1)
    if deg <= 0:
        return np.full(np.shape(X_new), float(np.median(dH_mm)))
    keep = kept_blocks(X_mm, dH_mm, deg)
    coef = np.polyfit(X_mm[keep], dH_mm[keep], deg)
    # beyond the outer blocks' centres the curve runs on for two blocks' spacing, then holds: the
    # last block's beads sit on the thick side of it, and near a wall the layer thins to nothing
    reach = 2.0 * float(np.median(np.diff(np.sort(X_mm[keep]))))
    return np.polyval(coef, np.clip(X_new, X_mm[keep].min() - reach, X_mm[keep].max() + reach))


def move_interface(prof: Profiles, X_mm: np.ndarray, dH_mm: np.ndarray) -> Profiles:
    """H (and each burst's H) moved by the offsets (:func:`smooth_offsets`); ``H_flags_mm`` keeps
    the flagged-region H. Unchanged when no block has an offset."""
    if X_mm.size == 0:
        return prof
    shift = smooth_offsets(X_mm, dH_mm, prof.X_mm)
    return dataclasses.replace(
        prof, H_mm=prof.H_mm + shift, H_flags_mm=prof.H_mm,
        H_bursts_mm=None if prof.H_bursts_mm is None else prof.H_bursts_mm + shift[None, :])
