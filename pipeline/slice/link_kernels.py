"""The compiled kernels of :mod:`pipeline.slice.link` (the window linker's grid search, :func:`link`,
and its track summaries, :func:`summarise`): numba functions, compiled on first use and kept in
numba's on-disk cache, releasing the GIL while they run.
"""
from __future__ import annotations

import math

import numba
import numpy as np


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
def link(px, py, off, search, tol, min_length, fdx, fdy):
    """The linking rule (module docstring) on one window; returns members (n_tracks, w) of
    frame-local indices, -1 where absent, for the tracks of at least ``min_length`` frames, and
    counts (2,): the link decisions refused as ambiguous, and all decisions (a bead with at least
    one candidate).  ``fdx``, ``fdy`` (n_all,): each bead's predicted first displacement (px), the
    centre of its start search (zeros: the bead's own position)."""
    w = off.size - 1
    n_all = off[w]
    counts = np.zeros(2, np.int64)
    if w < 2 or n_all == 0:
        return np.full((0, w), -1, np.int64), counts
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
        return members[:0], counts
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
                nf = _within(px, py, start[k + 1], order, x0, y0, cell, ncx, ncy, px[a] + vx[t], py[a] + vy[t],
                             tol, found, 1)
                if nf >= 1:
                    counts[1] += 1
                if nf == 1:
                    target[t] = found[0] - lo1
                    claims[target[t]] += 1
                elif nf > 1:
                    counts[0] += 1
        for t in range(ntr):
            if alive[t]:
                j = target[t]
                if j >= 0 and claims[j] > 1:
                    counts[0] += 1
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
                nc = _within(px, py, start[k + 1], order, x0, y0, cell, ncx, ncy, px[ia] + fdx[ia], py[ia] + fdy[ia],
                             search, found, found.size)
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
                if hits >= 1 or nc > found.size:
                    counts[1] += 1
                if hits > 1 or nc > found.size:
                    counts[0] += 1
                elif hits == 1:
                    partner[a] = pick
                    claims[pick] += 1
            for a in range(nk):
                b = partner[a]
                if b >= 0 and claims[b] > 1:
                    counts[0] += 1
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
    return out, counts



@numba.njit(cache=True, nogil=True)
def summarise(px, py, off, members, tk):
    """Per track: mean position, least-squares velocity (per unit of ``tk``), length and mean
    ``tk``; ``tk`` (w,) is each frame's time in frame intervals (arange(w) at a constant rate)."""
    n, w = members.shape
    out = np.full((6, n), np.nan)
    for t in range(n):
        s = 0.0
        st = sx = sy = 0.0
        for k in range(w):
            if members[t, k] >= 0:
                i = off[k] + members[t, k]
                s += 1.0
                st += tk[k]
                sx += px[i]
                sy += py[i]
        if s == 0:
            continue
        tm, xm, ym = st / s, sx / s, sy / s
        stt = stx = sty = 0.0
        for k in range(w):
            if members[t, k] >= 0:
                i = off[k] + members[t, k]
                dt = tk[k] - tm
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
