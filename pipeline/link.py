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

:func:`link_window` runs the rule in one numba kernel: each frame's beads are sorted into a grid of
cells ``max(search_px, tolerance_px)`` wide, so every query scans at most 3 x 3 cells; the cost is
linear in the number of beads (~0.05 ms per frame of 400 beads).  :func:`link_window_kdtree` is the
same rule vectorised over the beads of a frame with k-d trees (the reference the tests compare
against; it considers at most the 8 nearest start candidates).  Neither can raise on dense frames:
ambiguity just ends a track.  The kernel also never fails on degenerate input: a point without a
finite position is never linked, radii beyond the window's extent are clipped to it, the grid
never has more than ~16 cells per bead, and more than 64 start candidates count as ambiguous.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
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

@numba.njit(cache=True, nogil=True)
def _grid(px, py, lo, hi, x0, y0, cell, ncx, ncy, start, order):
    """Counting-sort the points lo..hi-1 (one frame) into cells: ``order[start[c]:start[c+1]]``
    (within order[lo:hi]) are the points (absolute indices) of cell c = iy * ncx + ix."""
    for c in range(start.size):
        start[c] = 0
    for i in range(lo, hi):
        if not (math.isfinite(px[i]) and math.isfinite(py[i])):
            continue  # a point without a position is in no cell: it is never linked
        ix = min(int((px[i] - x0) / cell), ncx - 1)
        iy = min(int((py[i] - y0) / cell), ncy - 1)
        start[iy * ncx + ix + 1] += 1
    start[0] = lo
    for c in range(ncx * ncy):
        start[c + 1] += start[c]
    fill = np.empty(ncx * ncy, np.int64)
    for c in range(ncx * ncy):
        fill[c] = start[c]
    for i in range(lo, hi):
        if not (math.isfinite(px[i]) and math.isfinite(py[i])):
            continue
        ix = min(int((px[i] - x0) / cell), ncx - 1)
        iy = min(int((py[i] - y0) / cell), ncy - 1)
        c = iy * ncx + ix
        order[fill[c]] = i
        fill[c] += 1


@numba.njit(cache=True, nogil=True)
def _within(px, py, start, order, x0, y0, cell, ncx, ncy, qx, qy, r, out, cap):
    """Points of one frame's grid within distance r of (qx, qy): their count, the first ``cap``
    (absolute indices) stored in ``out``."""
    if not (math.isfinite(qx) and math.isfinite(qy)):
        return 0
    ix0 = int(math.floor((qx - r - x0) / cell))
    ix1 = int(math.floor((qx + r - x0) / cell))
    iy0 = int(math.floor((qy - r - y0) / cell))
    iy1 = int(math.floor((qy + r - y0) / cell))
    if ix1 < 0 or iy1 < 0 or ix0 >= ncx or iy0 >= ncy:
        return 0
    r2 = r * r
    n = 0
    for iy in range(max(iy0, 0), min(iy1, ncy - 1) + 1):
        for ix in range(max(ix0, 0), min(ix1, ncx - 1) + 1):
            c = iy * ncx + ix
            for s in range(start[c], start[c + 1]):
                i = order[s]
                dx = px[i] - qx
                dy = py[i] - qy
                if dx * dx + dy * dy <= r2:
                    if n < cap:
                        out[n] = i
                    n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _link(px, py, off, search, tol, min_length):
    """The linking rule (module docstring) on one window; returns members (n_tracks, w) of
    frame-local indices, -1 where absent, for the tracks of at least ``min_length`` frames."""
    w = off.size - 1
    n_all = off[w]
    if w < 2 or n_all == 0:
        return np.full((0, w), -1, np.int64)
    members = np.full((n_all, w), -1, np.int64)  # a track starts at a bead: at most n_all tracks
    x0 = y0 = np.inf
    x1 = y1 = -np.inf
    for i in range(n_all):
        if math.isfinite(px[i]) and math.isfinite(py[i]):
            x0 = min(x0, px[i])
            x1 = max(x1, px[i])
            y0 = min(y0, py[i])
            y1 = max(y1, py[i])
    if x0 > x1:
        return members[:0]
    nmax = 1
    for k in range(w):
        nmax = max(nmax, off[k + 1] - off[k])
    # radii beyond the window's extent change nothing; cells at least as wide as any radius, and
    # no more cells than ~16 per bead of a frame
    extent = max(x1 - x0, y1 - y0, 1.0)
    search = min(max(search, 0.0), 2 * extent) if search == search else 0.0
    tol = min(max(tol, 0.0), 2 * extent) if tol == tol else 0.0
    cell = max(search, tol, extent / math.sqrt(16.0 * nmax + 64.0))
    ncx = int((x1 - x0) / cell) + 1
    ncy = int((y1 - y0) / cell) + 1
    start = np.zeros((w, ncx * ncy + 1), np.int64)
    order = np.empty(n_all, np.int64)
    for k in range(w):
        _grid(px, py, off[k], off[k + 1], x0, y0, cell, ncx, ncy, start[k], order)
    vx = np.zeros(members.shape[0])
    vy = np.zeros(members.shape[0])
    alive = np.zeros(members.shape[0], np.bool_)
    target = np.empty(members.shape[0], np.int64)
    claims = np.zeros(nmax, np.int64)
    taken = np.zeros(nmax, np.bool_)
    held = np.zeros(nmax, np.bool_)
    partner = np.empty(nmax, np.int64)
    found = np.empty(64, np.int64)  # start candidates (more than 64 within search_px: ambiguous)
    spare = np.empty(1, np.int64)
    ntr = 0
    for k in range(w - 1):
        lo, lo1 = off[k], off[k + 1]
        n1 = off[k + 2] - lo1
        for j in range(n1):
            claims[j] = 0
            taken[j] = False
        # continue the live tracks from their predicted positions
        for t in range(ntr):
            target[t] = -1
            if alive[t]:
                a = lo + members[t, k]
                if _within(px, py, start[k + 1], order, x0, y0, cell, ncx, ncy, px[a] + vx[t], py[a] + vy[t],
                           tol, found, 1) == 1:
                    target[t] = found[0] - lo1
                    claims[target[t]] += 1
        for t in range(ntr):
            if alive[t]:
                j = target[t]
                if j >= 0 and claims[j] == 1:
                    a = lo + members[t, k]
                    members[t, k + 1] = j
                    vx[t] = px[lo1 + j] - px[a]
                    vy[t] = py[lo1 + j] - py[a]
                    taken[j] = True
                else:
                    alive[t] = False
        # start new tracks from the beads of frame k no track holds (a bead lost to ambiguity stays lost)
        if k + 2 < w and w - k >= min_length:
            nk = lo1 - lo
            for a in range(nk):
                held[a] = False
            for t in range(ntr):
                if members[t, k] >= 0:
                    held[members[t, k]] = True
            for j in range(n1):
                claims[j] = 0
            for a in range(nk):
                partner[a] = -1
                if held[a]:
                    continue
                ia = lo + a
                nc = _within(px, py, start[k + 1], order, x0, y0, cell, ncx, ncy, px[ia], py[ia], search,
                             found, found.size)
                hits = 0
                pick = -1
                for q in range(min(nc, found.size)):
                    b = found[q]
                    if taken[b - lo1]:
                        continue
                    if _within(px, py, start[k + 2], order, x0, y0, cell, ncx, ncy, 2 * px[b] - px[ia],
                               2 * py[b] - py[ia], tol, spare, 0) > 0:
                        hits += 1
                        pick = b - lo1
                if hits == 1 and nc <= found.size:
                    partner[a] = pick
                    claims[pick] += 1
            for a in range(nk):
                b = partner[a]
                if b >= 0 and claims[b] == 1:
                    members[ntr, k] = a
                    members[ntr, k + 1] = b
                    vx[ntr] = px[lo1 + b] - px[lo + a]
                    vy[ntr] = py[lo1 + b] - py[lo + a]
                    alive[ntr] = True
                    ntr += 1
    keep = 0
    for t in range(ntr):
        length = 0
        for k in range(w):
            length += members[t, k] >= 0
        if length >= min_length:
            for k in range(w):
                members[keep, k] = members[t, k]
            keep += 1
    out = np.empty((keep, w), np.int64)
    for t in range(keep):
        for k in range(w):
            out[t, k] = members[t, k]
    return out


@numba.njit(cache=True, nogil=True)
def _summarise(px, py, off, members):
    """Per track: mean position, least-squares velocity (per frame), length and mean frame."""
    n, w = members.shape
    out = np.full((6, n), np.nan)
    for t in range(n):
        s = 0.0
        st = sx = sy = 0.0
        for k in range(w):
            if members[t, k] >= 0:
                i = off[k] + members[t, k]
                s += 1.0
                st += k
                sx += px[i]
                sy += py[i]
        if s == 0:
            continue
        tm, xm, ym = st / s, sx / s, sy / s
        stt = stx = sty = 0.0
        for k in range(w):
            if members[t, k] >= 0:
                i = off[k] + members[t, k]
                dt = k - tm
                stt += dt * dt
                stx += dt * (px[i] - xm)
                sty += dt * (py[i] - ym)
        out[0, t] = xm
        out[1, t] = ym
        out[2, t] = stx / stt if stt > 0 else np.nan
        out[3, t] = sty / stt if stt > 0 else np.nan
        out[4, t] = s
        out[5, t] = tm
    return out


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
    members = _link(px, py, off, float(settings.search_px), float(settings.tolerance_px), int(settings.min_length))
    return WindowTracks(members, _summary(px, py, off, members, first_frame))


def _summary(px, py, off, members, first_frame: int) -> dict[str, np.ndarray]:
    s = _summarise(px, py, off, members)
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
