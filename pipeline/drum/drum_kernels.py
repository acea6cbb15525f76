"""The drum stage's compiled kernels (:mod:`pipeline.drum.interfaces`): the bicubic turn of a uint8 frame
and the one-pass flags of a comparison.

numba functions, compiled on first use and kept in numba's on-disk cache, releasing the GIL
while they run (the decoding threads go on meanwhile).
"""
from __future__ import annotations

import math

import numba
import numpy as np

CUBIC_A = -0.75  # the Keys cubic's parameter, as cv2.INTER_CUBIC's
TURN_DRIFT_PX = 1.0 / 64.0  # :func:`turn_cubic_u8`'s largest sample position error (cv2 quantises to 1/32 px)


@numba.njit(inline="always")
def _cubic_weights(t):
    """The four Keys cubic weights (a = CUBIC_A) of the taps at -1, 0, 1, 2 for a sample at 0 <= t < 1."""
    a = CUBIC_A
    s = 1.0 - t
    w1 = ((a + 2.0) * t - (a + 3.0)) * t * t + 1.0
    w2 = ((a + 2.0) * s - (a + 3.0)) * s * s + 1.0
    t1 = t + 1.0
    w0 = ((a * t1 - 5.0 * a) * t1 + 8.0 * a) * t1 - 4.0 * a
    return np.float32(w0), np.float32(w1), np.float32(w2), np.float32(1.0 - w0 - w1 - w2)


@numba.njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _row_taps(row, out, xs, xe, off, w0, w1, w2, w3):
    """out[x] = sum_i w_i row[x + off - 1 + i] for xs <= x < xe, every tap inside the row (slices:
    numba vectorises the loop only without negative-index checks)."""
    r = row[xs + off - 1:xe + off + 2]
    o = out[xs:xe]
    for x in range(xe - xs):
        o[x] = w0 * np.float32(r[x]) + w1 * np.float32(r[x + 1]) + w2 * np.float32(r[x + 2]) + w3 * np.float32(r[x + 3])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _row_taps_clamped(row, out, xs, xe, off, w0, w1, w2, w3):
    """:func:`_row_taps` with the taps clamped to the row (the border replicated)."""
    n = row.size - 1
    for x in range(xs, xe):
        i = x + off
        out[x] = (w0 * np.float32(row[min(max(i - 1, 0), n)]) + w1 * np.float32(row[min(max(i, 0), n)])
                  + w2 * np.float32(row[min(max(i + 1, 0), n)]) + w3 * np.float32(row[min(max(i + 2, 0), n)]))


@numba.njit(cache=True, nogil=True, fastmath=True, error_model="numpy")
def _column_taps(t, k, ew, out, ys, ye, xs, xe):
    """out[y, x] = sum_i ew[i, x] t[k + y + i, x] for ys <= y < ye, xs <= x < xe, rounded and saturated
    to uint8.  (Whole C-ordered arrays and row slices of them: the slices are contiguous, so the loop
    vectorises; slices of a 2-D sub-block are strided and do not.)"""
    e0, e1, e2, e3 = ew[0, xs:xe], ew[1, xs:xe], ew[2, xs:xe], ew[3, xs:xe]
    for y in range(ys, ye):
        a0, a1, a2, a3 = t[k + y, xs:xe], t[k + y + 1, xs:xe], t[k + y + 2, xs:xe], t[k + y + 3, xs:xe]
        o = out[y, xs:xe]
        for x in range(xe - xs):
            val = e0[x] * a0[x] + e1[x] * a1[x] + e2[x] * a2[x] + e3[x] * a3[x]
            o[x] = np.uint8(min(max(val + np.float32(0.5), np.float32(0.0)), np.float32(255.0)))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def turn_cubic_u8(src, M, width, height):
    """uint8 ``src`` moved by the affine map M (2x3, source to output) onto (height, width): bicubic.

    Scheme: output pixel (x, y) samples src at (u, v) = M^-1 (x, y) with the Keys cubic (a = -0.75,
    third order; cv2.INTER_CUBIC's kernel), the border replicated.  The 2-D kernel is applied as
    two 1-D passes (Catmull-Smith): along each source row j at the column where the output column
    x meets that row, then down each output column at v.  (Along the tilted output column rather
    than at one u for all four rows: the same order, exact for the map.)  For a near-rigid map the
    sample step along a row is constant and ~1 px, so runs of pixels share their weights and the
    taps are contiguous (vectorised loops): the weights are taken at the middle of runs short
    enough that no sample moves by more than TURN_DRIFT_PX.  Needs |M[0, 1]| < M[1, 1] (turns of
    less than 45 deg).
    """
    rows_n, cols_n = src.shape
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]  # the inverse map, (u, v) = (a x + b y + c, d x + e y + f)
    a, b, d, e = M[1, 1] / det, -M[0, 1] / det, -M[1, 0] / det, M[0, 0] / det
    c = -(a * M[0, 2] + b * M[1, 2])
    f = -(d * M[0, 2] + e * M[1, 2])
    xl, yl = width - 1, height - 1
    lo = min(f, d * xl + f, e * yl + f, d * xl + e * yl + f)
    hi = max(f, d * xl + f, e * yl + f, d * xl + e * yl + f)
    j0 = int(math.floor(lo)) - 2  # the source rows the output needs, with the taps and a margin
    tmp = np.empty((int(math.floor(hi)) + 4 - j0, width), np.float32)
    # pass 1: on source row j, output column x meets it at u = du x + b (j - f) / e + c
    du = a - b * d / e
    seg = width if abs(du - 1.0) * width < TURN_DRIFT_PX else max(1, int(TURN_DRIFT_PX / abs(du - 1.0)))
    for jj in range(tmp.shape[0]):
        j = j0 + jj
        row = src[min(max(j, 0), rows_n - 1)]
        u0 = b * (j - f) / e + c
        for xs in range(0, width, seg):
            xe = min(xs + seg, width)
            xm = (xs + xe - 1) // 2
            um = u0 + du * xm
            fu = math.floor(um)
            w0, w1, w2, w3 = _cubic_weights(um - fu)
            off = int(fu) - xm  # tap 0 of pixel x is column x + off
            i0 = min(max(xs, 1 - off), xe)  # [i0, i1): all four taps inside the row
            i1 = max(min(xe, cols_n - 2 - off), i0)
            _row_taps_clamped(row, tmp[jj], xs, i0, off, w0, w1, w2, w3)
            _row_taps(row, tmp[jj], i0, i1, off, w0, w1, w2, w3)
            _row_taps_clamped(row, tmp[jj], i1, xe, off, w0, w1, w2, w3)
    # pass 2: down output column x at v = d x + e y + f, e ~ 1: blocks of rows share the weights
    out = np.empty((height, width), np.uint8)
    ew = np.empty((4, width), np.float32)
    kk = np.empty(width, np.int64)
    starts = np.empty(width + 1, np.int64)
    blk = height if abs(e - 1.0) * height < TURN_DRIFT_PX else max(1, int(TURN_DRIFT_PX / abs(e - 1.0)))
    for ys in range(0, height, blk):
        ye = min(ys + blk, height)
        ym = (ys + ye - 1) // 2
        n_runs = 0
        for x in range(width):
            v = d * x + e * ym + f
            fv = math.floor(v)
            ew[0, x], ew[1, x], ew[2, x], ew[3, x] = _cubic_weights(v - fv)
            kk[x] = int(fv) - 1 - j0 - ym  # tmp row of tap 0 at output row y: kk[x] + y
            if x == 0 or kk[x] != kk[x - 1]:  # runs of columns with the same tap rows
                starts[n_runs] = x
                n_runs += 1
        starts[n_runs] = width
        for r in range(n_runs):
            xs, xe = starts[r], starts[r + 1]
            _column_taps(tmp, kk[xs], ew, out, ys, ye, xs, xe)
    return out


@numba.njit(cache=True, nogil=True, error_model="numpy")
def flag_below(table):
    """lowest[v] = v - table[v] (int32, 256): for uint8 a, b and a threshold table >= 0,
    a - b > table[max(a, b)] exactly when b < lowest[a] (a <= b is never flagged), one look-up
    instead of a max and a look-up."""
    lowest = np.empty(256, np.int32)
    for v in range(256):
        lowest[v] = v - np.int32(table[v])
    return lowest


@numba.njit(cache=True, nogil=True, error_model="numpy")
def or_changed_either_u8(prev_w, cur_b, cur, prev, x0, y0, lowest, flags):
    """OR into ``flags`` (uint8, the frames' shape) at column x0, row y0 the flags of
    :func:`pipeline.drum.interfaces.changed_either_u8`, given ``lowest`` = :func:`flag_below` (table)."""
    rows_n, cols_n = prev_w.shape
    for y in range(rows_n):
        # 1-D row slices and a branch-free | (not ``or``): the loop vectorises
        c, p, pw, cb = cur[y0 + y, x0:x0 + cols_n], prev[y0 + y, x0:x0 + cols_n], prev_w[y], cur_b[y]
        o = flags[y0 + y, x0:x0 + cols_n]
        for x in range(cols_n):
            o[x] |= np.uint8(np.int32(pw[x]) < lowest[c[x]]) | np.uint8(np.int32(cb[x]) < lowest[p[x]])


@numba.njit(cache=True, nogil=True, error_model="numpy")
def flag_turned_u8(prev, cur, boxes, mats, table, flags):
    """:func:`compare_pieces` compiled: for each box (y0, y1, x0, x1) of ``boxes`` (n, 4), frame i - k
    (``prev``) turned by mats[b, 0] and frame i (``cur``) by mats[b, 1] (2x3 maps shifted to the
    box), flagged as :func:`changed_either_u8` and OR-ed into ``flags``."""
    lowest = flag_below(table)
    for n in range(boxes.shape[0]):
        y0, y1, x0, x1 = boxes[n, 0], boxes[n, 1], boxes[n, 2], boxes[n, 3]
        prev_w = turn_cubic_u8(prev, mats[n, 0], x1 - x0, y1 - y0)
        cur_b = turn_cubic_u8(cur, mats[n, 1], x1 - x0, y1 - y0)
        or_changed_either_u8(prev_w, cur_b, cur, prev, x0, y0, lowest, flags)
