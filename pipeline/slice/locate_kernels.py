"""The compiled kernels of bead location (:mod:`pipeline.slice.fastlocate`, and the Gaussian and disc
estimators of :mod:`pipeline.slice.locate`): numba functions, compiled on first use and kept in
numba's on-disk cache (``cache=True``), releasing the GIL while they run (``nogil=True``) so that
threads locate frames in parallel.  The steps are described in :mod:`pipeline.slice.fastlocate`.

The entry points are :func:`locate`, :func:`frame_signal`, :func:`signal_level`,
:func:`add_centres`, :func:`gauss_refine` and :func:`disc_refine`; the callers pass C-ordered
arrays of a few dtypes (:func:`pipeline.slice.fastlocate.kernel_image`), so that numba compiles few
specialisations.
"""
from __future__ import annotations

import math

import numba
import numpy as np

# The constants of the steps (:mod:`pipeline.slice.fastlocate` describes them), compiled into the kernels.
LEVEL_STEP = 3         # the level is estimated on every third pixel in each direction
# deblending (fast_locate(deblend=True)):
DIP = 0.9              # two maxima are two highlights when the signal between dips below DIP x the dimmer
MIN_PAIR_PX = 4.5      # closer maxima are taken for one highlight (and split again if it is elongated)
DEBLEND_ROUNDS = 2     # passes refining crowded beads with their neighbours' spots subtracted
SPLIT_EXCESS_PX2 = 0.15  # a window this elongated (covariance eigenvalue difference) holds two highlights
MIN_SPLIT_PX = 3.0     # and is split into two when they settle at least this far apart
NFINE = 4096   # fine bins of the level histogram
NOTSU = 256    # Otsu's bins (as :func:`pipeline.slice.binarise.otsu_level`): NFINE / NOTSU fine bins each


@numba.njit(cache=True, nogil=True)
def _coarse_background(img, block, invert, top):
    """(gr, gc) float32 grid of blocks: the minimum over each block x block block of the frame (of
    ``top - frame`` if ``invert``), then the maximum over 3 x 3 blocks (edge blocks replicated)."""
    rows, cols = img.shape
    gr = (rows + block - 1) // block
    gc = (cols + block - 1) // block
    low = np.empty((gr, gc), np.float32)
    ext = np.empty(cols, np.float32)
    for br in range(gr):
        r0 = br * block
        r1 = min(r0 + block, rows)
        for c in range(cols):
            ext[c] = img[r0, c]
        for r in range(r0 + 1, r1):
            if invert:
                for c in range(cols):
                    ext[c] = max(ext[c], np.float32(img[r, c]))
            else:
                for c in range(cols):
                    ext[c] = min(ext[c], np.float32(img[r, c]))
        for bc in range(gc):
            m = ext[bc * block]
            for c in range(bc * block + 1, min((bc + 1) * block, cols)):
                m = max(m, ext[c]) if invert else min(m, ext[c])
            low[br, bc] = top - m if invert else m
    out = np.empty((gr, gc), np.float32)
    for i in range(gr):
        for j in range(gc):
            m = -np.inf
            for ii in range(max(i - 1, 0), min(i + 2, gr)):
                for jj in range(max(j - 1, 0), min(j + 2, gc)):
                    m = max(m, low[ii, jj])
            out[i, j] = m
    return out



@numba.njit(cache=True, nogil=True)
def _interp_table(n, block):
    """For each of n pixels: the lower block index and the weight of the next block (linear
    interpolation between block centres, constant beyond the first and last centres)."""
    nb = (n + block - 1) // block
    centre = np.empty(nb)
    for b in range(nb):
        centre[b] = 0.5 * (b * block + min((b + 1) * block, n) - 1)
    idx = np.zeros(n, np.int64)
    frac = np.zeros(n, np.float32)
    b = 0
    for p in range(n):
        while b + 1 < nb and centre[b + 1] <= p:
            b += 1
        idx[p] = b
        if b + 1 < nb and p > centre[0]:
            frac[p] = (p - centre[b]) / (centre[b + 1] - centre[b])
    return idx, frac



@numba.njit(cache=True, nogil=True)
def frame_signal(img, block, invert, top, span):
    """The frame (``top - frame`` if ``invert``) minus its smooth background, (rows, cols) float32,
    computed in each row's columns [span[r, 0], span[r, 1]) and 0 elsewhere (the background is
    always estimated from the whole frame)."""
    rows, cols = img.shape
    g = _coarse_background(img, block, invert, top)
    gr, gc = g.shape
    ri, rf = _interp_table(rows, block)
    ci, cf = _interp_table(cols, block)
    # each coarse row interpolated along the columns, then rows interpolated between those
    u = np.empty((gr, cols), np.float32)
    for i in range(gr):
        for c in range(cols):
            j = ci[c]
            j1 = min(j + 1, gc - 1)
            u[i, c] = g[i, j] + cf[c] * (g[i, j1] - g[i, j])
    full = True
    for r in range(rows):
        full = full and span[r, 0] <= 0 and span[r, 1] >= cols
    sig = np.empty((rows, cols), np.float32) if full else np.zeros((rows, cols), np.float32)
    for r in range(rows):
        i = ri[r]
        i1 = min(i + 1, gr - 1)
        f = rf[r]
        c0 = max(span[r, 0], 0)
        c1 = min(span[r, 1], cols)
        if c1 <= c0:
            continue
        # 1-D slices starting at 0: the loops vectorise (a loop from c0 > 0 does not)
        s_, m_, a_, b_ = sig[r, c0:c1], img[r, c0:c1], u[i, c0:c1], u[i1, c0:c1]
        if invert:
            for k in range(s_.size):
                s_[k] = (top - np.float32(m_[k])) - (a_[k] + f * (b_[k] - a_[k]))
        else:
            for k in range(s_.size):
                s_[k] = np.float32(m_[k]) - (a_[k] + f * (b_[k] - a_[k]))
    return sig



@numba.njit(cache=True, nogil=True)
def _cum_at(cum, hist, lo, bw, x, kmax):
    """Interpolated count of samples below x, from fine bins [0, kmax) only."""
    u = (x - lo) / bw
    if u <= 0.0:
        return 0.0
    i = int(u)
    if i >= kmax:
        return float(cum[kmax])
    return cum[i] + (u - i) * hist[i]



@numba.njit(cache=True, nogil=True)
def signal_level(sig, step, otsu_only, span):
    """Otsu's level of the signal sampled every ``step`` px (rows and columns, within each row's
    span), or (``otsu_only`` False) the auto level; and the pedestal (median below Otsu's level)."""
    rows, cols = sig.shape
    lo = np.inf
    hi = -np.inf
    for r in range(0, rows, step):
        for c in range((max(span[r, 0], 0) + step - 1) // step * step, min(span[r, 1], cols), step):
            v = sig[r, c]
            lo = min(lo, v)
            hi = max(hi, v)
    if not hi > lo:
        return hi, hi
    hist = np.zeros(NFINE, np.int64)
    scale = NFINE / (hi - lo)
    for r in range(0, rows, step):
        for c in range((max(span[r, 0], 0) + step - 1) // step * step, min(span[r, 1], cols), step):
            i = int((sig[r, c] - lo) * scale)
            hist[min(i, NFINE - 1)] += 1
    cum = np.zeros(NFINE + 1)  # cumulative counts of the fine bins (exact: integer counts)
    for i in range(NFINE):
        cum[i + 1] = cum[i] + hist[i]
    # Otsu on NOTSU bins: maximise w0 w1 (mu0 - mu1)^2 (the first maximum, as np.argmax)
    per = NFINE // NOTSU
    width = (hi - lo) / NOTSU
    total_w = 0.0
    total_m = 0.0
    for j in range(NOTSU):
        n = cum[(j + 1) * per] - cum[j * per]
        total_w += n
        total_m += n * (lo + (j + 0.5) * width)
    w0 = 0.0
    m0 = 0.0
    best = -1.0
    jbest = 0
    for j in range(NOTSU):
        n = cum[(j + 1) * per] - cum[j * per]
        w0 += n
        m0 += n * (lo + (j + 0.5) * width)
        w1 = total_w - w0
        mu0 = m0 / max(w0, 1.0)
        mu1 = (total_m - m0) / max(w1, 1.0)
        b = w0 * w1 * (mu0 - mu1) ** 2
        if b > best:
            best = b
            jbest = j
    otsu = lo + (jbest + 0.5) * width
    # the pixels below Otsu's level (the fine bins below the centre of Otsu's bin): median, MAD
    kmax = jbest * per + per // 2
    n_below = cum[kmax]
    if n_below == 0:
        return otsu, otsu
    bw = (hi - lo) / NFINE
    half = 0.5 * n_below
    k = 0
    while cum[k + 1] < half:
        k += 1
    ped = lo + (k + (half - cum[k]) / max(hist[k], 1)) * bw
    a, b = 0.0, hi - lo  # bisect for t: half of the samples lie within ped +- t
    for _ in range(40):
        t = 0.5 * (a + b)
        if _cum_at(cum, hist, lo, bw, ped + t, kmax) - _cum_at(cum, hist, lo, bw, ped - t, kmax) < half:
            a = t
        else:
            b = t
    noise = 1.4826 * 0.5 * (a + b)
    return (otsu if otsu_only else max(0.5 * otsu, ped + 5.0 * noise)), ped



@numba.njit(cache=True, nogil=True)
def _row_max3(sig, r, out):
    """out[c] = max(sig[r, c-1:c+2]) (the row's edges use the pixels there are)."""
    row = sig[r]
    cols = row.size
    out[0] = max(row[0], row[1])
    for c in range(1, cols - 1):
        out[c] = max(max(row[c - 1], row[c]), row[c + 1])
    out[cols - 1] = max(row[cols - 2], row[cols - 1])



@numba.njit(cache=True, nogil=True)
def _seeds(sig, level, span):
    """Local maxima above ``level`` (strictly above the earlier neighbours, not below the later ones).

    Returns (n, 2) int64 (row, col) in raster order.  ``span`` (rows, 2) limits each row to columns
    [lo, hi).  A row is first flagged where a pixel is above the level and no smaller than its 3 x 3
    maximum (branch-free, vectorised), then the flags are scanned eight at a time.
    """
    rows, cols = sig.shape
    out = np.empty((((rows + 1) // 2) * ((cols + 1) // 2), 2), np.int64)  # maxima are never 8-adjacent
    if rows < 3 or cols < 3:
        return out[:0]
    n = 0
    h0 = np.empty(cols, np.float32)
    h1 = np.empty(cols, np.float32)
    h2 = np.empty(cols, np.float32)
    nw = (cols + 7) // 8
    flag = np.zeros(nw * 8, np.uint8)
    words = flag.view(np.uint64)
    _row_max3(sig, 0, h0)
    _row_max3(sig, 1, h1)
    for r in range(1, rows - 1):
        _row_max3(sig, r + 1, h2)
        c_lo = max(span[r, 0], 1)
        c_hi = min(span[r, 1], cols - 1)
        row = sig[r]  # a 1-D view, and no condition around the loop: it vectorises
        for c in range(cols):
            v = row[c]
            flag[c] = np.uint8(v > level) & np.uint8(v >= max(max(h0[c], h1[c]), h2[c]))
        for w in range(c_lo // 8, (c_hi + 7) // 8):
            if words[w] == 0:
                continue
            for c in range(max(8 * w, c_lo), min(8 * w + 8, c_hi)):
                if flag[c] == 0:
                    continue
                v = row[c]
                # ties: a plateau gives one seed, at its first pixel in raster order
                if not (v > sig[r - 1, c - 1] and v > sig[r - 1, c] and v > sig[r - 1, c + 1] and v > sig[r, c - 1]):
                    continue
                out[n, 0] = r
                out[n, 1] = c
                n += 1
        h0, h1, h2 = h1, h2, h0
    return out[:n]



@numba.njit(cache=True, nogil=True)
def _touches_border(sig, level, r0, c0, reach, label, stack):
    """Whether the blob of (r0, c0) (8-connected pixels > level, explored within ``reach`` px of
    the seed) has a pixel on the frame's outermost rows or columns.  ``label`` is reset after use."""
    rows, cols = sig.shape
    label[r0, c0] = 1
    stack[0] = r0 * cols + c0
    top = 1
    seen = 1
    touch = False
    while top > 0:
        top -= 1
        p = stack[top]
        r = p // cols
        c = p - r * cols
        if r == 0 or c == 0 or r == rows - 1 or c == cols - 1:
            touch = True
            break
        for rr in range(max(r - 1, r0 - reach), min(r + 2, r0 + reach + 1)):
            for cc in range(max(c - 1, c0 - reach), min(c + 2, c0 + reach + 1)):
                if label[rr, cc] == 0 and sig[rr, cc] > level:
                    label[rr, cc] = 1
                    stack[top] = rr * cols + cc
                    top += 1
                    stack[stack.size - seen - 1] = rr * cols + cc  # remember to reset, from the far end
                    seen += 1
    # reset the labels set (the seed, and those remembered at the stack's far end)
    label[r0, c0] = 0
    for k in range(1, seen):
        p = stack[stack.size - k - 1]
        label[p // cols, p - (p // cols) * cols] = 0
    return touch



@numba.njit(cache=True, nogil=True)
def _blob_stats(sig, level, seeds, half, reach):
    """Per seed: area (pixels > level within +-``half`` px), their summed signal, and whether the
    seed's blob touches the frame's outermost pixels (flood-filled only for seeds within ``reach``
    of the border: no blob of a highlight reaches further)."""
    rows, cols = sig.shape
    n = seeds.shape[0]
    area = np.zeros(n, np.int64)
    mass = np.zeros(n)
    touch = np.zeros(n, np.bool_)
    side = 2 * reach + 1
    label = np.zeros((rows, cols), np.uint8)
    stack = np.empty(2 * side * side + 2, np.int64)
    for s in range(n):
        r0, c0 = seeds[s, 0], seeds[s, 1]
        a = 0
        m = 0.0
        for r in range(max(r0 - half, 0), min(r0 + half + 1, rows)):
            for c in range(max(c0 - half, 0), min(c0 + half + 1, cols)):
                v = sig[r, c]
                above = v > level  # branch-free: about half the window's pixels are above
                a += above
                m += v * above
        area[s] = a
        mass[s] = m
        if r0 < reach or c0 < reach or r0 >= rows - reach or c0 >= cols - reach:
            touch[s] = _touches_border(sig, level, r0, c0, reach, label, stack)
    return area, mass, touch



@numba.njit(cache=True, nogil=True)
def _path_min(sig, r0, c0, r1, c1):
    """The lowest signal on the straight 8-connected pixel path between two pixels (ends excluded)."""
    n = max(abs(r1 - r0), abs(c1 - c0))
    low = np.inf
    for s in range(1, n):
        r = int(math.floor(r0 + (r1 - r0) * s / n + 0.5))
        c = int(math.floor(c0 + (c1 - c0) * s / n + 0.5))
        low = min(low, sig[r, c])
    return low



@numba.njit(cache=True, nogil=True)
def _one_highlight(sig, seeds, distance, level, deblend):
    """True for each seed that shares its highlight with a brighter seed within ``distance`` px.

    Without ``deblend``, two seeds are one highlight when the straight path between them stays
    above the level (one blob: the blob estimators' one centre per blob).  With ``deblend``, when
    they are closer than ``MIN_PAIR_PX`` or the signal between them never falls below ``DIP`` times
    the dimmer peak (noise on one highlight: two highlights, even touching ones, dip between their
    peaks); touching highlights with one maximum are split later (:func:`_refine`).
    """
    n = seeds.shape[0]
    drop = np.zeros(n, np.bool_)
    d2 = distance * distance
    for i in range(n):
        ri, ci = seeds[i, 0], seeds[i, 1]
        for j in range(i + 1, n):
            rj, cj = seeds[j, 0], seeds[j, 1]
            if rj - ri > distance:
                break  # seeds are in raster order
            dd = (rj - ri) ** 2 + (cj - ci) ** 2
            if dd > d2:
                continue
            low = _path_min(sig, ri, ci, rj, cj)
            if deblend:
                same = dd < MIN_PAIR_PX ** 2 or low >= DIP * min(sig[ri, ci], sig[rj, cj])
            else:
                same = low > level
            if not same:
                continue
            if sig[rj, cj] > sig[ri, ci]:
                drop[i] = True
            else:
                drop[j] = True
    return drop



@numba.njit(cache=True, nogil=True)
def _axis_weights(out, k0, k1, delta, kern, half, e):
    """out[k - k0] = exp(-(k - delta)^2 / (2 sigma^2)) / exp(-delta^2 / (2 sigma^2)) for k0 <= k <= k1,
    as kern[k + half] * e^k with e = exp(delta / sigma^2): one exponential per axis and step (the
    dropped factor is common to the whole window and cancels in the centre of mass)."""
    p = 1.0
    if k0 < 0:
        inv_e = 1.0 / e
        for _ in range(-k0):
            p *= inv_e
    else:
        for _ in range(k0):
            p *= e
    for k in range(k0, k1 + 1):
        out[k - k0] = kern[k + half] * p
        p *= e



@numba.njit(cache=True, nogil=True, fastmath=True)  # sums may be reassociated: they vectorise
def _refine_one(sig, xc, yc, sigma, half, kern, gx, gy, iters, tol, nb_x, nb_y, nb_amp):
    """One bead's Gaussian-weighted centre of mass, iterated to its fixed point from (xc, yc).

    Each step moves twice the distance to the window's centre of mass (for a window matching the
    spot the centre of mass lies half-way to the spot's centre: the step is then exact), by at most
    1 px per axis; the window (+-``half`` px about the nearest pixel) is clipped at the frame border.
    Iteration stops when both components of a step are below ``tol`` (the error left is a fraction
    of it).  Neighbours (centres ``nb_x``, ``nb_y``, amplitudes ``nb_amp``, Gaussian spots of width
    ``sigma``) are subtracted from the window's sums analytically: for a spot of amplitude A at
    distance b from the window's centre, the window holds mass 2 pi A s^2 exp(-b^2 / (4 sigma^2))
    (s^2 = sigma^2 / 2) centred at b / 2.

    Returns x, y and the window's Gaussian-weighted mass (neighbours removed) at the last step.
    """
    rows, cols = sig.shape
    inv2 = 1.0 / (sigma * sigma)
    m_true = 0.0
    for it in range(iters):
        ic = int(math.floor(xc + 0.5))
        ir = int(math.floor(yc + 0.5))
        kx0 = max(-half, -ic)
        kx1 = min(half, cols - 1 - ic)
        ky0 = max(-half, -ir)
        ky1 = min(half, rows - 1 - ir)
        if kx1 < kx0 or ky1 < ky0:
            break
        dxp = xc - ic
        dyp = yc - ir
        _axis_weights(gx, kx0, kx1, dxp, kern, half, math.exp(dxp * inv2))
        _axis_weights(gy, ky0, ky1, dyp, kern, half, math.exp(dyp * inv2))
        m = 0.0
        mx = 0.0
        my = 0.0
        for ky in range(ky0, ky1 + 1):
            t = 0.0
            u = 0.0
            for kx in range(kx0, kx1 + 1):
                w = sig[ir + ky, ic + kx] * gx[kx - kx0]
                t += w
                u += w * kx
            wy = gy[ky - ky0]
            m += wy * t
            mx += wy * u
            my += wy * t * ky
        # the weights above are exp(-(k - delta)^2 / 2 sigma^2) times this factor
        scale = math.exp(0.5 * (dxp * dxp + dyp * dyp) * inv2)
        for j in range(nb_x.size):
            bx = nb_x[j] - xc
            by = nb_y[j] - yc
            mj = scale * nb_amp[j] * math.pi * sigma * sigma * math.exp(-0.25 * (bx * bx + by * by) * inv2)
            m -= mj
            mx -= mj * (0.5 * bx + dxp)
            my -= mj * (0.5 * by + dyp)
        m_true = m / scale
        if m <= 0:
            break
        dx = min(max(2.0 * (mx / m - dxp), -1.0), 1.0)
        dy = min(max(2.0 * (my / m - dyp), -1.0), 1.0)
        xc += dx
        yc += dy
        if abs(dx) < tol and abs(dy) < tol:
            break
    return xc, yc, m_true



@numba.njit(cache=True, nogil=True)
def _parabola_start(sig, r, c):
    """The integer peak (r, c) moved by a 3-point parabola through its row and column: (x, y)."""
    rows, cols = sig.shape
    yc = float(r)
    xc = float(c)
    if 0 < r < rows - 1:
        den = 2.0 * sig[r, c] - sig[r - 1, c] - sig[r + 1, c]
        if den > 0:
            yc += min(max(0.5 * (sig[r + 1, c] - sig[r - 1, c]) / den, -0.5), 0.5)
    if 0 < c < cols - 1:
        den = 2.0 * sig[r, c] - sig[r, c - 1] - sig[r, c + 1]
        if den > 0:
            xc += min(max(0.5 * (sig[r, c + 1] - sig[r, c - 1]) / den, -0.5), 0.5)
    return xc, yc



@numba.njit(cache=True, nogil=True)
def _neighbours(seeds, distance):
    """Pairs of seeds (raster order) closer than ``distance``, as CSR lists: start (n + 1,), index."""
    n = seeds.shape[0]
    count = np.zeros(n + 1, np.int64)
    d2 = distance * distance
    for i in range(n):
        for j in range(i + 1, n):
            dr = seeds[j, 0] - seeds[i, 0]
            if dr > distance:
                break
            dc = seeds[j, 1] - seeds[i, 1]
            if dr * dr + dc * dc < d2:
                count[i + 1] += 1
                count[j + 1] += 1
    for i in range(n):
        count[i + 1] += count[i]
    index = np.empty(count[n], np.int64)
    fill = count[:n].copy()
    for i in range(n):
        for j in range(i + 1, n):
            dr = seeds[j, 0] - seeds[i, 0]
            if dr > distance:
                break
            dc = seeds[j, 1] - seeds[i, 1]
            if dr * dr + dc * dc < d2:
                index[fill[i]] = j
                fill[i] += 1
                index[fill[j]] = i
                fill[j] += 1
    return count, index



@numba.njit(cache=True, nogil=True, fastmath=True)
def _anisotropy(sig, xc, yc, sigma, half, kern, gx, gy, nb_x, nb_y, nb_amp, pedestal):
    """The Gaussian-weighted covariance of the window at (xc, yc), neighbours' spots and the
    pedestal removed: (its eigenvalue difference px^2, the major axis' unit vector ex, ey).

    A single spot matching the window has covariance sigma^2 / 2 along every axis; two touching
    spots the window holds as one are elongated along the line joining them.
    """
    rows, cols = sig.shape
    inv2 = 1.0 / (sigma * sigma)
    ic = int(math.floor(xc + 0.5))
    ir = int(math.floor(yc + 0.5))
    kx0 = max(-half, -ic)
    kx1 = min(half, cols - 1 - ic)
    ky0 = max(-half, -ir)
    ky1 = min(half, rows - 1 - ir)
    dxp = xc - ic
    dyp = yc - ir
    _axis_weights(gx, kx0, kx1, dxp, kern, half, math.exp(dxp * inv2))
    _axis_weights(gy, ky0, ky1, dyp, kern, half, math.exp(dyp * inv2))
    scale = math.exp(0.5 * (dxp * dxp + dyp * dyp) * inv2)
    m = sxx = syy = sxy = 0.0  # sums about the centre (xc, yc)
    for ky in range(ky0, ky1 + 1):
        t = u = u2 = 0.0
        for kx in range(kx0, kx1 + 1):
            w = sig[ir + ky, ic + kx] * gx[kx - kx0]
            dx = kx - dxp
            t += w
            u += w * dx
            u2 += w * dx * dx
        wy = gy[ky - ky0] / scale
        dy = ky - dyp
        m += wy * t
        sxx += wy * u2
        syy += wy * t * dy * dy
        sxy += wy * u * dy
    s2 = 0.5 * sigma * sigma  # a matched spot's weighted variance
    ped = 2.0 * math.pi * sigma * sigma * pedestal
    m -= ped
    sxx -= ped * sigma * sigma
    syy -= ped * sigma * sigma
    for j in range(nb_x.size):
        bx = nb_x[j] - xc
        by = nb_y[j] - yc
        mj = nb_amp[j] * math.pi * sigma * sigma * math.exp(-0.25 * (bx * bx + by * by) * inv2)
        m -= mj
        sxx -= mj * (s2 + 0.25 * bx * bx)
        syy -= mj * (s2 + 0.25 * by * by)
        sxy -= mj * 0.25 * bx * by
    if m <= 0:
        return 0.0, 1.0, 0.0
    cxx, cyy, cxy = sxx / m, syy / m, sxy / m
    d = math.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)
    angle = 0.5 * math.atan2(2.0 * cxy, cxx - cyy)
    return 2.0 * d, math.cos(angle), math.sin(angle)



@numba.njit(cache=True, nogil=True)
def _amplitude(m, sigma, pedestal):
    """A spot's amplitude from the Gaussian-weighted mass at its fixed point (pi A sigma^2 + the
    pedestal's 2 pi P sigma^2)."""
    return max((m - 2.0 * math.pi * sigma * sigma * pedestal) / (math.pi * sigma * sigma), 0.0)



@numba.njit(cache=True, nogil=True)
def _gather(out, amp, start, index, i, nbx, nby, nba, extra_x, extra_y, extra_a):
    """Bead i's neighbours (and one extra spot if extra_a > 0) into nbx, nby, nba; returns their count."""
    k0, k1 = start[i], start[i + 1]
    for k in range(k0, k1):
        j = index[k]
        nbx[k - k0], nby[k - k0], nba[k - k0] = out[j, 0], out[j, 1], amp[j]
    n = k1 - k0
    if extra_a > 0:
        nbx[n], nby[n], nba[n] = extra_x, extra_y, extra_a
        n += 1
    return n



@numba.njit(cache=True, nogil=True)
def _refine(sig, seeds, sigma, half, iters, tol, pedestal, neighbour_px, rounds, split_excess, min_split_px):
    """Centres (x, y) of the beads of the seeds (row, col), in three passes:

    1. each bead's fixed point alone (:func:`_refine_one` from the parabola start);
    2. ``rounds`` passes in which the beads with a neighbour within ``neighbour_px`` are refined
       again with their neighbours' spots subtracted (amplitudes from the last pass);
    3. a bead whose window is elongated (:func:`_anisotropy` above ``split_excess`` px^2) holds two
       touching highlights with one maximum: it is split into two spots along its major axis,
       refined against each other; the split is kept when they settle ``min_split_px`` apart.

    A spot of amplitude A centred in the window holds Gaussian-weighted mass pi A sigma^2, and the
    pedestal P of the signal 2 pi P sigma^2: A follows from the mass at the fixed point.

    Returns (m, 2) centres, (m,) amplitudes and (m,) the seed each centre came from (m >= n: the
    second spots of split beads come last).
    """
    n = seeds.shape[0]
    out = np.empty((2 * n, 2))
    amp = np.zeros(2 * n)
    origin = np.empty(2 * n, np.int64)
    kern = np.empty(2 * half + 1)
    for k in range(-half, half + 1):
        kern[k + half] = math.exp(-0.5 * k * k / (sigma * sigma))
    gx = np.empty(2 * half + 1)
    gy = np.empty(2 * half + 1)
    none = np.zeros(0)
    for i in range(n):
        x0, y0 = _parabola_start(sig, seeds[i, 0], seeds[i, 1])
        out[i, 0], out[i, 1], m = _refine_one(sig, x0, y0, sigma, half, kern, gx, gy, iters, tol, none, none, none)
        # the first amplitude from the peak pixel: the mass of a crowded bead's window holds its neighbours' light
        amp[i] = max(sig[seeds[i, 0], seeds[i, 1]] - pedestal, 0.0)
        origin[i] = i
    if rounds == 0 and not split_excess < np.inf:
        return out[:n], amp[:n], origin[:n]
    start, index = _neighbours(seeds, neighbour_px)
    nbx = np.empty(index.size + 1)
    nby = np.empty(index.size + 1)
    nba = np.empty(index.size + 1)
    for _ in range(rounds):
        for i in range(n):
            if start[i + 1] == start[i]:
                continue
            k = _gather(out, amp, start, index, i, nbx, nby, nba, 0.0, 0.0, 0.0)
            out[i, 0], out[i, 1], m = _refine_one(sig, out[i, 0], out[i, 1], sigma, half, kern, gx, gy, iters, tol,
                                                  nbx[:k], nby[:k], nba[:k])
            amp[i] = _amplitude(m, sigma, pedestal)
    total = n
    for i in range(n):
        k = _gather(out, amp, start, index, i, nbx, nby, nba, 0.0, 0.0, 0.0)
        excess, ex, ey = _anisotropy(sig, out[i, 0], out[i, 1], sigma, half, kern, gx, gy, nbx[:k], nby[:k], nba[:k],
                                     pedestal)
        if excess <= split_excess:
            continue
        # two spots, half the amplitude each, min_split_px apart along the major axis, refined in turn
        h = 0.5 * min_split_px
        px, py, pa = out[i, 0] + h * ex, out[i, 1] + h * ey, 0.5 * amp[i]
        qx, qy, qa = out[i, 0] - h * ex, out[i, 1] - h * ey, 0.5 * amp[i]
        for _ in range(2 * rounds + 2):
            k = _gather(out, amp, start, index, i, nbx, nby, nba, qx, qy, qa)
            px, py, m = _refine_one(sig, px, py, sigma, half, kern, gx, gy, iters, tol, nbx[:k], nby[:k], nba[:k])
            pa = _amplitude(m, sigma, pedestal)
            k = _gather(out, amp, start, index, i, nbx, nby, nba, px, py, pa)
            qx, qy, m = _refine_one(sig, qx, qy, sigma, half, kern, gx, gy, iters, tol, nbx[:k], nby[:k], nba[:k])
            qa = _amplitude(m, sigma, pedestal)
        if (px - qx) ** 2 + (py - qy) ** 2 >= min_split_px ** 2 and min(pa, qa) > 0.2 * amp[i]:
            out[i, 0], out[i, 1], amp[i] = px, py, pa
            out[total, 0], out[total, 1], amp[total] = qx, qy, qa
            origin[total] = i
            total += 1
    return out[:total], amp[:total], origin[:total]



@numba.njit(cache=True, nogil=True)
def _unique(x, y, peak, distance):
    """Keep one of each group of centres closer than ``distance``: the one with the higher peak."""
    n = x.size
    keep = np.ones(n, np.bool_)
    # indices sorted by y: an insertion sort, linear for the nearly sorted centres of raster-order seeds
    order = np.arange(n)
    for a in range(1, n):
        i = order[a]
        b = a - 1
        while b >= 0 and y[order[b]] > y[i]:
            order[b + 1] = order[b]
            b -= 1
        order[b + 1] = i
    d2 = distance * distance
    for a in range(n):
        i = order[a]
        for b in range(a + 1, n):
            j = order[b]
            if y[j] - y[i] >= distance:
                break
            if (x[j] - x[i]) ** 2 + (y[j] - y[i]) ** 2 < d2:
                if peak[j] > peak[i] or (peak[j] == peak[i] and j < i):
                    keep[i] = False
                else:
                    keep[j] = False
    return keep



@numba.njit(cache=True, nogil=True)
def _pad_spans(span, pad, cols):
    """Row spans grown by ``pad`` px in every direction (rows and columns), clipped to the frame."""
    rows = span.shape[0]
    out = np.empty_like(span)
    for r in range(rows):
        lo = cols
        hi = 0
        for rr in range(max(r - pad, 0), min(r + pad + 1, rows)):
            if span[rr, 1] > span[rr, 0]:
                lo = min(lo, span[rr, 0] - pad)
                hi = max(hi, span[rr, 1] + pad)
        out[r, 0] = max(lo, 0)
        out[r, 1] = max(min(hi, cols), out[r, 0])
    return out



@numba.njit(cache=True, nogil=True)
def locate(img, block, invert, top, level_mode, fixed_level, span, min_area, max_area, area_half, reach,
            sigma, half, iters, tol, distance, deblend):
    """The whole fast path on one frame; returns x, y, mass, area of the beads kept, and the level."""
    rows, cols = img.shape
    padded = _pad_spans(span, half + 1, cols)  # the refine window reaches beyond a seed's span
    sig = frame_signal(img, block, invert, top, padded)
    level, pedestal = signal_level(sig, LEVEL_STEP, level_mode == 2, span)
    if level_mode == 0:
        level = fixed_level
    level = np.float32(level)
    seeds = _seeds(sig, level, span)
    area, mass, touch = _blob_stats(sig, level, seeds, area_half, reach)
    second = _one_highlight(sig, seeds, 2 * area_half + 1, level, deblend)
    n = 0
    for s in range(seeds.shape[0]):
        if not touch[s] and not second[s] and min_area <= area[s] <= max_area:
            seeds[n, 0] = seeds[s, 0]
            seeds[n, 1] = seeds[s, 1]
            area[n] = area[s]
            mass[n] = mass[s]
            n += 1
    seeds, area, mass = seeds[:n], area[:n], mass[:n]
    xy, amp, origin = _refine(sig, seeds, sigma, half, iters, tol, max(pedestal, 0.0), 2.0 * half,
                              DEBLEND_ROUNDS if deblend else 0, SPLIT_EXCESS_PX2 if deblend else np.inf, MIN_SPLIT_PX)
    x = xy[:, 0].copy()
    y = xy[:, 1].copy()
    keep = _unique(x, y, amp, distance)
    for s in range(x.size):
        if not (0.0 <= x[s] <= cols - 1 and 0.0 <= y[s] <= rows - 1):
            keep[s] = False
    return x[keep], y[keep], mass[origin][keep], area[origin][keep].astype(np.int32), level



@numba.njit(cache=True, nogil=True)
def add_centres(hist, x, y, oversample):
    rows, cols = hist.shape
    for i in range(x.size):
        c = min(max(int((x[i] + 0.5) * oversample), 0), cols - 1)
        r = min(max(int((y[i] + 0.5) * oversample), 0), rows - 1)
        hist[r, c] += 1



@numba.njit(cache=True, nogil=True)
def gauss_refine(signal, x, y, sigma, half, iters):
    rows, cols = signal.shape
    n = x.size
    out = np.empty((n, 2))
    gx = np.empty(2 * half + 1)
    gy = np.empty(2 * half + 1)
    inv = 1.0 / (2.0 * sigma * sigma)
    for i in range(n):
        xc, yc = x[i], y[i]
        for _ in range(iters):
            c0 = int(np.floor(xc + 0.5)) - half
            r0 = int(np.floor(yc + 0.5)) - half
            # the window is clipped to the frame: beyond a kept blob the signal is ~0 anyway
            jc0, jc1 = max(0, -c0), min(2 * half, cols - 1 - c0)
            jr0, jr1 = max(0, -r0), min(2 * half, rows - 1 - r0)
            if jc1 < jc0 or jr1 < jr0:
                break
            for j in range(2 * half + 1):
                gx[j] = np.exp(-((c0 + j - xc) ** 2) * inv)
                gy[j] = np.exp(-((r0 + j - yc) ** 2) * inv)
            m = 0.0
            mx = 0.0
            my = 0.0
            for jr in range(jr0, jr1 + 1):
                for jc in range(jc0, jc1 + 1):
                    w = signal[r0 + jr, c0 + jc] * gx[jc] * gy[jr]
                    m += w
                    mx += w * (jc + c0)
                    my += w * (jr + r0)
            if m <= 0:
                break
            # the Gaussian-weighted centre of a Gaussian spot moves half-way to the true centre
            # when the window matches the spot: step twice as far (converges for any near match)
            dx = min(max(2.0 * (mx / m - xc), -1.0), 1.0)
            dy = min(max(2.0 * (my / m - yc), -1.0), 1.0)
            xc += dx
            yc += dy
            if abs(dx) < 1e-4 and abs(dy) < 1e-4:
                break
        out[i, 0] = xc
        out[i, 1] = yc
    return out



@numba.njit(cache=True, nogil=True)
def disc_refine(signal, x, y, radius, iters, tol):
    rows, cols = signal.shape
    n = x.size
    out = np.empty((n, 2))
    mass = np.zeros(n)
    valid = np.zeros(n, np.bool_)
    for i in range(n):
        xc, yc = x[i], y[i]
        m = 0.0
        last = np.inf
        for _ in range(iters):
            # pixels of positive weight lie strictly within `radius` of the centre
            c0 = int(np.floor(xc - radius)) + 1
            c1 = int(np.ceil(xc + radius)) - 1
            r0 = int(np.floor(yc - radius)) + 1
            r1 = int(np.ceil(yc + radius)) - 1
            if c0 < 0 or r0 < 0 or c1 >= cols or r1 >= rows:
                m = 0.0  # the window leaves the frame: a cut bead
                break
            m = 0.0
            mx = 0.0
            my = 0.0
            for r in range(r0, r1 + 1):
                for c in range(c0, c1 + 1):
                    s = signal[r, c]
                    if s <= 0:
                        continue
                    w = radius - np.sqrt((c - xc) ** 2 + (r - yc) ** 2)
                    if w <= 0:
                        continue
                    if w > 1:
                        w = 1.0
                    w *= s
                    m += w
                    mx += w * c
                    my += w * r
            if m <= 0:
                break
            nx = mx / m
            ny = my / m
            step = max(abs(nx - xc), abs(ny - yc))
            xc = nx
            yc = ny
            # a linear contraction by q per step lies step * q / (1 - q) from its fixed point
            q = min(step / last, 0.95) if last > 0 else 0.0
            last = step
            if step * max(q / (1.0 - q), 1.0) < tol:
                valid[i] = True
                break
        out[i, 0] = xc
        out[i, 1] = yc
        mass[i] = m
    return out, mass, valid



@numba.njit(cache=True, nogil=True)
def _bilinear(sig, x, y):
    """The signal at a sub-pixel point (bilinear); -inf outside the frame."""
    rows, cols = sig.shape
    if x < 0 or y < 0 or x > cols - 1 or y > rows - 1:
        return -np.inf
    c = min(int(x), cols - 2)
    r = min(int(y), rows - 2)
    fx = x - c
    fy = y - r
    return ((1 - fy) * ((1 - fx) * sig[r, c] + fx * sig[r, c + 1])
            + fy * ((1 - fx) * sig[r + 1, c] + fx * sig[r + 1, c + 1]))


@numba.njit(cache=True, nogil=True)
def _solve3(a00, a01, a02, a11, a12, a22, b0, b1, b2):
    """The solution of the symmetric 3 x 3 system A u = b (Cramer's rule)."""
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if det == 0.0:
        return 0.0, 0.0, np.inf
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    return ((c00 * b0 + c01 * b1 + c02 * b2) / det, (c01 * b0 + c11 * b1 + c12 * b2) / det,
            (c02 * b0 + c12 * b1 + c22 * b2) / det)


@numba.njit(cache=True, nogil=True)
def _disc_sum(sig, xc, yc, rc):
    """The signal summed over the pixels within ``rc`` of (xc, yc)."""
    rows, cols = sig.shape
    m = 0.0
    for r in range(max(int(math.floor(yc - rc)), 0), min(int(math.ceil(yc + rc)) + 1, rows)):
        for c in range(max(int(math.floor(xc - rc)), 0), min(int(math.ceil(xc + rc)) + 1, cols)):
            if (c - xc) ** 2 + (r - yc) ** 2 <= rc * rc:
                m += sig[r, c]
    return m


@numba.njit(cache=True, nogil=True)
def edge_circle_refine(sig, level, x, y, radius, n_rays, iters, step):
    """Centre and radius of each disc from its free edge: a circle fitted to where rays cast from the
    centre cross ``level`` going out (the outer edge of a filled disc or of a bright rim).

    A ray that meets no such crossing between 0.6 and 1.35 radii (it runs into a touching or
    overlapping neighbour, whose signal stays above the level) is left out, and so are crossings more
    than 1.5 px from the fitted circle (a ray grazing the wedge between two neighbours); the fit is
    Kasa's algebraic circle, repeated ``iters`` times from the new centre.

    Returns (n, 2) centres (x, y), (n,) radii, (n,) the number of edge points of the last fit (0: no
    fit, the start is returned), (n,) masses (the signal summed over the disc) and (n,) the RMS
    distance of the edge points from the fitted circle (px; how round the bead is).
    """
    n = x.size
    mass = np.zeros(n)
    resid = np.full(n, np.inf)
    out = np.empty((n, 2))
    rad = np.empty(n)
    used = np.zeros(n, np.int64)
    px = np.empty(n_rays)
    py = np.empty(n_rays)
    ok = np.zeros(n_rays, np.bool_)
    cosr = np.empty(n_rays)
    sinr = np.empty(n_rays)
    for k in range(n_rays):
        a = 2.0 * math.pi * k / n_rays
        cosr[k] = math.cos(a)
        sinr[k] = math.sin(a)
    s = np.zeros((3, 3))
    b = np.zeros(3)
    for i in range(n):
        xc, yc, rc = x[i], y[i], radius[i]
        for _ in range(iters):
            m = 0
            for k in range(n_rays):
                ok[k] = False
                t = 0.6 * rc
                prev = _bilinear(sig, xc + t * cosr[k], yc + t * sinr[k])
                above = prev > level
                while t < 1.35 * rc:
                    t2 = t + step
                    v = _bilinear(sig, xc + t2 * cosr[k], yc + t2 * sinr[k])
                    if v == -np.inf:
                        break
                    if v > level:
                        above = True
                    elif above and prev > level:
                        f = (prev - level) / (prev - v)
                        tc = t + f * step
                        px[k] = xc + tc * cosr[k]
                        py[k] = yc + tc * sinr[k]
                        ok[k] = True
                        m += 1
                        break
                    prev = v
                    t = t2
            if m < 6:
                break
            for rnd in range(2):
                # Kasa fit: x^2 + y^2 + D x + E y + F = 0 (coordinates about the current centre)
                s[:, :] = 0.0
                b[:] = 0.0
                cnt = 0
                for k in range(n_rays):
                    if not ok[k]:
                        continue
                    u = px[k] - xc
                    w = py[k] - yc
                    z = -(u * u + w * w)
                    s[0, 0] += u * u
                    s[0, 1] += u * w
                    s[0, 2] += u
                    s[1, 1] += w * w
                    s[1, 2] += w
                    s[2, 2] += 1.0
                    b[0] += z * u
                    b[1] += z * w
                    b[2] += z
                    cnt += 1
                if cnt < 6:
                    break
                d0, d1, d2 = _solve3(s[0, 0], s[0, 1], s[0, 2], s[1, 1], s[1, 2], s[2, 2], b[0], b[1], b[2])
                cx = -0.5 * d0
                cy = -0.5 * d1
                rr = cx * cx + cy * cy - d2
                if rr <= 0:
                    cnt = 0
                    break
                rr = math.sqrt(rr)
                if rnd == 0:
                    for k in range(n_rays):
                        if ok[k] and abs(math.hypot(px[k] - xc - cx, py[k] - yc - cy) - rr) > 1.5:
                            ok[k] = False
            if cnt < 6:
                break
            xc += cx
            yc += cy
            rc = rr
            used[i] = cnt
            e2 = 0.0
            for k in range(n_rays):
                if ok[k]:
                    e2 += (math.hypot(px[k] - xc, py[k] - yc) - rc) ** 2
            resid[i] = math.sqrt(e2 / cnt)
        out[i, 0] = xc
        out[i, 1] = yc
        rad[i] = rc
        mass[i] = _disc_sum(sig, xc, yc, rc)
    return out, rad, used, mass, resid
