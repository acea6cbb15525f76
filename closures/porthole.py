"""The porthole correction (appendix A): how many beads the glass hides.

Through the glass one sees only the beads whose centre is not hidden behind a bead nearer the glass,
so a volume fraction counted from the visible beads, ``rho_view``, underestimates the real one.  The
paper simulates confined random packings of beads of diameter ``d`` between plates ``e`` apart and
finds ``rho_real = 1.61 rho_view`` for d = 3 mm, e = 7 mm.  The ratio ``k = rho_real / rho_view``
tends to 1 in dilute packings (nothing to hide behind), so this module measures the whole curve
k(rho) and lets the slice stage apply it layer by layer (:func:`k_of_rho_view`).

Frame: ``x`` along the glass (periodic, period ``width_mm``), ``y`` across the gap (the glass is the
plate ``y = 0``, the back plate ``y = gap``; centres lie in ``[d/2, gap - d/2]``), ``z`` up (floor at
``z = 0``).  All lengths in mm.

The packing (:func:`simulate_packing`) is a sequential gravitational deposition with rolling
(Visscher & Bolsterli 1972, confined between two walls): each bead is released above the pile at a
uniformly random ``(x, y)`` and moves quasi-statically down the steepest admissible path: free fall,
rolling on one bead (a great circle), rolling on two supports (the circle that keeps both contacts;
a support is a bead or a wall) until it is stable: on the floor, on three supports whose normals hold
gravity with non-negative (frictionless) contact forces, or at the bottom of a two-support circle.
Every leg of the path is a straight line or a circle, so each event (a new contact, a contact force
that vanishes, the bottom of the circle) is found in closed form, as the first root of
``A cos(psi) + B sin(psi) + C = 0``: the packing is exactly non-overlapping (to round-off), not a
time-stepped approximation.  Beads never move once at rest, as in the paper's "altitudes are then
minimized" one bead at a time.

Lower fractions come from the dense packing by random removal (exact geometry: same d and e) or by
the paper's contraction of beads and cell about fixed centres (the bead diameter becomes ``s d``
and the cell's walls follow the beads that touch them, so the gap becomes ``e - (1 - s) d``:
the confinement ratio gap/d grows as ``s`` falls, an approximation the removal method avoids).
"""
from __future__ import annotations

import functools
import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from scipy.optimize import brentq
from scipy.spatial import cKDTree
from scipy.stats import t as student_t

from closures.exceptions import ClosureError

log = logging.getLogger("drumflow")

PAPER_K = 1.61
"""The paper's porthole factor for d = 3 mm, e = 7 mm (appendix A)."""

DEFAULT_RHO = tuple(np.round(np.arange(0.10, 0.571, 0.02), 2))
"""Real volume fractions at which :func:`porthole_curve` measures k (those the dense packing allows)."""

METHODS = ("removal", "contraction")

_INF = np.inf
_TWO_PI = 2.0 * math.pi
# contact kinds
_SPHERE, _WALL_LO, _WALL_HI = 0, 1, 2
# motions
_REST, _FALL, _ROLL1, _ROLL2 = 0, 1, 2, 3
_MAX_CONTACTS = 12
_MAX_EVENTS = 2000  # legs of one bead's path before it is declared stuck (never reached in practice)


# --------------------------------------------------------------------------------------------------
# Deposition kernel (numba).  Beads live in a cell list over (x, z): cells of side cs >= d, so every
# bead within distance R of a point lies within ceil(R / cs) cells of it; the gap direction y is not
# binned (it is narrow).
# --------------------------------------------------------------------------------------------------

@njit(cache=True)
def _first_root(A, B, C, lo, hi):
    """Smallest psi in (lo, hi] where f = A cos psi + B sin psi + C crosses zero going negative."""
    M = math.hypot(A, B)
    if M <= 1e-300:
        return _INF
    x = -C / M
    if x >= 1.0 or x <= -1.0:
        return _INF
    psi = math.atan2(B, A) + math.acos(x)  # f' = -M sin(psi - phi) < 0 on this root
    psi -= _TWO_PI * math.floor((psi - lo) / _TWO_PI)
    if psi <= lo:
        psi += _TWO_PI
    return psi if psi <= hi else _INF


@njit(cache=True)
def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


@njit(cache=True)
def _cross(a, b):
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


@njit(cache=True)
def _min_image(dx, width):
    return dx - width * math.floor(dx / width + 0.5)


@njit(cache=True)
def _gather(px, pz, X, Y, Z, head, nxt, nx, nz, cs, width, reach, bx, by, bz):
    """Copy the beads within ``reach`` cells of (px, pz) into bx, by, bz (x as the nearest image)."""
    ix0 = int(px / cs) % nx
    iz0 = min(int(pz / cs), nz - 1)
    m = 0
    for dix in range(-reach, reach + 1):
        ix = (ix0 + dix) % nx
        for iz in range(max(iz0 - reach, 0), min(iz0 + reach, nz - 1) + 1):
            k = head[ix, iz]
            while k >= 0:
                if m < bx.shape[0]:
                    bx[m] = px + _min_image(X[k] - px, width)
                    by[m] = Y[k]
                    bz[m] = Z[k]
                m += 1
                k = nxt[k]
    return m


@njit(cache=True)
def _fall_height(px, py, pz, X, Y, Z, head, nxt, nx, nz, cs, width, d, r):
    """Centre height where a bead falling straight down from (px, py, pz) first touches something."""
    best = r  # the floor
    ix0 = int(px / cs) % nx
    iz_top = min(int(pz / cs) + 1, nz - 1)
    d2 = d * d
    for iz in range(iz_top, -1, -1):
        if (iz + 1) * cs + d <= best:
            break  # no bead in this row or below can be touched higher than best
        for dix in range(-1, 2):
            k = head[(ix0 + dix) % nx, iz]
            while k >= 0:
                dx = _min_image(X[k] - px, width)
                dy = Y[k] - py
                h2 = dx * dx + dy * dy
                if h2 < d2:
                    zc = Z[k] + math.sqrt(d2 - h2)
                    if zc < pz - 1e-12 * d and zc > best:
                        best = zc
                k = nxt[k]
    return best


@njit(cache=True)
def _pair_lambda(ni, nj):
    """Contact forces (lambda_i, lambda_j) holding -g in span(ni, nj); NaN if parallel."""
    c = ni[0] * nj[0] + ni[1] * nj[1] + ni[2] * nj[2]
    den = 1.0 - c * c
    if den < 1e-12:
        return np.nan, np.nan, c
    return (ni[2] - c * nj[2]) / den, (nj[2] - c * ni[2]) / den, c


@njit(cache=True)
def _choose_motion(nc, normals, t):
    """Pick the active contact set: the projection of gravity onto the cone of admissible motions.

    Enumerates supports of 3, 2, 1, 0 contacts; a set is valid when its contact forces are positive
    and the motion it leaves (gravity projected on its tangent space, written into ``t``) does not
    push into any other contact.  Returns (motion, i, j) with motion in REST, FALL, ROLL1, ROLL2.
    """
    eps_l = 1e-10
    eps_t = 1e-10
    # three supports: rest if gravity lies in the cone of their normals
    for a in range(nc):
        for b in range(a + 1, nc):
            for c in range(b + 1, nc):
                na, nb, ncc = normals[a], normals[b], normals[c]
                bxc = _cross(nb, ncc)
                det = na[0] * bxc[0] + na[1] * bxc[1] + na[2] * bxc[2]
                if abs(det) < 1e-12:
                    continue
                la = bxc[2] / det
                lb = _cross(ncc, na)[2] / det
                lc = _cross(na, nb)[2] / det
                if la >= -eps_l and lb >= -eps_l and lc >= -eps_l:
                    return _REST, a, b
    # two supports: roll along the circle keeping both
    for a in range(nc):
        for b in range(a + 1, nc):
            la, lb, _ = _pair_lambda(normals[a], normals[b])
            if not (la > eps_l and lb > eps_l):
                continue
            tv = _cross(normals[a], normals[b])
            nrm = math.sqrt(tv[0] ** 2 + tv[1] ** 2 + tv[2] ** 2)
            tv /= nrm
            if tv[2] > 0:
                tv = -tv
            if -tv[2] < 1e-9:
                return _REST, a, b  # bottom of the circle
            ok = True
            for k in range(nc):
                if k != a and k != b and tv[0] * normals[k][0] + tv[1] * normals[k][1] + tv[2] * normals[k][2] < -eps_t:
                    ok = False
            if ok:
                t[:] = tv
                return _ROLL2, a, b
    # one support (a bead; a wall alone never holds gravity): roll down its great circle
    for a in range(nc):
        n = normals[a]
        if not n[2] > eps_l:
            continue
        tv = np.array([n[2] * n[0], n[2] * n[1], n[2] * n[2] - 1.0])
        nrm = math.sqrt(tv[0] ** 2 + tv[1] ** 2 + tv[2] ** 2)
        if nrm < 1e-12:
            return _REST, a, a  # balanced on top (measure zero)
        tv /= nrm
        ok = True
        for k in range(nc):
            if k != a and tv[0] * normals[k][0] + tv[1] * normals[k][1] + tv[2] * normals[k][2] < -eps_t:
                ok = False
        if ok:
            t[:] = tv
            return _ROLL1, a, a
    # no support: fall
    for k in range(nc):
        if -normals[k][2] < -eps_t:
            return -1, 0, 0  # nothing valid (numerically degenerate): caller stops the bead
    t[0] = 0.0
    t[1] = 0.0
    t[2] = -1.0
    return _FALL, 0, 0


@njit(cache=True)
def _settle(px, py, pz, X, Y, Z, head, nxt, nx, nz, cs, width, gap, d, bx, by, bz):
    """Move a released bead down its quasi-static path until it rests; return (x, y, z, stuck)."""
    r = 0.5 * d
    tol = 1e-9 * d
    y_lo, y_hi = r, gap - r
    reach = 3  # a leg moves the bead at most 2d, so new contacts lie within 3d of its start
    kind = np.empty(_MAX_CONTACTS, np.int64)
    idx = np.empty(_MAX_CONTACTS, np.int64)
    cen = np.empty((_MAX_CONTACTS, 3))
    dist = np.empty(_MAX_CONTACTS)
    normals = np.empty((_MAX_CONTACTS, 3))
    t = np.empty(3)
    p = np.array([px, py, pz])
    for _ in range(_MAX_EVENTS):
        if p[2] - r <= tol:
            p[2] = max(p[2], r)
            return p[0], p[1], p[2], False
        m = _gather(p[0], p[2], X, Y, Z, head, nxt, nx, nz, cs, width, reach, bx, by, bz)
        m = min(m, bx.shape[0])
        nc = 0
        for k in range(m):
            dv0, dv1, dv2 = p[0] - bx[k], p[1] - by[k], p[2] - bz[k]
            dk = math.sqrt(dv0 * dv0 + dv1 * dv1 + dv2 * dv2)
            if dk <= d + tol and nc < _MAX_CONTACTS:
                kind[nc] = _SPHERE
                idx[nc] = k
                cen[nc, 0], cen[nc, 1], cen[nc, 2] = bx[k], by[k], bz[k]
                dist[nc] = dk
                normals[nc, 0], normals[nc, 1], normals[nc, 2] = dv0 / dk, dv1 / dk, dv2 / dk
                nc += 1
        for w in range(2):
            touching = (p[1] - y_lo <= tol) if w == 0 else (y_hi - p[1] <= tol)
            if touching and nc < _MAX_CONTACTS:
                kind[nc] = _WALL_LO if w == 0 else _WALL_HI
                idx[nc] = -1 - w
                normals[nc, 0], normals[nc, 1], normals[nc, 2] = 0.0, 1.0 if w == 0 else -1.0, 0.0
                nc += 1
        motion, a, b = _choose_motion(nc, normals, t)
        if motion == _REST:
            return p[0], p[1], p[2], False
        if motion < 0:
            return p[0], p[1], p[2], True
        if motion == _FALL:
            p[2] = _fall_height(p[0], p[1], p[2], X, Y, Z, head, nxt, nx, nz, cs, width, d, r)
            continue

        # --- a circular leg: centre Q, radius rho, p(psi) = Q + rho (cos psi e1 + sin psi e2)
        if motion == _ROLL1:
            Q = cen[a].copy()
        elif kind[a] == _SPHERE and kind[b] == _SPHERE:
            axis = cen[b] - cen[a]
            axis /= math.sqrt(axis[0] ** 2 + axis[1] ** 2 + axis[2] ** 2)
            Q = cen[a] + _dot(p - cen[a], axis) * axis
        else:  # a bead and a wall: the circle lies in the plane y = p_y
            s = a if kind[a] == _SPHERE else b
            Q = np.array([cen[s, 0], p[1], cen[s, 2]])
        e1 = p - Q
        rho = math.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
        e1 /= rho
        e2 = t - _dot(t, e1) * e1
        e2 /= math.sqrt(e2[0] ** 2 + e2[1] ** 2 + e2[2] ** 2)

        # bottom of the circle: z(psi) = Qz + rho (e1z cos + e2z sin) is least at atan2 + pi
        best = math.atan2(e2[2], e1[2]) + math.pi
        best -= _TWO_PI * math.floor(best / _TWO_PI)
        if best <= 0.0:
            best += _TWO_PI
        active_a = idx[a] if kind[a] == _SPHERE else -100
        active_b = idx[b] if (motion == _ROLL2 and kind[b] == _SPHERE) else -100
        # new bead contacts: |p(psi) - c|^2 - d^2 going negative
        for k in range(m):
            if k == active_a or k == active_b:
                continue
            lo = 0.0
            for q in range(nc):
                if kind[q] == _SPHERE and idx[q] == k:
                    lo = 1e-7  # touching now and moving away: ignore the root at psi = 0
            a0, a1, a2 = Q[0] - bx[k], Q[1] - by[k], Q[2] - bz[k]
            A = 2.0 * rho * (a0 * e1[0] + a1 * e1[1] + a2 * e1[2])
            B = 2.0 * rho * (a0 * e2[0] + a1 * e2[1] + a2 * e2[2])
            C = a0 * a0 + a1 * a1 + a2 * a2 + rho * rho - d * d
            psi = _first_root(A, B, C, lo, best)
            if psi < best:
                best = psi
        # the walls (a wall being rolled on stays touched)
        for w in range(2):
            active = (motion == _ROLL2) and (kind[a] == _WALL_LO + w or kind[b] == _WALL_LO + w)
            if active:
                continue
            touching = (p[1] - y_lo <= tol) if w == 0 else (y_hi - p[1] <= tol)
            lo = 1e-7 if touching else 0.0
            sgn = 1.0 if w == 0 else -1.0
            C = (Q[1] - y_lo) if w == 0 else (y_hi - Q[1])
            psi = _first_root(sgn * rho * e1[1], sgn * rho * e2[1], C, lo, best)
            if psi < best:
                best = psi
        # the floor
        psi = _first_root(rho * e1[2], rho * e2[2], Q[2] - r, 0.0, best)
        if psi < best:
            best = psi
        # a support lets go where its contact force vanishes; the force is linear in z:
        # one bead: lambda ~ (z - c_z); two supports: lambda_i ~ g_i - c g_j, g = (z - c_z)/dist
        if motion == _ROLL1:
            alphas = (1.0, 0.0)
            betas = (-cen[a, 2], 0.0)
            n_detach = 1
        else:
            cij = _dot(normals[a], normals[b])
            ga = 1.0 / dist[a] if kind[a] == _SPHERE else 0.0
            gb = 1.0 / dist[b] if kind[b] == _SPHERE else 0.0
            za = cen[a, 2] if kind[a] == _SPHERE else 0.0
            zb = cen[b, 2] if kind[b] == _SPHERE else 0.0
            alphas = (ga - cij * gb, gb - cij * ga)
            betas = (-za * ga + cij * zb * gb, -zb * gb + cij * za * ga)
            n_detach = 2
        for q in range(n_detach):
            al, be = alphas[q], betas[q]
            psi = _first_root(al * rho * e1[2], al * rho * e2[2], al * Q[2] + be, 0.0, best)
            if psi < best:
                best = psi
        p = Q + rho * (math.cos(best) * e1 + math.sin(best) * e2)
        p[0] -= width * math.floor(p[0] / width)
        p[1] = min(max(p[1], y_lo), y_hi)
    return p[0], p[1], p[2], True


@njit(cache=True)
def _deposit(d, gap, width, height, seed, cs, nx, nz, capacity, buf):
    """Drop beads until every column of the pile reaches ``height``.

    Returns (status, X, Y, Z, n, n_stuck); status 0 ok, 1 out of capacity, 2 out of grid rows.
    """
    np.random.seed(seed)
    r = 0.5 * d
    X = np.empty(capacity)
    Y = np.empty(capacity)
    Z = np.empty(capacity)
    head = -np.ones((nx, nz), np.int64)
    nxt = -np.ones(capacity, np.int64)
    colmax = np.zeros(nx)
    bx = np.empty(buf)
    by = np.empty(buf)
    bz = np.empty(buf)
    top = r
    n = 0
    stuck = 0
    while colmax.min() < height:
        if n >= capacity:
            return 1, X, Y, Z, n, stuck
        x0 = np.random.random() * width
        y0 = r + np.random.random() * (gap - d)
        x, y, z, s = _settle(x0, y0, top + d, X, Y, Z, head, nxt, nx, nz, cs, width, gap, d, bx, by, bz)
        stuck += s
        ix = min(int(x / cs), nx - 1)
        iz = int(z / cs)
        if iz >= nz - 1:
            return 2, X, Y, Z, n, stuck
        X[n], Y[n], Z[n] = x, y, z
        nxt[n] = head[ix, iz]
        head[ix, iz] = n
        colmax[ix] = max(colmax[ix], z)
        top = max(top, z)
        n += 1
    return 0, X, Y, Z, n, stuck


# --------------------------------------------------------------------------------------------------
# Public API
# --------------------------------------------------------------------------------------------------

def bead_volume_mm3(d_mm: float) -> float:
    """Volume of one bead, pi d^3 / 6 (mm^3)."""
    return math.pi * d_mm ** 3 / 6.0


def _check_cell(d_mm: float, gap_mm: float) -> None:
    if not (np.isfinite(d_mm) and d_mm > 0):
        raise ClosureError(f"bead diameter must be > 0 mm, got {d_mm}")
    if not (np.isfinite(gap_mm) and gap_mm >= d_mm):
        raise ClosureError(f"gap ({gap_mm} mm) must be at least the bead diameter ({d_mm} mm)")
    if gap_mm > 20 * d_mm:
        raise ClosureError(f"gap ({gap_mm} mm) is more than 20 bead diameters: not a confined packing")


def simulate_packing(d_mm: float, gap_mm: float, width_mm: float, height_mm: float,
                     seed: int = 0) -> np.ndarray:
    """Build a confined random packing by sequential deposition with rolling.

    Parameters
    ----------
    d_mm : float
        Bead diameter d (mm).
    gap_mm : float
        Distance between the plates, e >= d (mm).
    width_mm : float
        Period of the cell along the glass, >= 8 d (mm); the packing is periodic in x.
    height_mm : float
        Beads are dropped until every column (one cell, about d wide) holds a bead centre at or
        above this height (mm); the pile is full up to ``height_mm`` and rough above it.
    seed : int
        Seed of the release positions.

    Returns
    -------
    np.ndarray, shape (n, 3)
        Bead centres (x, y, z) in mm, in deposition order (each bead rests on earlier ones, the
        walls or the floor): x in [0, width), y in [d/2, gap - d/2], z >= d/2.
    """
    _check_cell(d_mm, gap_mm)
    if not width_mm >= 8 * d_mm:
        raise ClosureError(f"packing width ({width_mm} mm) must be at least 8 bead diameters")
    if not height_mm >= d_mm:
        raise ClosureError(f"packing height ({height_mm} mm) must be at least one bead diameter")
    nx = int(width_mm // d_mm)
    cs = width_mm / nx
    per_cell = cs * cs * gap_mm / bead_volume_mm3(d_mm)  # beads per (x, z) cell at rho = 1
    buf = int(49 * (per_cell + 2)) + 64
    rows = int((height_mm + 20 * d_mm) / cs) + 4
    for _attempt in range(6):
        capacity = int(0.75 * width_mm * rows * cs * gap_mm / bead_volume_mm3(d_mm)) + 64
        status, X, Y, Z, n, stuck = _deposit(float(d_mm), float(gap_mm), float(width_mm), float(height_mm),
                                             int(seed), cs, nx, rows, capacity, buf)
        if status == 0:
            break
        rows *= 2  # a rough surface overtopped the grid: make room and redo (same seed, same result)
    else:
        raise RuntimeError("packing simulation did not fit its grid; this is a bug")
    if stuck:
        log.warning("porthole packing: %d of %d beads stopped on a degenerate contact", stuck, n)
    return np.column_stack([X[:n], Y[:n], Z[:n]])


def packing_fraction(centres: np.ndarray, d_mm: float, gap_mm: float, width_mm: float,
                     z_lo_mm: float, z_hi_mm: float) -> float:
    """Volume fraction in the slab z_lo <= z < z_hi of a periodic cell, counting bead centres.

    Counting centres is unbiased for a slab inside a homogeneous packing (beads cut by one face are
    compensated by those cut by the other).
    """
    z = np.asarray(centres)[:, 2]
    n = np.count_nonzero((z >= z_lo_mm) & (z < z_hi_mm))
    return n * bead_volume_mm3(d_mm) / (width_mm * gap_mm * (z_hi_mm - z_lo_mm))


def thin_packing(centres: np.ndarray, keep_fraction: float, seed: int = 0) -> np.ndarray:
    """Remove beads at random, keeping each with probability ``keep_fraction`` (0 < f <= 1)."""
    if not 0 < keep_fraction <= 1:
        raise ValueError(f"keep_fraction must be in (0, 1], got {keep_fraction}")
    keep = np.random.default_rng(seed).random(len(centres)) < keep_fraction
    return np.asarray(centres)[keep]


def contract_packing(centres: np.ndarray, d_mm: float, gap_mm: float,
                     scale: float) -> tuple[np.ndarray, float, float]:
    """Shrink beads and cell about fixed centres (the paper's contraction).

    The diameter becomes ``scale * d``; the plates move in by ``(1 - scale) d / 2`` each, so beads
    that touched a plate still do.  The centres are returned in the new cell's frame (glass at y = 0).

    Returns
    -------
    centres : np.ndarray, shape (n, 3)
        Same centres, y shifted by ``-(1 - scale) d / 2`` (mm).
    d_mm, gap_mm : float
        The contracted bead diameter ``scale d`` and gap ``e - (1 - scale) d`` (mm).
    """
    if not 0 < scale <= 1:
        raise ValueError(f"scale must be in (0, 1], got {scale}")
    shift = 0.5 * (1 - scale) * d_mm
    out = np.array(centres, dtype=float, copy=True)
    out[:, 1] -= shift
    return out, scale * d_mm, gap_mm - 2 * shift


def visible(centres: np.ndarray, d_mm: float, gap_mm: float,
            period_x_mm: float | None = None) -> np.ndarray:
    """Beads seen through the glass (the plate y = 0).

    A bead is hidden when the projection of its centre on the glass falls strictly inside the
    projected disc (radius d/2) of a bead nearer the glass (strictly smaller y).

    Parameters
    ----------
    centres : array, shape (n, 3)
        Bead centres (x, y, z) in mm, y in [d/2, gap - d/2].
    d_mm, gap_mm : float
        Bead diameter and gap (mm).
    period_x_mm : float, optional
        The cell's period along x, if it is periodic (x in [0, period)).

    Returns
    -------
    np.ndarray of bool, shape (n,)
        True where the bead's centre is visible.
    """
    c = np.asarray(centres, dtype=float)
    if c.ndim != 2 or c.shape[1] != 3:
        raise ClosureError(f"centres must have shape (n, 3), got {c.shape}")
    _check_cell(d_mm, gap_mm)
    n = len(c)
    if n == 0:
        return np.zeros(0, dtype=bool)
    tol = 1e-9 * d_mm
    if c[:, 1].min() < d_mm / 2 - tol or c[:, 1].max() > gap_mm - d_mm / 2 + tol:
        raise ClosureError(f"bead centres must have y in [d/2, gap - d/2] = [{d_mm / 2}, {gap_mm - d_mm / 2}] mm")
    r = d_mm / 2
    x, y, z = c[:, 0], c[:, 1], c[:, 2] - c[:, 2].min()
    if period_x_mm is not None:
        if x.min() < 0 or x.max() >= period_x_mm:
            raise ClosureError(f"x must lie in [0, {period_x_mm}) for a periodic cell")
        tree = cKDTree(np.column_stack([x, z]), boxsize=[period_x_mm, z.max() + d_mm + 1.0])
    else:
        tree = cKDTree(np.column_stack([x, z]))
    pairs = tree.query_pairs(r, output_type="ndarray")
    hidden = np.zeros(n, dtype=bool)
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        dx = x[i] - x[j]
        if period_x_mm is not None:
            dx -= period_x_mm * np.round(dx / period_x_mm)
        inside = dx ** 2 + (z[i] - z[j]) ** 2 < r * r
        i, j = i[inside], j[inside]
        hidden[j[y[i] < y[j]]] = True
        hidden[i[y[j] < y[i]]] = True
    return ~hidden


@dataclass(frozen=True)
class PortholeCurve:
    """k(rho): real against seen volume fraction for one bead size and gap.

    Made by :func:`porthole_curve`; the arrays have one length m (the measured fractions, the
    dense packing last) and are sorted by ``rho_real``.

    Attributes
    ----------
    rho_real : np.ndarray, shape (m,)
        Real volume fraction, counting every bead centre in the bulk window (1).
    rho_view : np.ndarray, shape (m,)
        Volume fraction counted from the beads seen through the glass (1).
    k : np.ndarray, shape (m,)
        The porthole factor ``rho_real / rho_view`` (1, >= 1).
    k_ci95 : np.ndarray, shape (m,)
        95 % half-width of ``k`` (block bootstrap over x-blocks; inf if a resample saw no bead).
    method : str
        How the fractions were lowered: "removal" or "contraction".
    d_mm : float
        Bead diameter d (mm); NaN if not given.
    gap_mm : float
        Gap e between the plates (mm); NaN if not given.
    rho_dense : float
        Bulk volume fraction of the simulated (densest) packing (1); NaN if not given.

    Examples
    --------
    >>> c = porthole_curve(3.0, 7.0, rho_values=(0.45, 0.5), n_packings=1, n_boot=20,
    ...                    width_mm=30.0, height_mm=30.0)
    >>> c.k.shape, c.method
    ((2,), 'removal')
    """

    rho_real: np.ndarray
    rho_view: np.ndarray
    k: np.ndarray
    k_ci95: np.ndarray
    method: str
    d_mm: float = float("nan")
    gap_mm: float = float("nan")
    rho_dense: float = float("nan")  # the bulk fraction of the simulated (densest) packing


def _block_counts(centres: np.ndarray, seen: np.ndarray, width_mm: float, z_lo: float, z_hi: float,
                  n_blocks: int) -> tuple[np.ndarray, np.ndarray]:
    """Beads and visible beads with centres in the bulk window, per x-block."""
    inwin = (centres[:, 2] >= z_lo) & (centres[:, 2] < z_hi)
    block = np.minimum((centres[inwin, 0] / width_mm * n_blocks).astype(int), n_blocks - 1)
    n_all = np.bincount(block, minlength=n_blocks)
    n_seen = np.bincount(block, weights=seen[inwin].astype(float), minlength=n_blocks)
    return n_all.astype(float), n_seen


def _ratio_ci95(n_all: np.ndarray, n_seen: np.ndarray, rng: np.random.Generator, n_boot: int) -> float:
    """95 % half-width of sum(n_all)/sum(n_seen) by a bootstrap over blocks."""
    pick = rng.integers(0, len(n_all), size=(n_boot, len(n_all)))
    seen = n_seen[pick].sum(axis=1)
    ratios = n_all[pick].sum(axis=1) / np.where(seen > 0, seen, np.nan)
    if np.isnan(ratios).any():
        return float("inf")
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return float(0.5 * (hi - lo))


def porthole_curve(d_mm: float, gap_mm: float, rho_values=DEFAULT_RHO, seed: int = 0, *,
                   method: str = "removal", width_mm: float | None = None, height_mm: float | None = None,
                   n_packings: int = 4, n_boot: int = 1000) -> PortholeCurve:
    """Measure k = rho_real / rho_view over a range of real volume fractions.

    ``n_packings`` packings (seeds ``seed, seed + 1, ...``) of ``width_mm`` x ``height_mm``
    (defaults 50 d x 40 d) are measured in a bulk window 4 d above the floor to 2 d below the fill
    height.  Each fraction in ``rho_values`` below the packings' own bulk fraction is reached by
    ``method``; the dense packing itself is always the last point.  k and rho_view pool all beads of
    all packings; ``k_ci95`` is a bootstrap over x-blocks about 5 d wide (so that neighbouring beads,
    which hide each other, stay together).

    Parameters
    ----------
    d_mm, gap_mm : float
        Bead diameter and gap (mm).
    rho_values : sequence of float
        Target real volume fractions (those above the dense packing's are skipped).
    seed : int
        Seed of the packings, of the removal and of the bootstrap.
    method : {"removal", "contraction"}
        How the lower fractions are made (see the module docstring).

    Returns
    -------
    PortholeCurve

    Examples
    --------
    >>> c = porthole_curve(3.0, 7.0, rho_values=(0.45, 0.5), n_packings=1, n_boot=20,
    ...                    width_mm=30.0, height_mm=30.0)
    >>> bool(((c.k > 1) & (c.k < 3)).all())  # the glass shows fewer beads than there are
    True
    """
    if method not in METHODS:
        raise ClosureError(f"porthole method must be one of {', '.join(METHODS)}, got {method!r}")
    _check_cell(d_mm, gap_mm)
    width_mm = 50 * d_mm if width_mm is None else width_mm
    height_mm = 40 * d_mm if height_mm is None else height_mm
    z_lo, z_hi = 4 * d_mm, height_mm - 2 * d_mm
    if z_hi - z_lo < 2 * d_mm:
        raise ClosureError(f"packing height ({height_mm} mm) leaves no bulk window: use at least 8 d")
    n_blocks = max(1, int(width_mm // (5 * d_mm)))
    packings = [simulate_packing(d_mm, gap_mm, width_mm, height_mm, seed + i) for i in range(n_packings)]
    v_window = n_packings * width_mm * gap_mm * (z_hi - z_lo)
    n_dense = sum(np.count_nonzero((c[:, 2] >= z_lo) & (c[:, 2] < z_hi)) for c in packings)
    rho_dense = n_dense * bead_volume_mm3(d_mm) / v_window
    targets = sorted({float(v) for v in rho_values if 0 < v < rho_dense - 1e-3})
    if len(targets) < len(list(rho_values)):
        log.debug("porthole: fractions at or above the dense packing's %.3f are skipped", rho_dense)
    rng = np.random.default_rng(seed)
    rows = []
    for target in [*targets, None]:
        counts_all, counts_seen = [], []
        if target is None:
            scale, keep = 1.0, 1.0
        elif method == "removal":
            scale, keep = 1.0, target / rho_dense
        else:
            def excess(s: float) -> float:
                return rho_dense * s ** 3 * gap_mm / (gap_mm - (1 - s) * d_mm) - target
            scale, keep = brentq(excess, 1e-3, 1.0, xtol=1e-12), 1.0
        for c in packings:
            if keep < 1:
                c = thin_packing(c, keep, seed=int(rng.integers(2 ** 32)))
            cc, dd, ee = contract_packing(c, d_mm, gap_mm, scale) if scale < 1 else (c, d_mm, gap_mm)
            seen = visible(cc, dd, ee, period_x_mm=width_mm)
            na, ns = _block_counts(cc, seen, width_mm, z_lo, z_hi, n_blocks)
            counts_all.append(na)
            counts_seen.append(ns)
        n_all = np.concatenate(counts_all)
        n_seen = np.concatenate(counts_seen)
        vol = bead_volume_mm3(scale * d_mm) / (v_window * (gap_mm - (1 - scale) * d_mm) / gap_mm)
        rows.append((n_all.sum() * vol, n_seen.sum() * vol, n_all.sum() / n_seen.sum(),
                     _ratio_ci95(n_all, n_seen, rng, n_boot)))
    arr = np.array(rows)
    return PortholeCurve(rho_real=arr[:, 0], rho_view=arr[:, 1], k=arr[:, 2], k_ci95=arr[:, 3],
                         method=method, d_mm=float(d_mm), gap_mm=float(gap_mm), rho_dense=float(rho_dense))


def fit_k(curve: PortholeCurve, rho_min: float = 0.5, rho_max: float = 0.57) -> tuple[float, float]:
    """Least-squares slope of rho_real = k rho_view through the origin, over rho_min <= rho_real <= rho_max.

    The slope is the weighted mean of the points' k with weights rho_view^2.  Its 95 % half-width
    adds in quadrature (i) the points' own intervals, propagated as fully correlated (the points
    are thinned from the same packings), and (ii) when there are several points, the Student
    interval of the scatter of their k about the fit (k drifts with rho, so a line is only an
    approximation over a wide range).

    Parameters
    ----------
    curve : PortholeCurve
        The measured k(rho) curve (:func:`porthole_curve`).
    rho_min, rho_max : float
        The range of real volume fractions fitted, inclusive (1); defaults 0.5 and 0.57, the
        dense packings the paper's factor applies to.

    Returns
    -------
    k : float
        The fitted porthole factor (1).
    k_ci95 : float
        Its 95 % half-width (1).

    Raises
    ------
    ClosureError
        If no point of the curve lies in [rho_min, rho_max].

    Examples
    --------
    >>> c = porthole_curve(3.0, 7.0, rho_values=(0.45, 0.5), n_packings=1, n_boot=20,
    ...                    width_mm=30.0, height_mm=30.0)
    >>> k, ci = fit_k(c, 0.4, 0.57)
    >>> 1 < k < 3 and ci >= 0
    True
    """
    sel = (curve.rho_real >= rho_min) & (curve.rho_real <= rho_max)
    if not sel.any():
        raise ClosureError(f"no k(rho) point with {rho_min} <= rho_real <= {rho_max}: the curve covers "
                         f"{curve.rho_real.min():.3f}-{curve.rho_real.max():.3f}")
    w = curve.rho_view[sel] ** 2
    k_i, ci_i = curve.k[sel], curve.k_ci95[sel]
    k = float(np.sum(w * k_i) / w.sum())
    ci_stat = float(np.sum(w * ci_i) / w.sum())
    n = int(sel.sum())
    ci_fit = 0.0
    if n >= 2:
        se = math.sqrt(np.sum(w * (k_i - k) ** 2) / ((n - 1) * w.sum()))
        ci_fit = float(student_t.ppf(0.975, n - 1) * se)
    return k, math.hypot(ci_stat, ci_fit)


def k_of_rho_view(rho_view, curve: PortholeCurve):
    """The porthole factor k for a measured (seen) volume fraction, interpolated on the curve.

    Linear interpolation in rho_view through (0, 1) (nothing hides anything in the dilute limit) and
    the curve's points; above the densest point k stays at its value there.  NaN stays NaN.

    Parameters
    ----------
    rho_view : float or array
        Volume fraction counted from the visible beads.

    Returns
    -------
    float or np.ndarray
        k, so that rho_real = k * rho_view.

    Examples
    --------
    >>> c = porthole_curve(3.0, 7.0, rho_values=(0.45, 0.5), n_packings=1, n_boot=20,
    ...                    width_mm=30.0, height_mm=30.0)
    >>> rho_view = float(c.rho_view[0])
    >>> round(k_of_rho_view(rho_view, c) * rho_view, 6) == round(float(c.rho_real[0]), 6)
    True
    """
    rv = np.asarray(rho_view, dtype=float)
    if np.any(rv[~np.isnan(rv)] < 0):
        raise ClosureError("rho_view must be >= 0")
    xs = np.concatenate([[0.0], curve.rho_view])
    ks = np.concatenate([[1.0], curve.k])
    order = np.argsort(xs)
    xs, ks = xs[order], ks[order]
    if np.any(np.diff(xs) <= 0):
        raise ValueError("porthole curve: rho_view is not strictly increasing; cannot interpolate k")
    out = np.interp(rv, xs, ks)
    out = np.where(np.isnan(rv), np.nan, out)
    return float(out) if np.ndim(rho_view) == 0 else out


@functools.lru_cache(maxsize=8)
def curve_for(d_mm: float, gap_mm: float, seed: int = 0, method: str = "removal") -> PortholeCurve:
    """:func:`porthole_curve` with its defaults, computed once per process (for ``porthole_factor = "auto"``).

    The result is cached (``functools.lru_cache``, 8 entries) on the arguments, so later calls with
    the same cell return the same object at once.  The first call simulates full-size packings
    (50 d x 40 d, four seeds) and takes a while.

    Parameters
    ----------
    d_mm : float
        Bead diameter d (mm).
    gap_mm : float
        Gap e between the plates (mm).
    seed : int
        Seed of the packings, the removal and the bootstrap.
    method : {"removal", "contraction"}
        How the lower fractions are made (see the module docstring).

    Returns
    -------
    PortholeCurve
        k(rho) at :data:`DEFAULT_RHO` (those below the dense packing's fraction) and the dense
        packing itself; arrays of shape (m,).

    Examples
    --------
    >>> curve_for.cache_info().maxsize  # computed once per (d, gap, seed, method) and process
    8
    """
    return porthole_curve(d_mm, gap_mm, seed=seed, method=method)
