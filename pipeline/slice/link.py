"""Link bead centres into tracks over disjoint windows of ten frames (appendix B of the paper).

The paper's rule: follow each bead over successive frames; a bead is lost as soon as its next
position is ambiguous; keep tracks of at least five frames; the velocity of a track is the
least-squares slope of its positions.  At 6 rpm the surface moves ~5 px per frame while neighbours
can be ~7 px apart, so nearest-neighbour linking is not enough: each bead's next position is
predicted from its velocity.

* Start: a bead a in frame k with no track is linked to a candidate b in frame k+1 (within
  ``search_px``, the paper's largest displacement d/2 per frame, and not taken by a continuing
  track) only if exactly one candidate's extrapolation 2b - a finds a bead in frame k+2 within
  ``tolerance_px``.
* Continue: a track predicts ``last + last displacement`` and takes the single bead within
  ``tolerance_px`` of the prediction; none, several, or a bead claimed by two tracks ends it.
* Two starts claiming the same bead b are both refused (ambiguous).

:func:`link_window` runs the rule in one numba kernel (:mod:`pipeline.slice.link_kernels`): each frame's
beads are sorted into a grid of cells ``max(search_px, tolerance_px)`` wide, so every query scans at
most 3 x 3 cells; the cost is linear in the number of beads (~0.05 ms per frame of 400 beads).
:func:`link_window_kdtree` is the same rule vectorised over the beads of a frame with k-d trees (the
reference the tests compare against; it considers at most the 8 nearest start candidates).  Neither
can raise on dense frames: ambiguity just ends a track.  The kernel also never fails on degenerate
input: a point without a finite position is never linked, radii beyond the window's extent are
clipped to it, the grid never has more than ~16 cells per bead, and more than 64 start candidates
count as ambiguous.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np


if TYPE_CHECKING:  # scipy is imported by the k-d tree reference only: the numba linker needs none
    from scipy.spatial import cKDTree


@dataclass(frozen=True)
class LinkSettings:
    window: int = 10
    min_length: int = 5
    search_px: float = 6.6
    tolerance_px: float = 2.2


@dataclass(frozen=True)
class WindowTracks:
    """The tracks of one window.

    ``members`` is (n_tracks, window) int: the feature index of each track in each frame of the
    window, -1 where the track is absent (tracks are contiguous).  ``summary`` holds per-track
    least-squares fits: (n_tracks,) arrays ``x_px``, ``y_px`` (mean position), ``vx_px``, ``vy_px``
    (px per frame), ``length`` (frames), ``t_frame`` (mean frame index, absolute).
    """

    members: np.ndarray
    summary: dict[str, np.ndarray]


def _unique_claims(targets: np.ndarray) -> np.ndarray:
    """True where a target index (>= 0) is claimed exactly once."""
    ok = targets >= 0
    if not ok.any():
        return ok
    counts = np.bincount(targets[ok], minlength=targets.max() + 1)
    out = np.zeros(targets.size, bool)
    out[ok] = counts[targets[ok]] == 1
    return out


def _single_within(tree: cKDTree, points: np.ndarray, radius: float) -> np.ndarray:
    """Index of the only tree point within ``radius`` of each query point, else -1."""
    if len(points) == 0 or tree.n == 0:
        return np.full(len(points), -1)
    d, i = tree.query(points, k=2, distance_upper_bound=radius)
    one = np.isfinite(d[:, 0]) & ~np.isfinite(d[:, 1])
    return np.where(one, i[:, 0], -1)


def start_links(a: np.ndarray, b: np.ndarray, c_tree: cKDTree, b_free: np.ndarray,
                search_px: float, tolerance_px: float, k: int = 8) -> np.ndarray:
    """For beads ``a`` (m, 2) of frame k, the unambiguous partner in frame k+1, else -1.

    Parameters
    ----------
    a : (m, 2) positions in frame k
    b : (nb, 2) positions in frame k+1
    c_tree : k-d tree of frame k+2
    b_free : (nb,) bool, beads of frame k+1 not yet taken by a continuing track
    """
    from scipy.spatial import cKDTree

    out = np.full(len(a), -1)
    if len(a) == 0 or len(b) == 0:
        return out
    b_tree = cKDTree(b)
    k = min(k, len(b))
    d, i = b_tree.query(a, k=k, distance_upper_bound=search_px)
    d, i = d.reshape(len(a), k), i.reshape(len(a), k)
    valid = np.isfinite(d)
    i_safe = np.where(valid, i, 0)
    valid &= b_free[i_safe]
    pred = 2 * b[i_safe] - a[:, None, :]
    dc, _ = c_tree.query(pred.reshape(-1, 2), k=1, distance_upper_bound=tolerance_px) if c_tree.n else (np.full(pred.size // 2, np.inf), None)
    hit = valid & np.isfinite(np.asarray(dc).reshape(len(a), k))
    one = hit.sum(1) == 1
    out[one] = i_safe[one, np.argmax(hit[one], 1)]
    return out


def link_window_kdtree(points: list[np.ndarray], settings: LinkSettings, first_frame: int = 0) -> WindowTracks:
    """Link the beads of one window of frames into tracks (the k-d tree reference of :func:`link_window`).

    Parameters
    ----------
    points : list of (n_k, 2) arrays, the (x, y) centres in each frame of the window
    settings : LinkSettings
    first_frame : absolute index of the window's first frame

    Returns
    -------
    WindowTracks with the tracks of at least ``settings.min_length`` frames.
    """
    from scipy.spatial import cKDTree

    w = len(points)
    trees = [cKDTree(p) if len(p) else cKDTree(np.zeros((0, 2))) for p in points]
    members = np.zeros((0, w), np.int64)
    vel = np.zeros((0, 2))
    alive = np.zeros(0, bool)
    for k in range(w - 1):
        pk, pn = points[k], points[k + 1]
        taken = np.zeros(len(pn), bool)
        # continue live tracks from their predicted positions
        live = np.flatnonzero(alive & (members[:, k] >= 0))
        if live.size:
            last = pk[members[live, k]]
            target = _single_within(trees[k + 1], last + vel[live], settings.tolerance_px)
            ok = _unique_claims(target)
            alive[live[~ok]] = False
            good = live[ok]
            members[good, k + 1] = target[ok]
            vel[good] = pn[target[ok]] - pk[members[good, k]]
            taken[target[ok]] = True
        # start new tracks from beads of frame k that no track holds
        if k + 2 < w and w - k >= settings.min_length:
            held = np.zeros(len(pk), bool)
            held[members[:, k][members[:, k] >= 0]] = True  # a bead lost to ambiguity stays lost
            free_a = np.flatnonzero(~held)
            partner = start_links(pk[free_a], pn, trees[k + 2], ~taken, settings.search_px, settings.tolerance_px)
            ok = _unique_claims(partner)
            new_a, new_b = free_a[ok], partner[ok]
            if new_a.size:
                rows = np.full((new_a.size, w), -1, np.int64)
                rows[:, k] = new_a
                rows[:, k + 1] = new_b
                members = np.vstack([members, rows])
                vel = np.vstack([vel, pn[new_b] - pk[new_a]])
                alive = np.concatenate([alive, np.ones(new_a.size, bool)])
    length = (members >= 0).sum(1)
    members = members[length >= settings.min_length]
    return WindowTracks(members, summarise(members, points, first_frame))


# ------------------------------------------------------------------------------------ numba kernel


def kernels():
    """The numba kernels (:mod:`pipeline.slice.link_kernels`), imported on first use: numba is loaded
    only by what links tracks.  Their cache files are verified first (:func:`pipeline.kernel_cache.verify`)."""
    from pipeline import kernel_cache
    from pipeline.slice import link_kernels

    return kernel_cache.verify(link_kernels)


def _columns(points: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated x, y (float64) and the (w + 1,) offsets of each frame's points."""
    sizes = [len(p) for p in points]
    off = np.zeros(len(points) + 1, np.int64)
    off[1:] = np.cumsum(sizes)
    pts = (np.concatenate([np.asarray(p, np.float64).reshape(-1, 2) for p in points]) if points
           else np.zeros((0, 2)))
    return np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), off


def link_window(points: list[np.ndarray], settings: LinkSettings, first_frame: int = 0) -> WindowTracks:
    """Link the beads of one window of frames into tracks (the rule of the module docstring).

    Parameters
    ----------
    points : list of (n_k, 2) arrays, the (x, y) centres (px) in each frame of the window
    settings : LinkSettings
    first_frame : absolute index of the window's first frame

    Returns
    -------
    WindowTracks with the tracks of at least ``settings.min_length`` frames.
    """
    px, py, off = _columns(points)
    members = kernels().link(px, py, off, float(settings.search_px), float(settings.tolerance_px),
                             int(settings.min_length))
    return WindowTracks(members, _summary(px, py, off, members, first_frame))


def _summary(px, py, off, members, first_frame: int) -> dict[str, np.ndarray]:
    s = kernels().summarise(px, py, off, members)
    return {"x_px": s[0], "y_px": s[1], "vx_px": s[2], "vy_px": s[3], "length": s[4].astype(np.int64),
            "t_frame": s[5] + first_frame}


def summarise(members: np.ndarray, points: list[np.ndarray], first_frame: int) -> dict[str, np.ndarray]:
    """Least-squares position and velocity of each track (px, px per frame).

    Parameters
    ----------
    members : (n_tracks, w) int, the feature index of each track in each frame, -1 where absent
    points : list of w (n_k, 2) arrays of centres (x, y)
    first_frame : absolute index of the first frame

    Returns
    -------
    dict of (n_tracks,) arrays: ``x_px``, ``y_px`` (mean position), ``vx_px``, ``vy_px`` (least-squares
    slope, px per frame), ``length`` (frames), ``t_frame`` (mean frame index, absolute).
    """
    px, py, off = _columns(points)
    return _summary(px, py, off, np.ascontiguousarray(members, np.int64), first_frame)
