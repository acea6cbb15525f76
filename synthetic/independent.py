"""Independent synthetic movies: a second renderer, written from the physical description alone.

This module shares no code and no modelling choices with :mod:`synthetic.slice_movie`,
:mod:`synthetic.drum_movie` or the pipeline: it exists to catch errors those might share. It renders

- an elementary-slice movie (section IV of the paper): a disordered quasi-2D packing of beads,
  two beads deep between glass plates, sheared with the measured velocity law, seen through the
  front glass (:func:`render_independent_slice`);
- a half-drum movie (section V): a half-filled drum whose bed turns rigidly while a layer above a
  straight (chord) or curved (circular arc) interface streams downhill with the steady mass
  balance of eq. 6 (:func:`render_independent_drum`).

Both write 8-bit PNG frames, a ``scene.toml`` for drumflow and a ``truth.h5``. Pixel convention
(OpenCV, trackpy): the centre of the top-left pixel is (0, 0), x = column, y = row (downwards).

Images are drawn with a painter's algorithm on a supersampled grid: every bead is a sphere whose
projected disc hides what lies behind it; its look is a flat-topped specular highlight (a Fermi
profile, ``1 / (1 + exp((r - r_h) / w))``) at its centre, a faint ring near its rim and a dim body.
Nearer the front glass beads are brighter and their highlight larger. Motion blur averages a few
sub-exposures over the shutter time; the camera adds uneven illumination, an additive glare
gradient, bias, read and shot noise, and rounds to 8 bits.
"""
from __future__ import annotations

import argparse
import contextlib
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import h5py
import numba
import numpy as np
from scipy.optimize import brentq
from scipy.spatial import cKDTree

from synthetic.movie import RenderError

__all__ = [
    "BeadLook",
    "CameraModel",
    "SliceView",
    "SliceDynamics",
    "DrumChord",
    "DrumArc",
    "render_independent_slice",
    "render_independent_drum",
    "slice_velocity_mm_per_s",
    "drum_chord_geometry",
    "drum_arc_geometry",
    "drum_truth_profiles",
    "advance_drum_beads",
    "score_slice_run",
    "score_drum_run",
]

# ------------------------------------------------------------------------------------- appearance


@dataclass(frozen=True)
class BeadLook:
    """How a steel bead looks through the glass (lengths as fractions of the bead diameter d).

    ``front`` values apply to a bead touching the front glass (centre depth d/2), ``back`` ones to a
    bead touching the back plate (depth e - d/2); in between they are interpolated linearly.
    Intensities are grey levels before the illumination field multiplies them.
    """

    highlight_front: float = 0.215  # flat-top radius / d: 0.645 mm, 2.8 px at 0.227 mm/px (~25 px^2)
    highlight_back: float = 0.19  # 0.57 mm, 2.5 px (~20 px^2)
    edge: float = 0.033  # Fermi edge width / d (0.1 mm, 0.44 px at 0.227 mm/px)
    amp_front: float = 210.0
    amp_back: float = 110.0
    body_front: float = 6.0  # the dim bead body, grey levels
    body_back: float = 3.0
    rim: float = 0.05  # ring reflection near the bead's rim, fraction of the highlight amplitude
    brightness_sigma: float = 0.08  # bead-to-bead brightness spread (log-normal sigma)


@dataclass(frozen=True)
class CameraModel:
    """Sensor and lighting: ``I = bias + glare + illumination * scene + noise``, rounded to uint8."""

    bias: float = 4.0
    glare: float = 5.0  # additive ramp across the frame, grey levels
    illum_min: float = 0.65  # the illumination field runs from illum_min to 1
    shot: float = 0.03  # shot-noise variance per grey level
    supersample: int = 3  # subsamples per pixel side (centroid error of the drawing ~0.001 px)


def _depth_fraction(depth_mm: np.ndarray, d: float, gap: float) -> np.ndarray:
    """0 for a bead touching the front glass, 1 for one touching the back plate."""
    return np.clip((depth_mm - d / 2) / max(gap - d, 1e-9), 0.0, 1.0)


def _bead_shading(look: BeadLook, depth_mm: np.ndarray, brightness: np.ndarray, d: float,
                  gap: float, pixel_size_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bead: highlight radius (px), highlight amplitude and body level (grey levels)."""
    f = _depth_fraction(depth_mm, d, gap)
    hl_px = (look.highlight_front + (look.highlight_back - look.highlight_front) * f) * d / pixel_size_mm
    amp = (look.amp_front + (look.amp_back - look.amp_front) * f) * brightness
    body = (look.body_front + (look.body_back - look.body_front) * f) * brightness
    return hl_px, amp, body


@numba.njit(cache=True, fastmath=True)
def _paint_spheres(buf, ss, col, row, order, disc_px, hl_px, edge_px, amp, body, rim):
    """Painter's algorithm on a supersampled buffer, beads drawn in ``order`` (back to front).

    Parameters
    ----------
    buf : (H*ss, W*ss) float32, modified in place
    ss : int, subsamples per pixel side; subsample i covers pixel coordinate (i + 0.5)/ss - 0.5
    col, row : (N,) float, bead centres in pixels
    order : (K,) int, indices of the beads to draw, farthest from the glass first
    disc_px : float, projected bead radius (d/2) in pixels
    hl_px, amp, body : (N,) float, highlight radius (px), amplitude and body level
    edge_px : float, Fermi edge width of the highlight (px)
    rim : float, ring amplitude as a fraction of amp (a Gaussian ring at 0.78 of the disc radius)
    """
    hs, ws = buf.shape
    rim_r = 0.78 * disc_px
    rim_w = 0.10 * disc_px
    disc2 = disc_px * disc_px
    for kk in range(order.shape[0]):
        k = order[kk]
        ci = (col[k] + 0.5) * ss - 0.5
        ri = (row[k] + 0.5) * ss - 0.5
        reach = disc_px * ss
        i0 = max(int(math.floor(ci - reach)), 0)
        i1 = min(int(math.ceil(ci + reach)), ws - 1)
        j0 = max(int(math.floor(ri - reach)), 0)
        j1 = min(int(math.ceil(ri + reach)), hs - 1)
        cut = hl_px[k] + 12.0 * edge_px
        cut2 = cut * cut
        for j in range(j0, j1 + 1):
            v = (j + 0.5) / ss - 0.5 - row[k]
            for i in range(i0, i1 + 1):
                u = (i + 0.5) / ss - 0.5 - col[k]
                r2 = u * u + v * v
                if r2 >= disc2:
                    continue
                r = math.sqrt(r2)
                val = body[k]
                if r2 < cut2:
                    val += amp[k] / (1.0 + math.exp((r - hl_px[k]) / edge_px))
                dr = (r - rim_r) / rim_w
                if dr * dr < 9.0:
                    val += rim * amp[k] * math.exp(-dr * dr)
                buf[j, i] = val


@numba.njit(cache=True)
def _bin_into(acc, buf, ss):
    """acc[j, i] += mean of the ss x ss block of subsamples of pixel (j, i)."""
    h, w = acc.shape
    norm = 1.0 / (ss * ss)
    for j in range(h):
        for i in range(w):
            t = 0.0
            for jj in range(j * ss, j * ss + ss):
                for ii in range(i * ss, i * ss + ss):
                    t += buf[jj, ii]
            acc[j, i] += t * norm


def _render_scene(shape: tuple[int, int], background: np.ndarray | float, exposures, look: BeadLook,
                  camera: CameraModel, disc_px: float, edge_px: float) -> np.ndarray:
    """Average the painted sub-exposures of one frame, each binned from subsamples to pixels.

    ``exposures`` yields (col, row, order, hl_px, amp, body) per sub-exposure. ``background`` is a
    scalar or a (H*ss, W*ss) array painted before the beads. Returns (H, W) float64 scene radiance.
    """
    h, w = shape
    ss = camera.supersample
    acc = np.zeros((h, w), np.float64)
    buf = np.empty((h * ss, w * ss), np.float32)
    n = 0
    for col, row, order, hl_px, amp, body in exposures:
        buf[...] = background
        _paint_spheres(buf, ss, col, row, order, disc_px, hl_px, edge_px, amp, body, look.rim)
        _bin_into(acc, buf, ss)
        n += 1
    return acc / n


def _illumination(shape: tuple[int, int], camera: CameraModel) -> tuple[np.ndarray, np.ndarray]:
    """A lamp spot off the frame centre (multiplicative) and a glare ramp (additive), (H, W)."""
    h, w = shape
    rr, cc = np.mgrid[0:h, 0:w].astype(np.float64)
    spot = np.exp(-((cc - 0.3 * w) ** 2 + (rr - 0.35 * h) ** 2) / (2 * (0.55 * max(w, h)) ** 2))
    spot = (spot - spot.min()) / max(np.ptp(spot), 1e-12)
    illum = camera.illum_min + (1 - camera.illum_min) * spot
    glare = camera.glare * (cc / max(w - 1, 1) * 0.7 + rr / max(h - 1, 1) * 0.3)
    return illum, glare


def _expose(scene: np.ndarray, illum: np.ndarray, glare: np.ndarray, noise: float,
            camera: CameraModel, rng: np.random.Generator) -> np.ndarray:
    """Scene radiance to an 8-bit frame: lighting, bias, read + shot noise, rounding, clipping."""
    signal = camera.bias + glare + illum * scene
    sigma = np.sqrt(noise ** 2 + camera.shot * np.maximum(signal, 0.0))
    frame = signal + sigma * rng.standard_normal(signal.shape)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


def _sunflower(n: int) -> np.ndarray:
    """(n, 2) points spread evenly over the unit disc (Vogel's spiral), for area fractions."""
    k = np.arange(n) + 0.5
    r = np.sqrt(k / n)
    a = k * math.pi * (3 - math.sqrt(5))
    return np.column_stack([r * np.cos(a), r * np.sin(a)])


_DISC_POINTS = _sunflower(64)


@numba.njit(cache=True)
def _occlusion(col, row, depth, disc_px, hl_px, disc_points):
    """Who is seen through the glass, for beads whose disc touches the frame (brute force).

    Returns
    -------
    visible : (N,) bool, no bead nearer the glass covers the centre (the porthole rule of appendix A)
    highlight_fraction : (N,) float, fraction of the highlight disc (radius hl_px) not covered by
        a nearer bead's projected disc, sampled at the points ``disc_points`` (unit disc)
    """
    n = col.shape[0]
    m = disc_points.shape[0]
    visible = np.ones(n, np.bool_)
    frac = np.ones(n)
    r2 = disc_px * disc_px
    covered = np.zeros(m, np.bool_)
    for i in range(n):
        covered[:] = False
        reach = disc_px + hl_px[i]
        for j in range(n):
            if depth[j] >= depth[i]:
                continue
            du = col[j] - col[i]
            dv = row[j] - row[i]
            if du * du + dv * dv >= reach * reach:
                continue
            if du * du + dv * dv < r2:
                visible[i] = False
            for q in range(m):
                pu = disc_points[q, 0] * hl_px[i] - du
                pv = disc_points[q, 1] * hl_px[i] - dv
                if pu * pu + pv * pv < r2:
                    covered[q] = True
        frac[i] = 1.0 - covered.sum() / m
    return visible, frac


# -------------------------------------------------------------------------------------- packings


@numba.njit(cache=True)
def _push_in_plane(pos, i, j, dx, dy, dz, d2):
    """Separate i and j to distance sqrt(d2) moving them in the (depth, z) plane only."""
    q = math.sqrt(dy * dy + dz * dz)
    q_new = math.sqrt(max(d2 - dx * dx, 0.0))
    if q < 1e-12:
        dz, q = (1.0 if i < j else -1.0), 1.0
    f = 0.5 * (q_new - q) / q
    pos[i, 1] -= f * dy
    pos[j, 1] += f * dy
    pos[i, 2] -= f * dz
    pos[j, 2] += f * dz


@numba.njit(cache=True)
def _relax_sweep(pos, d_min, period_x, x0, z0, cell, nx, nz, mode):
    """One Gauss-Seidel sweep pushing overlapping pairs apart to a centre distance d_min.

    Parameters
    ----------
    pos : (N, 3) float64, columns (x, depth, z) in mm, modified in place
    period_x : float, period of x (> 0) or 0 for no periodicity
    x0, z0, cell, nx, nz : the (x, z) cell grid (cell >= d_min, nx >= 3 when periodic)
    mode : 0 pushes along the line of centres (3-D); 1 pushes in the (depth, z) plane only, so x
        keeps exactly the motion it was given (used while the slice is sheared)

    Returns
    -------
    float, the largest overlap d_min - distance met in the sweep (mm).
    """
    n = pos.shape[0]
    cid = np.empty(n, np.int64)
    for i in range(n):
        ix = int(math.floor((pos[i, 0] - x0) / cell))
        if period_x > 0:
            ix = ix % nx
        ix = min(max(ix, 0), nx - 1)
        iz = min(max(int(math.floor((pos[i, 2] - z0) / cell)), 0), nz - 1)
        cid[i] = ix * nz + iz
    order = np.argsort(cid)
    start = np.zeros(nx * nz + 1, np.int64)
    for i in range(n):
        start[cid[i] + 1] += 1
    for c in range(nx * nz):
        start[c + 1] += start[c]
    d2 = d_min * d_min
    worst = 0.0
    for i in range(n):
        c = cid[i]
        ix = c // nz
        iz = c % nz
        for dix in range(-1, 2):
            jx = ix + dix
            if period_x > 0:
                jx = jx % nx
            elif jx < 0 or jx >= nx:
                continue
            for diz in range(-1, 2):
                jz = iz + diz
                if jz < 0 or jz >= nz:
                    continue
                c2 = jx * nz + jz
                for kk in range(start[c2], start[c2 + 1]):
                    j = order[kk]
                    if j <= i:
                        continue
                    dx = pos[j, 0] - pos[i, 0]
                    if period_x > 0:
                        dx -= period_x * math.floor(dx / period_x + 0.5)
                    dy = pos[j, 1] - pos[i, 1]
                    dz = pos[j, 2] - pos[i, 2]
                    r2 = dx * dx + dy * dy + dz * dz
                    if r2 >= d2:
                        continue
                    r = math.sqrt(r2)
                    worst = max(worst, d_min - r)
                    if mode == 0:
                        if r < 1e-12:
                            dz, r = 1.0, 1.0
                        f = 0.5 * (d_min - r) / r
                        pos[i, 0] -= f * dx
                        pos[j, 0] += f * dx
                        pos[i, 1] -= f * dy
                        pos[j, 1] += f * dy
                        pos[i, 2] -= f * dz
                        pos[j, 2] += f * dz
                    else:
                        _push_in_plane(pos, i, j, dx, dy, dz, d2)
    return worst


def _cell_grid(x_lo: float, x_hi: float, z_lo: float, z_hi: float, d_min: float, periodic: bool):
    """(x0, z0, cell, nx, nz) for :func:`_relax_sweep`: square cells at least d_min wide.

    Periodic in x: the cells tile the period exactly (at least 3 of them). Centres beyond the grid
    fall into its edge cells, which keeps every pair closer than d_min in neighbouring cells.
    """
    span = x_hi - x_lo
    if periodic:
        nx = int(span // d_min)
        if nx < 3:
            raise RenderError(f"periodic box of {span:.1f} mm is too short for beads of {d_min:.2f} mm")
        cell = span / nx
    else:
        cell = 1.05 * d_min
        nx = int(math.ceil(span / cell)) + 1
    nz = int(math.ceil((z_hi - z_lo) / cell)) + 2
    return x_lo, z_lo - 0.5 * cell, cell, nx, nz


def _relax(pos: np.ndarray, confine, d_min: float, grid, period_x: float, sweeps: int, mode: int,
           tol: float = 0.0) -> float:
    """Repeat overlap sweeps followed by ``confine(pos)`` until the worst overlap <= tol."""
    worst = math.inf
    for _ in range(sweeps):
        worst = _relax_sweep(pos, d_min, period_x, *grid, mode)
        confine(pos)
        if worst <= tol:
            break
    return worst


# ----------------------------------------------------------------------------------------- slice

BEAD_VOLUME = math.pi / 6.0  # times d^3


def slice_velocity_mm_per_s(z_mm, *, gamma_dot_per_s: float, R_mm: float, lambda_creep_mm: float,
                            v_creep_mm_per_s: float) -> np.ndarray:
    """The slice's velocity law (eq. 10 plus the creep of fig. 4).

    ``v_x = gamma_dot (z + R) + v_c`` for z > -R and ``v_c exp((z + R) / lambda)`` below;
    z = 0 at the free surface, negative into the pile. Same shape as ``z_mm``, mm/s.
    """
    z = np.asarray(z_mm, dtype=np.float64)
    return np.where(z > -R_mm, gamma_dot_per_s * (z + R_mm) + v_creep_mm_per_s,
                    v_creep_mm_per_s * np.exp(np.minimum(z + R_mm, 0.0) / lambda_creep_mm))


@dataclass(frozen=True)
class SliceView:
    """Where the camera looks, in flow coordinates (x along the flow, z out of the pile, mm).

    A point (x, z) maps to pixel
    ``col = cc + (fd cos th (x - x_c) + fd sin th (z - z_c)) / px``,
    ``row = rc + (sin th (x - x_c) - cos th (z - z_c)) / px``,
    with (cc, rc) the frame centre: the flow runs downhill at theta below the horizontal, towards
    increasing column for fd = +1 and decreasing column for fd = -1; z points up out of the pile.
    """

    theta_deg: float
    flow_direction: int
    pixel_size_mm: float
    width_px: int
    height_px: int
    x_c_mm: float
    z_c_mm: float

    def to_pixels(self, x_mm: np.ndarray, z_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Flow coordinates (mm) to (col, row) pixels."""
        th = math.radians(self.theta_deg)
        fd = self.flow_direction
        dx = (np.asarray(x_mm) - self.x_c_mm) / self.pixel_size_mm
        dz = (np.asarray(z_mm) - self.z_c_mm) / self.pixel_size_mm
        col = (self.width_px - 1) / 2 + fd * (math.cos(th) * dx + math.sin(th) * dz)
        row = (self.height_px - 1) / 2 + math.sin(th) * dx - math.cos(th) * dz
        return col, row

    def pixel_flow_coords(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, z) in mm of every pixel centre, each (H, W): the inverse of :meth:`to_pixels`."""
        th = math.radians(self.theta_deg)
        rr, cc = np.mgrid[0:self.height_px, 0:self.width_px].astype(np.float64)
        du = self.flow_direction * (cc - (self.width_px - 1) / 2) * self.pixel_size_mm
        dv = (rr - (self.height_px - 1) / 2) * self.pixel_size_mm
        x = self.x_c_mm + math.cos(th) * du + math.sin(th) * dv
        z = self.z_c_mm + math.sin(th) * du - math.cos(th) * dv
        return x, z

    def flow_extent(self, margin_mm: float) -> tuple[float, float, float, float]:
        """(x_lo, x_hi, z_lo, z_hi) of the frame's corners in flow coordinates, widened by margin."""
        w = (self.width_px - 1) * self.pixel_size_mm
        h = (self.height_px - 1) * self.pixel_size_mm
        th = math.radians(self.theta_deg)
        ax = 0.5 * (w * math.cos(th) + h * math.sin(th)) + margin_mm
        az = 0.5 * (w * math.sin(th) + h * math.cos(th)) + margin_mm
        return self.x_c_mm - ax, self.x_c_mm + ax, self.z_c_mm - az, self.z_c_mm + az


def _slice_initial_packing(rng: np.random.Generator, length_mm: float, z_bottom_mm: float, R_mm: float,
                           d: float, gap: float, phi_layer: float, phi_bed: float, d_min: float
                           ) -> tuple[np.ndarray, np.ndarray]:
    """A disordered confined packing: uniform random centres relaxed to a minimum distance.

    Centre depths lie in [d/2, gap - d/2]; bed centres below z = -R, layer centres above it, up to
    about -d/2. Counts follow the volume fractions: ``N = phi * length * gap * height / (pi d^3 / 6)``.
    While relaxing, each bead is held on its own side of a boundary drawn per bead uniformly in
    -R +- d/2: the density step survives, spread over one d, without the layering a flat wall
    would cause. At the top every centre stays below the lid z = -d/2, a sharp step of the centre
    density (with, as under any wall, a denser sheet of beads just under it).

    Returns
    -------
    pos : (N, 3) float64, columns (x, depth, z) in mm, x in [0, length)
    lid : (N,) float64, each bead's highest allowed z (mm)
    """
    vb = BEAD_VOLUME * d ** 3
    n_bed = int(round(phi_bed * length_mm * gap * (-R_mm - z_bottom_mm) / vb))
    n_layer = int(round(phi_layer * length_mm * gap * (R_mm - d / 2) / vb))
    n = n_bed + n_layer
    pos = np.empty((n, 3))
    pos[:, 0] = rng.uniform(0, length_mm, n)
    pos[:, 1] = rng.uniform(d / 2, gap - d / 2, n)
    in_layer = np.arange(n) >= n_bed
    boundary = -R_mm + rng.uniform(-d / 2, d / 2, n)  # per bead: no flat wall between the two
    lid = np.full(n, -d / 2)
    z_lo = np.where(in_layer, boundary, z_bottom_mm)
    z_hi = np.where(in_layer, lid, boundary)
    pos[:, 2] = rng.uniform(z_lo, z_hi)

    def confine(p: np.ndarray) -> None:
        p[:, 0] = np.mod(p[:, 0], length_mm)
        np.clip(p[:, 1], d / 2, gap - d / 2, out=p[:, 1])
        np.clip(p[:, 2], z_lo, z_hi, out=p[:, 2])

    grid = _cell_grid(0.0, length_mm, z_bottom_mm, 0.0, d, periodic=True)
    for frac in (0.7, 0.8, 0.88, 0.94, 1.0):  # grow the exclusion distance gently
        _relax(pos, confine, frac * d_min, grid, length_mm, sweeps=60, mode=0, tol=1e-4 * d)
    _relax(pos, confine, d_min, grid, length_mm, sweeps=400, mode=0, tol=1e-3 * d)
    return pos, lid


@numba.njit(cache=True)
def _try_depth_hops(pos, candidates, new_depth, d_min, period_x):
    """Move each candidate bead to its new depth if nothing lies within d_min there.

    A bead in the flowing layer slips behind or in front of its neighbours into a free space; a
    brute-force check over all beads. Returns the number of hops made.
    """
    n = pos.shape[0]
    d2 = d_min * d_min
    made = 0
    for c in range(candidates.shape[0]):
        i = candidates[c]
        free = True
        for j in range(n):
            if j == i:
                continue
            dx = pos[j, 0] - pos[i, 0]
            dx -= period_x * math.floor(dx / period_x + 0.5)
            dy = pos[j, 1] - new_depth[c]
            dz = pos[j, 2] - pos[i, 2]
            if dx * dx + dy * dy + dz * dz < d2:
                free = False
                break
        if free:
            pos[i, 1] = new_depth[c]
            made += 1
    return made


@dataclass
class SliceDynamics:
    """The sheared packing of a slice, advanced one frame at a time (explicit, first order in dt).

    State: ``pos`` (N, 3) centres (x, depth, z) in mm with x periodic over ``length_mm``; ``u``
    (N, 3) velocity fluctuations (mm/s); ``ids`` (a bead wrapping around the box gets a new id).
    One :meth:`step` of dt:

    1. ``x += (v_x(z) + u_x) dt`` (law of :func:`slice_velocity_mm_per_s`), ``depth += u_y dt``,
       ``z += u_z dt`` plus a relaxation towards the bead's home height (time 5 ms: it holds the
       volume-fraction profile and limits the layer's dilation under shear to ~0.15 mm);
    2. ``u`` follows an exact Ornstein-Uhlenbeck update (correlation time 2 ms, RMS
       ``fluctuation * gamma_dot * d`` in the layer, times the creep profile below it);
    3. layer beads try a hop to the mirror depth (rate ``hop_rate_per_s``), taken where free;
    4. confinement (depth in [d/2, gap - d/2], z between z_bottom and the bead's ``lid``, -d/2)
       and four overlap sweeps
       pushing only in the (depth, z) plane, so x moves exactly by the law plus the fluctuation.
    """

    pos: np.ndarray
    z_home: np.ndarray
    lid: np.ndarray
    length_mm: float
    z_bottom_mm: float
    d_mm: float
    gap_mm: float
    d_min_mm: float
    dt_s: float
    law: dict
    fluctuation: float
    hop_rate_per_s: float
    rng: np.random.Generator
    tau_u_s: float = 2e-3
    tau_home_s: float = 5e-3
    relax_sweeps: int = 4

    def __post_init__(self) -> None:
        n = len(self.pos)
        self.ids = np.arange(n)
        self.next_id = n
        self.max_overlap_mm = 0.0
        self.grid = _cell_grid(0.0, self.length_mm, self.z_bottom_mm, 0.0, self.d_min_mm, periodic=True)
        self.u = self.sigma_u(self.pos[:, 2])[:, None] * self.rng.standard_normal((n, 3))

    def sigma_u(self, z_mm: np.ndarray) -> np.ndarray:
        """RMS of each fluctuation component at height z (mm/s)."""
        R, lam = self.law["R_mm"], self.law["lambda_creep_mm"]
        return self.fluctuation * self.law["gamma_dot_per_s"] * self.d_mm * np.where(
            z_mm > -R, 1.0, np.exp(np.minimum(z_mm + R, 0.0) / lam))

    def velocity_x(self) -> np.ndarray:
        """Each bead's x velocity now (mm/s): the law at its height plus its fluctuation."""
        return slice_velocity_mm_per_s(self.pos[:, 2], **self.law) + self.u[:, 0]

    def confine(self, p: np.ndarray) -> None:
        np.clip(p[:, 1], self.d_mm / 2, self.gap_mm - self.d_mm / 2, out=p[:, 1])
        np.clip(p[:, 2], self.z_bottom_mm, self.lid, out=p[:, 2])

    def step(self) -> None:
        p, dt, n = self.pos, self.dt_s, len(self.pos)
        vx = self.velocity_x()
        s_u = self.sigma_u(p[:, 2])[:, None]
        p[:, 0] += vx * dt
        p[:, 1] += self.u[:, 1] * dt
        p[:, 2] += self.u[:, 2] * dt + (self.z_home - p[:, 2]) * (1 - math.exp(-dt / self.tau_home_s))
        decay = math.exp(-dt / self.tau_u_s)
        self.u = self.u * decay + s_u * math.sqrt(1 - decay ** 2) * self.rng.standard_normal((n, 3))
        in_layer = p[:, 2] > -self.law["R_mm"]
        hop = np.flatnonzero(in_layer & (self.rng.random(n) < self.hop_rate_per_s * dt))
        if hop.size:
            _try_depth_hops(p, hop, self.gap_mm - p[hop, 1], self.d_min_mm, self.length_mm)
        self.confine(p)
        worst = _relax(p, self.confine, self.d_min_mm, self.grid, self.length_mm,
                       sweeps=self.relax_sweeps, mode=1)
        self.max_overlap_mm = max(self.max_overlap_mm, worst)
        wrapped = (p[:, 0] >= self.length_mm) | (p[:, 0] < 0)
        if wrapped.any():
            p[wrapped, 0] = np.mod(p[wrapped, 0], self.length_mm)
            self.ids[wrapped] = self.next_id + np.arange(wrapped.sum())
            self.next_id += int(wrapped.sum())


def _check_slice_args(**a) -> None:
    """Raise RenderError naming the first parameter out of range."""
    checks = [
        ("n_frames", a["n_frames"] >= 2), ("theta_deg", 0 < a["theta_deg"] < 90),
        ("flow_direction", a["flow_direction"] in (1, -1)), ("gamma_dot_per_s", a["gamma_dot_per_s"] > 0),
        ("R_mm", a["R_mm"] > 1.5 * a["diameter_mm"]), ("lambda_creep_mm", a["lambda_creep_mm"] > 0),
        ("v_creep_mm_per_s", a["v_creep_mm_per_s"] >= 0), ("fps", a["fps"] > 0),
        ("pixel_size_mm", a["pixel_size_mm"] > 0), ("diameter_mm", a["diameter_mm"] > 0),
        ("gap_mm", a["diameter_mm"] <= a["gap_mm"] < 3 * a["diameter_mm"]),
        ("width_px", a["width_px"] >= 16), ("height_px", a["height_px"] >= 16), ("noise", a["noise"] >= 0),
        ("phi_layer", 0 < a["phi_layer"] < a["phi_bed"]), ("phi_bed", 0 < a["phi_bed"] <= 0.56),
        ("fluctuation", a["fluctuation"] >= 0), ("hop_rate_per_s", a["hop_rate_per_s"] >= 0),
        ("shutter_s", 0 <= a["shutter_s"] < 1 / a["fps"]), ("warmup_s", a["warmup_s"] >= 0),
    ]
    for name, ok in checks:
        if not ok:
            raise RenderError(f"render_independent_slice: {name} = {a[name]!r} is out of range")


@contextlib.contextmanager
def _truth_file(path: Path):
    """An HDF5 file written beside ``path`` and renamed onto it when complete."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            yield f
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write(group, name: str, data, units: str) -> None:
    """A dataset with its ``units`` attribute (intermediate groups created)."""
    arr = np.asarray(data)
    kw = {"compression": "gzip", "compression_opts": 1, "shuffle": True} if arr.size > 4096 else {}
    group.create_dataset(name, data=arr, **kw).attrs["units"] = units


def _prepare_out_dir(out_dir: Path, force: bool) -> Path:
    """Create out_dir/frames; refuse to overwrite a previous movie unless force (then clear its frames)."""
    out_dir = Path(out_dir)
    frames = out_dir / "frames"
    old = sorted(frames.glob("frame_*.png")) if frames.is_dir() else []
    if (old or (out_dir / "truth.h5").exists()) and not force:
        raise RenderError(f"{out_dir} already holds a movie (use force=True to replace it)")
    for f in old:
        f.unlink()
    frames.mkdir(parents=True, exist_ok=True)
    return frames


def render_independent_slice(out_dir: Path, *, seed: int = 0, n_frames: int = 200, theta_deg: float = 35.0,
                             flow_direction: int = +1, gamma_dot_per_s: float = 34.0, R_mm: float = 12.0,
                             lambda_creep_mm: float = 7.6, v_creep_mm_per_s: float = 3.0, fps: float = 1000.0,
                             pixel_size_mm: float = 0.227, diameter_mm: float = 3.0, width_px: int = 480,
                             height_px: int = 234, noise: float = 2.0, gap_mm: float = 7.0,
                             phi_layer: float = 0.35, phi_bed: float = 0.55, fluctuation: float = 0.1,
                             hop_rate_per_s: float = 20.0, shutter_s: float = 1e-4, warmup_s: float = 0.1,
                             centre_z_mm: float | None = None, look: BeadLook = BeadLook(),
                             camera: CameraModel = CameraModel(), force: bool = False) -> Path:
    """Render an elementary-slice movie independently of drumflow's own renderer.

    Physics (flow coordinates: x along the flow, z out of the pile, depth across the gap from the
    inner face of the front glass, all in mm):

    - Packing: beads of diameter d in a gap ``gap_mm`` (centre depths in [d/2, gap - d/2], about two
      beads deep), x periodic over a box a little longer than the view. Uniform random centres,
      relaxed by overlap-removal sweeps to a minimum centre distance 0.95 d: a disordered packing,
      not rows. Volume fraction (centres counted, ``N pi d^3/6 / (area gap)``) ``phi_layer`` in the
      flowing layer -R < z < -d/2 and ``phi_bed`` below.
    - Free surface: every centre stays below the lid z = -d/2, so the density of centres steps from
      its layer value to 0 at z = -d/2 (the top of the topmost beads is z = 0). The pipeline's
      definition (z = 0 lies d/2 above the height where the centre density falls to half its layer
      mean) therefore puts its z = 0 on this truth's z = 0. The half-density height measured from
      the truth is stored (``z_half_density_mm`` from all centres in the frame,
      ``z_half_density_visible_mm`` from the visible ones): within ~0.05 mm of -d/2.
    - Motion, per frame of dt = 1/fps: ``x += (v_x(z) + u_x) dt`` with the law of
      :func:`slice_velocity_mm_per_s`, and ``u`` an Ornstein-Uhlenbeck velocity fluctuation (3
      components, correlation time 2 ms, RMS ``fluctuation * gamma_dot * d`` in the layer,
      decaying like the creep below it). z relaxes to each bead's home height (time 5 ms), so the
      volume-fraction profile is stationary. Overlaps made by the shear are removed by pushes in
      the (depth, z) plane only: beads ride over or slip behind each other and x keeps exactly the
      law plus the fluctuation. Layer beads hop to the mirror depth at ``hop_rate_per_s`` when
      there is room: they go out of view behind a neighbour or come into view.
    - Truth positions are the centres at mid-exposure (frame k at t = k/fps); the image averages
      three sub-exposures over ``shutter_s``, extrapolated with each bead's velocity.
    - Image: ``SliceView`` maps (x, z) to pixels (flow at theta below the horizontal, towards
      +column for flow_direction = +1); the frame centre sits at z = ``centre_z_mm`` (default
      -(R + d)), so air, the layer and the bed are all in view.

    Writes ``out_dir/frames/frame_00000.png ...``, ``out_dir/scene.toml`` and ``out_dir/truth.h5``:
    ``/beads/`` columns ``frame``, ``id``, ``x_px``, ``y_px``, ``visible`` (1 where no bead nearer
    the glass covers the centre: appendix A's rule), ``highlight_fraction`` (the part of the
    highlight not covered by a nearer bead: < 1 for the ~5 % of visible beads whose highlight is
    clipped, and whose image centroid is therefore off), ``x_mm``, ``z_mm``, ``depth_mm`` (centre
    distance from the front glass) for every bead whose centre lies inside the frame; ``/profile/z_mm``, ``/profile/vx_mm_per_s`` (the model
    curve); ``/density/z_mm``, ``rho``, ``rho_view``, ``n_view`` (from the truth, in layers one d
    wide with tops at z = 0, -d, ...); root attrs of the parameters. A bead that wraps around the
    periodic box gets a new id. Returns ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        The movie folder (created if needed).
    seed : int
        Random seed (packing, dynamics, brightness, noise).
    n_frames : int
        Frames to render, >= 2.
    theta_deg : float
        Slope of the flow below the horizontal (deg), in (0, 90).
    flow_direction : {1, -1}
        +1: the flow goes towards increasing column; -1 the other way.
    gamma_dot_per_s : float
        Shear rate in the layer (1/s), > 0.
    R_mm : float
        Layer thickness R (mm), > 1.5 d.
    lambda_creep_mm : float
        Creep decay length below the layer (mm), > 0.
    v_creep_mm_per_s : float
        Creep velocity v_c at z = -R (mm/s), >= 0.
    fps : float
        Frame rate (Hz), > 0.
    pixel_size_mm : float
        Size of one pixel on the glass (mm/px), > 0.
    diameter_mm : float
        Bead diameter d (mm), > 0.
    width_px, height_px : int
        Frame size (px), >= 16 each.
    noise : float
        Camera read noise RMS (grey levels), >= 0.
    gap_mm : float
        Gap e between the glass plates (mm), in [d, 3 d).
    phi_layer, phi_bed : float
        Volume fractions of the flowing layer and of the bed (1), 0 < phi_layer < phi_bed <= 0.56.
    fluctuation : float
        RMS velocity fluctuation in the layer in units of gamma_dot d (1), >= 0.
    hop_rate_per_s : float
        Rate at which a layer bead hops to the mirror depth (1/s), >= 0.
    shutter_s : float
        Exposure time (s), in [0, 1 / fps).
    warmup_s : float
        Simulated time before the first frame, for the collisions to reach their steady state
        (s), >= 0.
    centre_z_mm : float or None
        Height z of the frame centre (mm, from the free surface); None: -(R + d).
    look : BeadLook
        How a bead looks (highlight sizes, amplitudes in grey levels).
    camera : CameraModel
        Sensor and lighting (bias, glare, illumination, shot noise, supersampling).
    force : bool
        Replace a movie already in ``out_dir``.

    Returns
    -------
    Path
        ``out_dir``, holding ``frames/``, ``scene.toml`` and ``truth.h5``.

    Raises
    ------
    RenderError
        If a parameter is out of range, the free surface falls out of view, or ``out_dir``
        already holds a movie and ``force`` is False.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     out = render_independent_slice(Path(tmp), n_frames=2, width_px=64, height_px=48)
    ...     sorted(p.name for p in Path(tmp).iterdir())
    ['frames', 'scene.toml', 'truth.h5']
    """
    _check_slice_args(n_frames=n_frames, theta_deg=theta_deg, flow_direction=flow_direction,
                      gamma_dot_per_s=gamma_dot_per_s, R_mm=R_mm, lambda_creep_mm=lambda_creep_mm,
                      v_creep_mm_per_s=v_creep_mm_per_s, fps=fps, pixel_size_mm=pixel_size_mm,
                      diameter_mm=diameter_mm, gap_mm=gap_mm, width_px=width_px, height_px=height_px,
                      noise=noise, phi_layer=phi_layer, phi_bed=phi_bed, fluctuation=fluctuation,
                      hop_rate_per_s=hop_rate_per_s, shutter_s=shutter_s, warmup_s=warmup_s)
    out_dir = Path(out_dir)
    frames_dir = _prepare_out_dir(out_dir, force)
    rng = np.random.default_rng(seed)
    d, gap, px = diameter_mm, gap_mm, pixel_size_mm
    d_min = 0.95 * d
    dt = 1.0 / fps
    law = dict(gamma_dot_per_s=gamma_dot_per_s, R_mm=R_mm, lambda_creep_mm=lambda_creep_mm,
               v_creep_mm_per_s=v_creep_mm_per_s)

    # ---- the box: x periodic, a little longer than the view; z from below the view to the top
    z_c = -(R_mm + d) if centre_z_mm is None else float(centre_z_mm)
    probe = SliceView(theta_deg, flow_direction, px, width_px, height_px, 0.0, z_c)
    x_lo, x_hi, z_lo, z_hi = probe.flow_extent(margin_mm=2 * d)
    if z_lo > -R_mm - 2 * d:
        z_lo = -R_mm - 2 * d  # always keep some bed under the layer
    if z_hi < -d:
        raise RenderError(f"render_independent_slice: centre_z_mm = {z_c} puts the free surface out of view")
    length = x_hi - x_lo
    view = SliceView(theta_deg, flow_direction, px, width_px, height_px, length / 2, z_c)
    pos, lid = _slice_initial_packing(rng, length, z_lo, R_mm, d, gap, phi_layer, phi_bed, d_min)
    sim = SliceDynamics(pos=pos, z_home=pos[:, 2].copy(), lid=lid, length_mm=length, z_bottom_mm=z_lo, d_mm=d,
                        gap_mm=gap, d_min_mm=d_min, dt_s=dt, law=law, fluctuation=fluctuation,
                        hop_rate_per_s=hop_rate_per_s, rng=rng)
    brightness = np.exp(look.brightness_sigma * rng.standard_normal(len(pos)))
    for _ in range(int(math.ceil(warmup_s * fps))):  # let collisions reach their steady state
        sim.step()
    disc_px = d / 2 / px
    edge_px = look.edge * d / px
    illum, glare = _illumination((height_px, width_px), camera)
    subs = (np.arange(3) + 0.5) / 3 * shutter_s - shutter_s / 2
    cols: dict[str, list] = {k: [] for k in ("frame", "id", "x_px", "y_px", "visible", "highlight_fraction",
                                              "x_mm", "z_mm", "depth_mm")}
    for k in range(n_frames):
        pos = sim.pos
        vx = sim.velocity_x()
        col, row = view.to_pixels(pos[:, 0], pos[:, 2])
        near = ((col > -disc_px - 1) & (col < width_px + disc_px) &
                (row > -disc_px - 1) & (row < height_px + disc_px))
        idx = np.flatnonzero(near)
        back_first = idx[np.argsort(-pos[idx, 1], kind="stable")]
        hl_px, amp, body = _bead_shading(look, pos[:, 1], brightness, d, gap, px)
        exposures = [(*view.to_pixels(pos[:, 0] + vx * tau, pos[:, 2] + sim.u[:, 2] * tau),
                      back_first, hl_px, amp, body) for tau in subs]
        scene = _render_scene((height_px, width_px), 0.0, exposures, look, camera, disc_px, edge_px)
        cv2.imwrite(str(frames_dir / f"frame_{k:05d}.png"), _expose(scene, illum, glare, noise, camera, rng))
        vis_near, hl_frac = _occlusion(col[idx], row[idx], pos[idx, 1], disc_px, hl_px[idx], _DISC_POINTS)
        inside = ((col[idx] >= -0.5) & (col[idx] < width_px - 0.5) &
                  (row[idx] >= -0.5) & (row[idx] < height_px - 0.5))
        sel = idx[inside]
        cols["frame"].append(np.full(sel.size, k))
        cols["id"].append(sim.ids[sel])
        cols["x_px"].append(col[sel])
        cols["y_px"].append(row[sel])
        cols["visible"].append(vis_near[inside].astype(np.int8))
        cols["highlight_fraction"].append(hl_frac[inside])
        cols["x_mm"].append(pos[sel, 0])
        cols["z_mm"].append(pos[sel, 2])
        cols["depth_mm"].append(pos[sel, 1])
        sim.step()
    beads = {key: np.concatenate(v) for key, v in cols.items()}
    density = _truth_density(view, beads, n_frames, d, gap)
    theta_real = _realised_flow_angle_deg(beads, flow_direction)
    z_half = _half_density_height_mm(view, beads["z_mm"], R_mm, d)
    z_half_vis = _half_density_height_mm(view, beads["z_mm"][beads["visible"] == 1], R_mm, d)
    _write_slice_truth(out_dir, beads, density, law, dict(
        theta_deg=theta_deg, flow_direction=flow_direction, seed=seed, n_frames=n_frames, fps=fps,
        pixel_size_mm=px, diameter_mm=d, gap_mm=gap, width_px=width_px, height_px=height_px, noise=noise,
        phi_layer=phi_layer, phi_bed=phi_bed, fluctuation=fluctuation, hop_rate_per_s=hop_rate_per_s,
        shutter_s=shutter_s, warmup_s=warmup_s, centre_z_mm=z_c, box_length_mm=length, box_bottom_z_mm=z_lo,
        min_centre_distance_mm=d_min, max_residual_overlap_mm=sim.max_overlap_mm,
        theta_realised_deg=theta_real, z_half_density_mm=z_half, z_half_density_visible_mm=z_half_vis), force)
    _write_scene(out_dir, "slice", fps, px, d, {"gap_mm": gap})
    return out_dir


def _realised_flow_angle_deg(beads: dict, flow_direction: int) -> float:
    """Angle below the horizontal of the mean frame-to-frame displacement of visible beads (deg).

    The pipeline's orientation estimate sees only this realisation: fluctuations of the layer's
    mean height over a finite movie tilt it from theta_deg by ~0.1 deg.
    """
    order = np.lexsort((beads["frame"], beads["id"]))
    bid, fr = beads["id"][order], beads["frame"][order]
    col, row, vis = beads["x_px"][order], beads["y_px"][order], beads["visible"][order]
    pair = (bid[1:] == bid[:-1]) & (fr[1:] == fr[:-1] + 1) & (vis[1:] == 1) & (vis[:-1] == 1)
    if not pair.any():
        return float("nan")
    dcol = np.diff(col)[pair].mean()
    drow = np.diff(row)[pair].mean()
    return math.degrees(math.atan2(drow, flow_direction * dcol))


def _half_density_height_mm(view: SliceView, z_mm: np.ndarray, R_mm: float, d: float) -> float:
    """Highest z where the centre density (per area in view) falls to half its mean in the layer.

    The mean is taken over -R + d < z < -2d, the density in 0.02 mm bins; the crossing is
    interpolated linearly between the last bin at or above half and the next. NaN if the layer is
    too thin to define it.
    """
    _, z_pix = view.pixel_flow_coords()
    edges = np.arange(-R_mm, 0.5 * d + 1e-9, 0.02)
    area = np.histogram(z_pix.ravel(), bins=edges)[0].astype(float)
    count = np.histogram(z_mm, bins=edges)[0].astype(float)
    density = count / np.maximum(area, 1e-12)
    centres = 0.5 * (edges[1:] + edges[:-1])
    ref = (centres > -R_mm + d) & (centres < -2 * d)
    if not ref.any():
        return float("nan")
    half = 0.5 * density[ref].mean()
    above = np.flatnonzero((density >= half) & (centres < 0))
    if above.size == 0 or above[-1] + 1 >= len(centres):
        return float("nan")
    i = above[-1]
    return float(np.interp(half, [density[i + 1], density[i]], [centres[i + 1], centres[i]]))


def _truth_density(view: SliceView, beads: dict, n_frames: int, d: float, gap: float) -> dict:
    """Volume fractions from the truth in layers one d wide (tops at z = 0, -d, ...), clipped to the view.

    ``rho = N pi d^3 / 6 / (n_frames * area in view * gap)`` counting all centres in the frame, and
    ``rho_view`` counting visible ones (the porthole definition). Layers with < 5 % of a full
    layer's area in view are dropped.
    """
    _, z_pix = view.pixel_flow_coords()
    z_pix = z_pix.ravel()
    top = 0.0
    n_layers = int(math.ceil((top - z_pix.min()) / d))
    edges = top - d * np.arange(n_layers + 1)[::-1]
    area = np.histogram(z_pix, bins=edges)[0] * view.pixel_size_mm ** 2
    n_all = np.histogram(beads["z_mm"], bins=edges)[0]
    n_vis = np.histogram(beads["z_mm"][beads["visible"] == 1], bins=edges)[0]
    keep = area > 0.05 * area.max()
    vb = BEAD_VOLUME * d ** 3
    norm = n_frames * np.where(keep, area, np.nan) * gap
    return dict(z_mm=(0.5 * (edges[:-1] + edges[1:]))[keep], rho=(n_all * vb / norm)[keep],
                rho_view=(n_vis * vb / norm)[keep], n_view=n_vis[keep], area_mm2=area[keep])


def _write_slice_truth(out_dir: Path, beads: dict, density: dict, law: dict, params: dict, force: bool) -> None:
    """truth.h5 for a slice movie (layout in the docstring of :func:`render_independent_slice`)."""
    units = dict(frame="1", id="1", x_px="px", y_px="px", visible="1", highlight_fraction="1", x_mm="mm",
                 z_mm="mm", depth_mm="mm")
    dtypes = dict(frame=np.int32, id=np.int64, visible=np.int8)
    z = np.linspace(params["box_bottom_z_mm"], 0.0, 801)
    with _truth_file(out_dir / "truth.h5") as f:
        for name, data in beads.items():
            write(f, f"beads/{name}", np.asarray(data, dtype=dtypes.get(name, np.float64)), units[name])
        write(f, "profile/z_mm", z, "mm")
        write(f, "profile/vx_mm_per_s", slice_velocity_mm_per_s(z, **law), "mm/s")
        for name, data in density.items():
            write(f, f"density/{name}", data, {"z_mm": "mm", "area_mm2": "mm^2"}.get(name, "1"))
        f.attrs.update({**law, **params, "generator": "synthetic.independent.render_independent_slice",
                        "z0_definition": "z = 0 at the top of the topmost beads; centres stay below "
                                         "z = -d/2, so the centre density steps to 0 at z = -d/2"})


def _write_scene(out_dir: Path, kind: str, fps: float, px: float, d: float, drum: dict) -> None:
    """scene.toml in the drumflow contract (scene, beads, drum tables only)."""
    def value(v) -> str:
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, (float, int)) else f'"{v}"'

    lines = ["# rendered by synthetic.independent (truth in truth.h5)", "[scene]", f'kind = "{kind}"',
             'frames = "frames"', f"fps = {float(fps)!r}", f"pixel_size_mm = {float(px)!r}", "",
             "[beads]", f"diameter_mm = {float(d)!r}", "", "[drum]"]
    lines += [f"{key} = {value(v)}" for key, v in drum.items()]
    (out_dir / "scene.toml").write_text("\n".join(lines) + "\n")


# ------------------------------------------------------------------------------------------ drum


@dataclass(frozen=True)
class DrumChord:
    """A half-filled drum with a straight interface, in the canonical frame (omega > 0).

    Gravity frame: origin on the axis, X right, Z up (mm). The interface is the chord
    ``-X sin th + Z cos th = -r0`` (distance r0 below the axis, rising to the right at theta).
    Chord coordinates: ``s = X cos th + Z sin th`` along it (uphill positive, 0 at the foot of
    the perpendicular from the axis), ``zeta = -X sin th + Z cos th + r0`` above it. Bead centres
    stay within ``L_c = L - d/2`` of the axis, so the chord's half length for centres is
    ``l = sqrt(L_c^2 - r0^2)``. The bed turns rigidly at |Omega|; the layer
    ``0 < zeta < R(s)``, ``R^2 = |Omega| (l^2 - s^2) / (2 p_eff)`` streams with
    ``ds/dt = -2 p_eff zeta``, ``dzeta/dt = |Omega| s``: the steady mass balance (eq. 6) with
    q = p_eff R^2, p_eff = p (scenario a) or p sqrt(sin th) (scenario b).
    """

    L_mm: float
    Lc_mm: float
    r0_mm: float
    theta_deg: float
    omega_per_s: float  # |Omega|
    p_eff_per_s: float

    @property
    def l_mm(self) -> float:
        return math.sqrt(self.Lc_mm ** 2 - self.r0_mm ** 2)

    def R_mm(self, s_mm: np.ndarray) -> np.ndarray:
        """Layer thickness along the normal at chord coordinate s (NaN beyond the chord)."""
        s = np.asarray(s_mm, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            r2 = self.omega_per_s * (self.l_mm ** 2 - s ** 2) / (2 * self.p_eff_per_s)
        return np.where(np.abs(s) <= self.l_mm, np.sqrt(np.maximum(r2, 0.0)), np.nan)

    def to_xz(self, s: np.ndarray, zeta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        th = math.radians(self.theta_deg)
        c, sn = math.cos(th), math.sin(th)
        return self.r0_mm * sn + s * c - zeta * sn, -self.r0_mm * c + s * sn + zeta * c

    def to_chord(self, X: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        th = math.radians(self.theta_deg)
        c, sn = math.cos(th), math.sin(th)
        return X * c + Z * sn, -X * sn + Z * c + self.r0_mm

    def to_layer(self, X: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, zeta), the interface coordinates shared with :class:`DrumArc`."""
        return self.to_chord(X, Z)

    def domain_area_mm2(self) -> float:
        """The centres' circulating domain: the disc segment within L_c below the chord plus the layer."""
        seg = self.Lc_mm ** 2 * math.acos(self.r0_mm / self.Lc_mm) - self.r0_mm * self.l_mm
        return seg + 0.5 * math.pi * self.l_mm * float(self.R_mm(0.0))


def drum_chord_geometry(*, diameter_mm: float, bead_diameter_mm: float, omega_rpm: float, p_per_s: float,
                        scenario: str, theta_deg: float, r0_mm: float | None) -> DrumChord:
    """The canonical chord geometry; r0 = None fills half the drum's area (bed + layer).

    Half filling: ``L^2 acos(r0/L) - r0 sqrt(L^2 - r0^2) + (pi/2) l R_max = pi L^2 / 2``, the disc
    segment below the chord plus the semi-elliptic layer, solved for r0 (Brent).
    """
    if scenario not in ("a", "b"):
        raise RenderError(f"render_independent_drum: scenario = {scenario!r} must be 'a' or 'b'")
    L = diameter_mm / 2
    Lc = L - bead_diameter_mm / 2
    om = abs(omega_rpm) * 2 * math.pi / 60
    p_eff = p_per_s * (math.sqrt(math.sin(math.radians(theta_deg))) if scenario == "b" else 1.0)

    def fill_excess(r0: float) -> float:
        seg = L ** 2 * math.acos(r0 / L) - r0 * math.sqrt(L ** 2 - r0 ** 2)
        l = math.sqrt(max(Lc ** 2 - r0 ** 2, 0.0))
        return seg + 0.5 * math.pi * l * l * math.sqrt(om / (2 * p_eff)) - 0.5 * math.pi * L ** 2

    if r0_mm is None:
        r0_mm = brentq(fill_excess, 0.0, 0.6 * Lc, xtol=1e-9)
    if not 0 <= r0_mm < 0.9 * Lc:
        raise RenderError(f"render_independent_drum: r0_mm = {r0_mm} must lie in [0, {0.9 * Lc:.1f})")
    return DrumChord(L, Lc, float(r0_mm), theta_deg, om, p_eff)


@numba.njit(cache=True)
def _turn_to_entry(r, ang, xe, ze, om, rem):
    """A bed centre at radius r and polar angle ang turning rigidly at om (rad/s) for rem seconds,
    stopped where its circle meets the interface at (xe, ze), if it gets there.

    Returns (x, z, time left, entered): the time left is 0 and entered False if it stays in the bed.
    """
    t_in = ((math.atan2(ze, xe) - ang) % (2.0 * math.pi)) / om
    if rem < t_in:
        ang += om * rem
        return r * math.cos(ang), r * math.sin(ang), 0.0, False
    return xe, ze, rem - t_in, True


@numba.njit(cache=True)
def _advance_drum(X, Z, dt, r0, theta, a, b):
    """Move centres exactly by dt through the bed (rigid rotation at b = |Omega|) and the layer.

    In the layer, (s, zeta) obey ds/dt = -a zeta, dzeta/dt = b s (a = 2 p_eff): a harmonic
    rotation along the ellipses a zeta^2 + b s^2 = b A^2 at angular rate sqrt(a b), solved in
    closed form. Entry (upper chord crossing of the bed circle) and exit (zeta back to 0 at s = -A)
    times are exact. X, Z (N,) float64 modified in place (canonical frame, omega > 0).
    """
    c = math.cos(theta)
    sn = math.sin(theta)
    fx = r0 * sn
    fz = -r0 * c
    we = math.sqrt(a * b)
    k = math.sqrt(a / b)
    for i in range(X.shape[0]):
        x = X[i]
        z = Z[i]
        rem = dt
        layer = (-x * sn + z * c + r0) > 0.0
        for _ in range(16):
            if rem <= 0.0:
                break
            if layer:
                s = x * c + z * sn
                zeta = max(-x * sn + z * c + r0, 0.0)
                A = math.sqrt(s * s + k * k * zeta * zeta)
                phi = math.atan2(k * zeta, s)
                t_exit = (math.pi - phi) / we
                if rem < t_exit:
                    phi += we * rem
                    rem = 0.0
                else:
                    phi = math.pi
                    rem -= t_exit
                    layer = False
                s = A * math.cos(phi)
                zeta = A / k * math.sin(phi) if layer else 0.0
                x = fx + s * c - zeta * sn
                z = fz + s * sn + zeta * c
            else:
                r = math.sqrt(x * x + z * z)
                ang = math.atan2(z, x)
                if r <= r0:  # cannot happen for centres below the chord; rotate regardless
                    ang += b * rem
                    x, z, rem = r * math.cos(ang), r * math.sin(ang), 0.0
                    continue
                s_in = math.sqrt(r * r - r0 * r0)
                x, z, rem, layer = _turn_to_entry(r, ang, fx + s_in * c, fz + s_in * sn, b, rem)
        X[i] = x
        Z[i] = z


def advance_drum_beads(geom: DrumChord | DrumArc, X_mm: np.ndarray, Z_mm: np.ndarray,
                       dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions after dt_s of centres at (X_mm, Z_mm), canonical frame. Returns new arrays.

    Chord: closed form (exact). Arc: exact streamlines, time along them to round-off
    (see :func:`_advance_arc`).
    """
    X = np.array(X_mm, dtype=np.float64, copy=True)
    Z = np.array(Z_mm, dtype=np.float64, copy=True)
    _advance_in_place(geom, X, Z, float(dt_s))
    return X, Z


def _advance_in_place(geom: DrumChord | DrumArc, X: np.ndarray, Z: np.ndarray, dt_s: float) -> None:
    """Move centres X, Z (N,) float64 in place by dt_s with the geometry's flow."""
    if isinstance(geom, DrumArc):
        _advance_arc(X, Z, dt_s, geom.r0_mm, math.radians(geom.theta_deg), geom.arc_radius_mm,
                     geom.omega_per_s, geom.p_per_s, geom.scenario == "b", _GL_NODES, _GL_WEIGHTS)
    else:
        _advance_drum(X, Z, dt_s, geom.r0_mm, math.radians(geom.theta_deg), 2 * geom.p_eff_per_s,
                      geom.omega_per_s)


# ------------------------------------------------------------------------------ drum: curved interface

_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(5)


def _lens_area(r1: float, r2: float, c: float) -> float:
    """Area (mm^2) of the intersection of two discs of radii r1, r2 whose centres are c apart."""
    if c >= r1 + r2:
        return 0.0
    if c <= abs(r1 - r2):
        return math.pi * min(r1, r2) ** 2
    # half the common chord, and each centre's signed distance to it: two circular segments
    # r^2 a - hc d with a = atan2(hc, d) (not acos, which loses digits for a nearly flat arc)
    hc = math.sqrt((-c + r1 + r2) * (c + r1 - r2) * (c - r1 + r2) * (c + r1 + r2)) / (2 * c)
    d1 = (c * c + r1 * r1 - r2 * r2) / (2 * c)
    d2 = c - d1
    return r1 * r1 * math.atan2(hc, d1) - hc * d1 + r2 * r2 * math.atan2(hc, d2) - hc * d2


@dataclass(frozen=True)
class DrumArc:
    """A drum whose static/flowing interface is a circular arc, in the canonical frame (omega > 0).

    The arc has radius ``Ra`` and its centre ``C = (Ra - r0) n`` on the line through the drum axis
    along ``n = (-sin th_m, cos th_m)``: the arc's middle M = -r0 n is r0 below the axis, its slope
    there is th_m (``theta_deg``), and its sag points down (centre above), so the slope
    ``theta = th_m + phi`` grows towards the top point P and falls towards the bottom point Q.
    Natural (polar) coordinates about C: ``psi`` the polar angle, ``phi = psi - (th_m - pi/2)`` (0 at
    M, uphill positive), ``s = Ra phi`` the arc length along the interface and ``zeta = Ra - |x - C|``
    the height above it along its normal. With ``c = Ra - r0``, the interface point at phi lies
    ``|x_i|^2 = c^2 + Ra^2 - 2 Ra c cos(phi)`` from the axis, so eq. 6 integrates to
    ``q = (|Omega|/2)(L_c^2 - |x_i|^2) = |Omega| Ra c (cos phi - cos phi_max)`` (P, Q at
    ``|x_i| = L_c = L - d/2``, the centres' wall). The layer ``0 < zeta < R(phi)`` has
    ``q = p_eff(theta) R^2``, ``p_eff = p`` (scenario a) or ``p sqrt(sin theta)`` (b).

    Flow: the streamfunction ``Psi = -|Omega| |x|^2 / 2`` in the bed (rigid rotation) and
    ``Psi = -|Omega| |x_i(phi)|^2 / 2 - p_eff(phi) zeta^2`` in the layer (continuous at the
    interface, so is the normal velocity), with ``u_psi = -dPsi/dr = -2 p_eff zeta`` (downhill, mean
    p_eff R, flux p_eff R^2 through every radial line) and
    ``u_r = (1/r) dPsi/dpsi = (1/r) [|Omega| Ra (C_x sin psi - C_z cos psi) - p_eff'(psi) zeta^2]``
    from continuity. The free surface is the streamline ``Psi = -|Omega| L_c^2 / 2``. A centre that
    turns with the bed on the circle |x| = rho (|r0| < rho <= L_c) enters the layer at
    ``phi = +phi_rho`` (``cos phi_rho = (c^2 + Ra^2 - rho^2) / (2 Ra c)``), follows
    ``zeta^2 = |Omega| Ra c (cos phi - cos phi_rho) / p_eff(phi)`` down to ``phi = -phi_rho`` and
    returns to the same bed circle: beads are exchanged between bed and layer, never created.
    """

    L_mm: float
    Lc_mm: float
    r0_mm: float
    theta_deg: float       # slope at the arc's middle M
    omega_per_s: float     # |Omega|
    p_per_s: float
    scenario: str
    arc_radius_mm: float

    @property
    def c_mm(self) -> float:
        """Distance from the drum axis to the arc's centre."""
        return self.arc_radius_mm - self.r0_mm

    @property
    def centre_mm(self) -> tuple[float, float]:
        th = math.radians(self.theta_deg)
        return -self.c_mm * math.sin(th), self.c_mm * math.cos(th)

    @property
    def phi_max(self) -> float:
        """Half the arc's opening angle (rad) between the centres' wall points Q and P."""
        # 1 - cos(phi_max) = (L_c^2 - r0^2) / (2 Ra c), in the half-angle form that keeps its digits
        return 2 * math.asin(math.sqrt((self.Lc_mm ** 2 - self.r0_mm ** 2) / (4 * self.arc_radius_mm * self.c_mm)))

    @property
    def l_mm(self) -> float:
        """Half the interface's length (arc length from M to P or Q)."""
        return self.arc_radius_mm * self.phi_max

    def p_eff_per_s(self, phi: np.ndarray) -> np.ndarray:
        """Closure coefficient at arc angle phi (rad): p or p sqrt(sin theta), theta = th_m + phi."""
        phi = np.asarray(phi, dtype=np.float64)
        if self.scenario == "a":
            return np.full_like(phi, self.p_per_s)
        return self.p_per_s * np.sqrt(np.sin(math.radians(self.theta_deg) + phi))

    def R_mm(self, s_mm: np.ndarray) -> np.ndarray:
        """Layer thickness along the normal at arc length s (NaN beyond the interface)."""
        phi = np.asarray(s_mm, dtype=np.float64) / self.arc_radius_mm
        inside = np.abs(phi) <= self.phi_max
        ph = np.clip(phi, -self.phi_max, self.phi_max)
        pm = self.phi_max
        q = (self.omega_per_s * self.arc_radius_mm * self.c_mm
             * 2 * np.sin(0.5 * (pm + ph)) * np.sin(0.5 * (pm - ph)))  # cos(phi) - cos(phi_max)
        return np.where(inside, np.sqrt(np.maximum(q, 0.0) / self.p_eff_per_s(ph)), np.nan)

    def to_xz(self, s: np.ndarray, zeta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        Cx, Cz = self.centre_mm
        psi = math.radians(self.theta_deg) - 0.5 * math.pi + np.asarray(s) / self.arc_radius_mm
        r = self.arc_radius_mm - np.asarray(zeta)
        return Cx + r * np.cos(psi), Cz + r * np.sin(psi)

    def to_layer(self, X: np.ndarray, Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(s, zeta): arc length from M (uphill positive) and height above the interface."""
        Cx, Cz = self.centre_mm
        psi_m = math.radians(self.theta_deg) - 0.5 * math.pi
        dX, dZ = np.asarray(X) - Cx, np.asarray(Z) - Cz
        phi = (np.arctan2(dZ, dX) - psi_m + math.pi) % (2 * math.pi) - math.pi
        return self.arc_radius_mm * phi, self.arc_radius_mm - np.hypot(dX, dZ)

    def layer_area_mm2(self) -> float:
        """Area of the layer, int (Ra R - R^2/2) dphi, by 40-point Gauss-Legendre in chi.

        The substitution phi = phi_max cos(chi) removes the square-root ends, so the integrand is
        smooth and the quadrature converges spectrally (round-off level here).
        """
        x, w = np.polynomial.legendre.leggauss(40)
        chi = 0.5 * math.pi * (x + 1)
        phi = self.phi_max * np.cos(chi)
        R = self.R_mm(self.arc_radius_mm * phi)
        f = (self.arc_radius_mm * R - 0.5 * R * R) * self.phi_max * np.sin(chi)
        return float(0.5 * math.pi * np.sum(w * f))

    def bed_area_mm2(self, radius_mm: float) -> float:
        """Area of the disc of the given radius (about the axis) below the arc."""
        return math.pi * radius_mm ** 2 - _lens_area(radius_mm, self.arc_radius_mm, self.c_mm)

    def domain_area_mm2(self) -> float:
        """The centres' circulating domain: the bed within L_c plus the layer."""
        return self.bed_area_mm2(self.Lc_mm) + self.layer_area_mm2()


def drum_arc_geometry(*, diameter_mm: float, bead_diameter_mm: float, omega_rpm: float, p_per_s: float,
                      scenario: str, theta_deg: float, arc_radius_mm: float, r0_mm: float | None) -> DrumArc:
    """The canonical arc geometry; r0 = None fills half the drum's area (bed + layer).

    Half filling: ``pi L^2 - lens(L, Ra, c) + A_layer = pi L^2 / 2`` (the disc below the arc plus
    the layer, as for the chord), solved for r0 (Brent). The slope must stay in (5, 85) deg along
    the whole interface (scenario b needs sin theta > 0), else RenderError.
    """
    if scenario not in ("a", "b"):
        raise RenderError(f"render_independent_drum: scenario = {scenario!r} must be 'a' or 'b'")
    L = diameter_mm / 2
    Lc = L - bead_diameter_mm / 2
    if not arc_radius_mm >= L:
        raise RenderError(f"render_independent_drum: arc_radius_mm = {arc_radius_mm} must be >= the drum radius {L}")
    om = abs(omega_rpm) * 2 * math.pi / 60

    def make(r0: float) -> DrumArc:
        return DrumArc(L, Lc, float(r0), theta_deg, om, p_per_s, scenario, float(arc_radius_mm))

    def fill_excess(r0: float) -> float:
        g = make(r0)
        return g.bed_area_mm2(L) + g.layer_area_mm2() - 0.5 * math.pi * L ** 2

    def slopes_ok(r0: float) -> bool:
        half = math.degrees(make(r0).phi_max)
        return 5.0 < theta_deg - half and theta_deg + half < 85.0

    if r0_mm is None:
        lo, hi = -0.8 * Lc, 0.8 * Lc
        if not (slopes_ok(lo) and slopes_ok(hi) and fill_excess(lo) > 0 > fill_excess(hi)):
            raise RenderError(f"render_independent_drum: arc_radius_mm = {arc_radius_mm} with theta_deg = "
                             f"{theta_deg} cannot fill half the drum with slopes in (5, 85) deg")
        r0_mm = brentq(fill_excess, lo, hi, xtol=1e-9)
    if not -0.9 * Lc < r0_mm < 0.9 * Lc:
        raise RenderError(f"render_independent_drum: r0_mm = {r0_mm} must lie in (-{0.9 * Lc:.1f}, {0.9 * Lc:.1f})")
    if not slopes_ok(r0_mm):
        half = math.degrees(make(r0_mm).phi_max)
        raise RenderError(f"render_independent_drum: arc_radius_mm = {arc_radius_mm} gives slopes "
                         f"{theta_deg - half:.1f} to {theta_deg + half:.1f} deg, outside (5, 85)")
    return make(r0_mm)


@numba.njit(cache=True)
def _arc_p_eff(p, theta_m, phi, scen_b):
    """p_eff at the arc's polar angle phi: p (scenario a) or p sqrt(sin(theta_m + phi)) (b)."""
    return p * math.sqrt(math.sin(theta_m + phi)) if scen_b else p


@numba.njit(cache=True)
def _arc_streamline_point(chi, phi_r, Ra, c, om, p, theta_m, scen_b):
    """(phi, p_eff, zeta) on the layer streamline of bed radius rho (phi_rho = phi_r) at chi:
    phi = phi_r cos chi and zeta^2 = |Omega| Ra c G / p_eff, ``G = cos phi - cos phi_r =
    2 sin(phi_r cos^2(chi/2)) sin(phi_r sin^2(chi/2))`` (written as a product: no cancellation)."""
    phi = phi_r * math.cos(chi)
    pe = _arc_p_eff(p, theta_m, phi, scen_b)
    ch = math.cos(0.5 * chi)
    sh = math.sin(0.5 * chi)
    G = 2.0 * math.sin(phi_r * ch * ch) * math.sin(phi_r * sh * sh)
    return phi, pe, math.sqrt(om * Ra * c * G / pe)


@numba.njit(cache=True)
def _arc_dt_dchi(chi, phi_r, Ra, c, om, p, theta_m, scen_b):
    """dt/dchi along the layer streamline of bed radius rho (phi_rho = phi_r), phi = phi_r cos chi.

    From dpsi/dt = -2 p_eff zeta / (Ra - zeta) and zeta on the streamline
    (:func:`_arc_streamline_point`). zeta ~ sin chi at both ends, so dt/dchi is smooth and positive.
    """
    _, pe, zeta = _arc_streamline_point(chi, phi_r, Ra, c, om, p, theta_m, scen_b)
    return (Ra - zeta) * phi_r * math.sin(chi) / (2.0 * pe * zeta)


@numba.njit(cache=True)
def _arc_time(chi0, chi1, phi_r, Ra, c, om, p, theta_m, scen_b, xg, wg):
    """Time to go from chi0 to chi1 (chi0 <= chi1) on a layer streamline: composite Gauss-Legendre.

    Panels of at most 0.1 rad with the 5 nodes (xg, wg): order 10 per panel on an integrand
    analytic about 1 rad around the real axis (for slopes above 5 deg), so ~1e-16 relative.
    """
    n = 1 + int((chi1 - chi0) / 0.1)
    h = (chi1 - chi0) / n
    total = 0.0
    for k in range(n):
        a = chi0 + k * h
        for j in range(xg.shape[0]):
            total += wg[j] * _arc_dt_dchi(a + 0.5 * h * (xg[j] + 1.0), phi_r, Ra, c, om, p, theta_m, scen_b)
    return 0.5 * h * total


@numba.njit(cache=True)
def _arc_layer_step(chi0, rem, phi_r, Ra, c, om, p, theta_m, scen_b, xg, wg):
    """Advance chi from chi0 by the time rem; returns (chi1, time used).

    chi1 solves ``T(chi0, chi1) = rem`` by Newton's method safeguarded by bisection in
    [chi0, pi] (T from :func:`_arc_time`, dT/dchi1 = dt/dchi); if the exit chi = pi is reached
    first, returns (pi, T(chi0, pi)).
    """
    pi = math.pi
    f0 = _arc_dt_dchi(min(max(chi0, 1e-6), pi - 1e-6), phi_r, Ra, c, om, p, theta_m, scen_b)
    guess = chi0 + rem / f0
    if guess >= chi0 + 0.5 * (pi - chi0):
        t_exit = _arc_time(chi0, pi, phi_r, Ra, c, om, p, theta_m, scen_b, xg, wg)
        if rem >= t_exit:
            return pi, t_exit
    lo, hi = chi0, pi
    x = min(guess, 0.5 * (chi0 + pi))
    for _ in range(100):
        F = _arc_time(chi0, x, phi_r, Ra, c, om, p, theta_m, scen_b, xg, wg) - rem
        if F > 0.0:
            hi = x
        else:
            lo = x
        xn = x - F / _arc_dt_dchi(x, phi_r, Ra, c, om, p, theta_m, scen_b)
        if not (lo < xn < hi):
            xn = 0.5 * (lo + hi)
        if abs(xn - x) <= 1e-14 * (1.0 + x):
            x = xn
            break
        x = xn
    if x > pi - 1e-12:
        t_exit = _arc_time(chi0, pi, phi_r, Ra, c, om, p, theta_m, scen_b, xg, wg)
        if rem >= t_exit:
            return pi, t_exit
    return x, rem


@numba.njit(cache=True)
def _advance_arc(X, Z, dt, r0, theta_m, Ra, om, p, scen_b, xg, wg):
    """Move centres by dt through the bed (rigid rotation at om = |Omega|) and the arc's layer.

    Bed: exact rotation on the circle |x| = rho up to the entry point phi = +phi_rho (exact time).
    Layer: the bead keeps its streamline (its bed radius rho, from the conserved streamfunction),
    so zeta(phi) is exact; its progress chi (phi = phi_rho cos chi) in time comes from the
    Gauss-Legendre time integral inverted by Newton (:func:`_arc_layer_step`), to round-off. At
    chi = pi it returns to the bed at radius rho. X, Z (N,) float64 modified in place.
    """
    c = Ra - r0
    Cx = -c * math.sin(theta_m)
    Cz = c * math.cos(theta_m)
    psi_m = theta_m - 0.5 * math.pi
    two_pi = 2.0 * math.pi
    for i in range(X.shape[0]):
        x = X[i]
        z = Z[i]
        rem = dt
        layer = math.hypot(x - Cx, z - Cz) < Ra
        for _ in range(16):
            if rem <= 0.0:
                break
            if layer:
                dx = x - Cx
                dz = z - Cz
                zeta = max(Ra - math.hypot(dx, dz), 0.0)
                phi = (math.atan2(dz, dx) - psi_m + math.pi) % two_pi - math.pi
                pe = _arc_p_eff(p, theta_m, phi, scen_b)
                # cos(phi_rho) = cos(phi) - K, K = p_eff zeta^2 / (|Omega| Ra c); stable for small angles
                K = pe * zeta * zeta / (om * Ra * c)
                phi_r = 2.0 * math.asin(min(math.sqrt(math.sin(0.5 * phi) ** 2 + 0.5 * K), 1.0))
                if phi_r < 1e-9:  # on the interface at M, where the exchange vanishes
                    layer = False
                    continue
                chi = math.atan2(math.sqrt(max((phi_r - phi) * (phi_r + phi), 0.0)), phi)
                chi, used = _arc_layer_step(chi, rem, phi_r, Ra, c, om, p, theta_m, scen_b, xg, wg)
                rem -= used
                if chi >= math.pi:
                    phi = -phi_r
                    zeta = 0.0
                    layer = False
                    rem = max(rem, 0.0)
                else:
                    rem = 0.0
                    phi, _, zeta = _arc_streamline_point(chi, phi_r, Ra, c, om, p, theta_m, scen_b)
                x = Cx + (Ra - zeta) * math.cos(psi_m + phi)
                z = Cz + (Ra - zeta) * math.sin(psi_m + phi)
            else:
                r = math.hypot(x, z)
                ang = math.atan2(z, x)
                # 1 - cos(phi_in) = (r^2 - r0^2) / (2 Ra c)
                if r * r <= r0 * r0:  # the circle never meets the interface
                    ang += om * rem
                    x, z, rem = r * math.cos(ang), r * math.sin(ang), 0.0
                    continue
                phi_in = 2.0 * math.asin(min(math.sqrt((r * r - r0 * r0) / (4.0 * Ra * c)), 1.0))
                # entering, the layer branch starts it at chi = 0 of this streamline
                x, z, rem, layer = _turn_to_entry(r, ang, Cx + Ra * math.cos(psi_m + phi_in),
                                                  Cz + Ra * math.sin(psi_m + phi_in), om, rem)
        X[i] = x
        Z[i] = z


def _arc_truth_profiles(geom: DrumArc, X_mm: np.ndarray, bead_diameter_mm: float) -> dict:
    """Interface truth of an arc on a grid of X (canonical frame); see :func:`drum_truth_profiles`.

    H is the arc's lower branch ``C_z - sqrt(Ra^2 - (X - C_x)^2)`` between Q and P (the centres'
    wall points), phi from the polar angle about C, theta = th_m + phi, ``x = Ra (phi_max - phi)``
    the arc length from P, R along the radial (the normal) and ``q = (|Omega|/2)(L_c^2 - X^2 - H^2)``.
    """
    X = np.asarray(X_mm, dtype=np.float64)
    Ra, (Cx, Cz) = geom.arc_radius_mm, geom.centre_mm
    th_m = math.radians(geom.theta_deg)
    psi_m = th_m - 0.5 * math.pi
    with np.errstate(invalid="ignore"):
        psi = -np.arccos(np.clip((X - Cx) / Ra, -1.0, 1.0))
        phi = psi - psi_m
        on_arc = np.abs(phi) <= geom.phi_max
        H = np.where(on_arc, Cz + Ra * np.sin(psi), np.nan)
        phi = np.where(on_arc, phi, np.nan)
        s = Ra * phi
        R = geom.R_mm(s)
        q = np.where(on_arc, 0.5 * geom.omega_per_s * (geom.Lc_mm ** 2 - X ** 2 - H ** 2), np.nan)
    out = dict(X_mm=X, H_mm=H, R_mm=R, s_mm=s, x_mm=geom.l_mm - s, theta_deg=np.degrees(th_m + phi),
               q_mm2_per_s=q, p_eff_per_s=np.where(on_arc, geom.p_eff_per_s(np.nan_to_num(phi)), np.nan))
    return out | _free_surface_truth(geom, X, bead_diameter_mm)


def _drum_initial_packing(rng: np.random.Generator, geom: DrumChord | DrumArc, d: float, gap: float,
                          phi: float, d_min: float) -> np.ndarray:
    """Random centres filling bed + layer uniformly at volume fraction phi, relaxed to d_min.

    The domain is the disc of radius L_c below the interface plus the layer; after every sweep
    centres are projected back into it. Returns (N, 3): X, depth, Z (mm).
    """
    Lc, l = geom.Lc_mm, geom.l_mm
    n = int(round(phi * geom.domain_area_mm2() * gap / (BEAD_VOLUME * d ** 3)))
    pts = np.empty((0, 2))
    while len(pts) < n:
        cand = rng.uniform(-Lc, Lc, (2 * n, 2))
        pts = np.vstack([pts, cand[_in_drum_domain(geom, cand[:, 0], cand[:, 1])]])
    pos = np.column_stack([pts[:n, 0], rng.uniform(d / 2, gap - d / 2, n), pts[:n, 1]])

    def confine(p: np.ndarray) -> None:
        np.clip(p[:, 1], d / 2, gap - d / 2, out=p[:, 1])
        r = np.hypot(p[:, 0], p[:, 2])
        out = r > Lc
        p[out, 0] *= Lc / r[out]
        p[out, 2] *= Lc / r[out]
        s, zeta = geom.to_layer(p[:, 0], p[:, 2])
        R = np.nan_to_num(geom.R_mm(np.clip(s, -l, l)))
        above = zeta > R
        X, Z = geom.to_xz(s[above], R[above])
        p[above, 0], p[above, 2] = X, Z

    grid = _cell_grid(-Lc - d, Lc + d, -Lc - d, Lc + d, d, periodic=False)
    for frac in (0.7, 0.8, 0.88, 0.94, 1.0):
        _relax(pos, confine, frac * d_min, grid, 0.0, sweeps=40, mode=0, tol=1e-4 * d)
    _relax(pos, confine, d_min, grid, 0.0, sweeps=200, mode=0, tol=1e-3 * d)
    return pos


def _in_drum_domain(geom: DrumChord | DrumArc, X: np.ndarray, Z: np.ndarray) -> np.ndarray:
    """Inside the circulating domain: below the interface within L_c, or inside the layer."""
    s, zeta = geom.to_layer(X, Z)
    in_disc = np.hypot(X, Z) <= geom.Lc_mm
    with np.errstate(invalid="ignore"):
        in_layer = (zeta > 0) & (zeta < np.nan_to_num(geom.R_mm(s), nan=-1.0))
    return (in_disc & (zeta <= 0)) | in_layer


def drum_truth_profiles(geom: DrumChord | DrumArc, X_mm: np.ndarray, bead_diameter_mm: float) -> dict:
    """Interface truth on a grid of X (canonical frame), NaN where not defined.

    For a :class:`DrumArc` see :func:`_arc_truth_profiles` (same keys); for the chord:

    - ``H_mm``: the chord's height at X (within the chord's X range, centres' half length l);
    - ``S_mm``: the free surface above X: the curve chord + R(s) n, where single-valued in X
      (masked where it folds back near the lower wall);
    - ``S_top_mm``: the same offset by d/2 along the normal (the top of the beads' bodies);
    - ``R_mm``, ``s_mm``, ``x_mm = l - s`` (curvilinear, 0 at the top point P), ``theta_deg``,
      ``q_mm2_per_s = (|Omega|/2)(l^2 - s^2) = p_eff R^2`` at the interface point above X, and
      ``p_eff_per_s`` there.
    """
    if isinstance(geom, DrumArc):
        return _arc_truth_profiles(geom, X_mm, bead_diameter_mm)
    X = np.asarray(X_mm, dtype=np.float64)
    th = math.radians(geom.theta_deg)
    l = geom.l_mm
    H = (X * math.sin(th) - geom.r0_mm) / math.cos(th)
    s = X * math.cos(th) + H * math.sin(th)
    on_chord = np.abs(s) <= l
    H = np.where(on_chord, H, np.nan)
    s = np.where(on_chord, s, np.nan)
    R = geom.R_mm(s)
    out = dict(X_mm=X, H_mm=H, R_mm=R, s_mm=s, x_mm=l - s,
               theta_deg=np.where(on_chord, geom.theta_deg, np.nan),
               q_mm2_per_s=0.5 * geom.omega_per_s * (l ** 2 - s ** 2),
               p_eff_per_s=np.where(on_chord, geom.p_eff_per_s, np.nan))
    return out | _free_surface_truth(geom, X, bead_diameter_mm)


def _free_surface_truth(geom: DrumChord | DrumArc, X: np.ndarray, bead_diameter_mm: float) -> dict:
    """``S_mm`` (the free surface one R along the interface's normal) and ``S_top_mm`` (d/2 further)
    on the grid X, from the surface traced along the whole interface (s from -l to l): the branch
    where X grows with s, NaN where it folds back near the lower wall or lies outside."""
    ss = np.linspace(-geom.l_mm, geom.l_mm, 40001)
    out = {}
    for name, offset in (("S_mm", 0.0), ("S_top_mm", bead_diameter_mm / 2)):
        Xs, Zs = geom.to_xz(ss, geom.R_mm(ss) + offset)
        fold = np.flatnonzero(np.diff(Xs) <= 0)
        lo = fold.max() + 1 if fold.size else 0  # the branch where X grows with s
        valid = (X >= Xs[0]) & (X >= Xs[lo]) & (X <= Xs[-1])
        out[name] = np.where(valid, np.interp(X, Xs[lo:], Zs[lo:]), np.nan)
    return out


@dataclass(frozen=True)
class DrumView:
    """The camera on one half of the drum: pixel (col, row) centre at X = X0 + col px, Z = Z0 - row px.

    X, Z are in the image's gravity frame (after the mirror that turns omega < 0 into the
    canonical case); ``sign`` = +1, or -1 when canonical X = -X.
    """

    X0_mm: float
    Z0_mm: float
    pixel_size_mm: float
    width_px: int
    height_px: int
    sign: int

    @property
    def centre_px(self) -> tuple[float, float]:
        return -self.X0_mm / self.pixel_size_mm, self.Z0_mm / self.pixel_size_mm


def _drum_view(geom: DrumChord | DrumArc, half: str, sign: int, px: float, width_px: int, height_px: int,
               d: float) -> DrumView:
    """Frame one half of the drum: the rim just inside the outer edge, the layer centred vertically."""
    L = geom.L_mm
    w = (width_px - 1) * px
    X0 = -(L + 1.0) if half == "left" else L + 1.0 - w
    X = np.linspace(X0, X0 + w, 400)
    prof = drum_truth_profiles(geom, sign * X, d)
    z = np.concatenate([prof["H_mm"], prof["S_top_mm"]])
    z = z[np.isfinite(z)]
    if z.size == 0:
        raise RenderError("render_independent_drum: no layer in the chosen half")
    h = (height_px - 1) * px
    mid = 0.5 * (z.min() + z.max())
    Z0 = min(max(mid + h / 2, -L - 1.0 + h), L + 1.0)
    return DrumView(X0, Z0, px, width_px, height_px, sign)


def render_independent_drum(out_dir: Path, *, seed: int = 0, n_frames: int = 64, omega_rpm: float = 3.0,
                            p_per_s: float = 13.0, scenario: str = "a", half: str = "left",
                            r0_mm: float | None = None, theta_deg: float = 35.0, diameter_mm: float = 450.0,
                            gap_mm: float = 7.0, bead_diameter_mm: float = 3.0, fps: float = 250.0,
                            pixel_size_mm: float = 0.468, width_px: int = 480, height_px: int = 400,
                            phi: float = 0.55, noise: float = 2.0, shutter_s: float = 1e-3,
                            interface: str = "chord", arc_radius_mm: float = 600.0,
                            look: BeadLook = BeadLook(), camera: CameraModel = CameraModel(),
                            force: bool = False) -> Path:
    """Render a half-drum movie independently of drumflow's own renderer.

    Frame and signs of physics.md: origin on the drum axis, X right, Z up; for omega > 0 the drum
    turns so its right side rises and the layer flows down to the left (omega < 0 is the mirror
    image, X -> -X). The interface is a straight chord at distance r0 below the axis with slope
    theta (default r0: half the drum's area filled). The bed turns rigidly at Omega; the layer
    above the chord streams along it with ``v = 2 p_eff (zeta)``, zeta = z + R the height above the
    interface, and the flux ``q = p_eff R^2 = (|Omega|/2)(l^2 - s^2)`` (eq. 6 for a straight
    chord), p_eff = p (scenario a) or p sqrt(sin theta) (b): see :class:`DrumChord`. The flow is
    divergence-free with the normal velocity continuous at the chord, so a uniform packing stays
    uniform: beads enter the layer in the upper half, leave it in the lower half and circulate
    along closed paths, moved exactly (:func:`advance_drum_beads`). The packing is a disordered
    confined packing at volume fraction ``phi`` everywhere (layer included); layer beads shear past
    each other without overlap removal (the drum stage does not track beads). Inside the drum the
    back plate is dimly lit, the rim (L to L + 1.5 mm) brighter, outside dark.

    ``interface="arc"`` makes the interface a circular arc of radius ``arc_radius_mm`` through two
    wall points, sagging down, with slope ``theta_deg`` at its middle M (where its normal passes
    through the axis) and ``theta = theta_deg + s / arc_radius_mm`` along it (s the arc length from
    M, uphill positive): steeper towards P, gentler towards Q. The layer follows eq. 6 with
    ``q = p_eff(theta(s)) R^2`` and ``v = 2 p_eff zeta`` in polar coordinates about the arc's centre,
    the cross-stream velocity from continuity (a streamfunction, the free surface one of its
    streamlines): see :class:`DrumArc` and :func:`_advance_arc`. Then scenarios a and b differ.

    The view is ``width_px x height_px`` at ``pixel_size_mm``: for ``half="left"`` the image's left
    edge lies 1 mm outside the rim (right half: mirrored), vertically centred on the layer.

    Writes frames, ``scene.toml`` (kind "drum", ``[drum]`` diameter_mm, gap_mm, omega_rpm,
    centre_px = [COL, ROW] of the axis, which may lie outside the frame) and ``truth.h5``:
    ``/truth/`` X_mm, H_mm, S_mm, S_top_mm, R_mm, theta_deg, s_mm, x_mm, q_mm2_per_s on a 0.5 mm
    grid of X across the view (NaN where undefined; S is the top of the centres' region, the
    surface of the continuum with q = p_eff R^2; S_top adds d/2 along the normal); root attrs of
    the parameters, r0_mm, l_mm, R_max_mm, p_eff_per_s, centre_px. Returns ``out_dir``.

    Parameters
    ----------
    out_dir : Path
        The movie folder (created if needed).
    seed : int
        Random seed (packing, brightness, noise).
    n_frames : int
        Frames to render, >= 2.
    omega_rpm : float
        Rotation speed (rpm, signed: > 0 the right side rises), 0 < |omega_rpm| <= 30.
    p_per_s : float
        Flux coefficient p in q = p_eff R^2 (1/s), > 0.
    scenario : {"a", "b"}
        p_eff = p (a) or p sqrt(sin theta) (b).
    half : {"left", "right"}
        The half of the drum filmed.
    r0_mm : float or None
        Distance of the interface below the axis (mm; for the arc, at its middle M); None fills
        half the drum's area.
    theta_deg : float
        Slope of the chord, or of the arc at its middle (deg), in (0, 80).
    diameter_mm : float
        Drum diameter 2 L (mm), > 20 bead diameters.
    gap_mm : float
        Gap e between the plates (mm), in [d, 3 d).
    bead_diameter_mm : float
        Bead diameter d (mm).
    fps : float
        Frame rate (Hz), > 0.
    pixel_size_mm : float
        Size of one pixel on the glass (mm/px), > 0.
    width_px, height_px : int
        Frame size (px), >= 16 each.
    phi : float
        Volume fraction of the packing, layer included (1), in (0, 0.56].
    noise : float
        Camera read noise RMS (grey levels), >= 0.
    shutter_s : float
        Exposure time (s), in [0, 1 / fps).
    interface : {"chord", "arc"}
        A straight chord or a circular arc sagging down.
    arc_radius_mm : float
        Radius of the arc (mm), >= L; used with ``interface="arc"``.
    look : BeadLook
        How a bead looks (highlight sizes, amplitudes in grey levels).
    camera : CameraModel
        Sensor and lighting (bias, glare, illumination, shot noise, supersampling).
    force : bool
        Replace a movie already in ``out_dir``.

    Returns
    -------
    Path
        ``out_dir``, holding ``frames/``, ``scene.toml`` and ``truth.h5``.

    Raises
    ------
    RenderError
        If a parameter is out of range, the geometry cannot be built (no half filling, slopes
        outside (5, 85) deg for an arc), or ``out_dir`` already holds a movie and ``force`` is
        False.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     out = render_independent_drum(Path(tmp), n_frames=2, width_px=240, height_px=200)
    ...     sorted(p.name for p in Path(tmp).iterdir())
    ['frames', 'scene.toml', 'truth.h5']
    """
    for name, ok in (("n_frames", n_frames >= 2), ("omega_rpm", omega_rpm != 0 and abs(omega_rpm) <= 30),
                     ("p_per_s", p_per_s > 0), ("half", half in ("left", "right")),
                     ("theta_deg", 0 < theta_deg < 80), ("diameter_mm", diameter_mm > 20 * bead_diameter_mm),
                     ("gap_mm", bead_diameter_mm <= gap_mm < 3 * bead_diameter_mm), ("fps", fps > 0),
                     ("pixel_size_mm", pixel_size_mm > 0), ("width_px", width_px >= 16),
                     ("height_px", height_px >= 16), ("phi", 0 < phi <= 0.56), ("noise", noise >= 0),
                     ("shutter_s", 0 <= shutter_s < 1 / fps)):
        if not ok:
            raise RenderError(f"render_independent_drum: {name} = {locals()[name]!r} is out of range")
    out_dir = Path(out_dir)
    if interface not in ("chord", "arc"):
        raise RenderError(f"render_independent_drum: interface = {interface!r} must be 'chord' or 'arc'")
    if interface == "arc":
        geom = drum_arc_geometry(diameter_mm=diameter_mm, bead_diameter_mm=bead_diameter_mm,
                                 omega_rpm=omega_rpm, p_per_s=p_per_s, scenario=scenario,
                                 theta_deg=theta_deg, arc_radius_mm=arc_radius_mm, r0_mm=r0_mm)
    else:
        geom = drum_chord_geometry(diameter_mm=diameter_mm, bead_diameter_mm=bead_diameter_mm,
                                   omega_rpm=omega_rpm, p_per_s=p_per_s, scenario=scenario,
                                   theta_deg=theta_deg, r0_mm=r0_mm)
    frames_dir = _prepare_out_dir(out_dir, force)
    rng = np.random.default_rng(seed)
    d, px = bead_diameter_mm, pixel_size_mm
    sign = 1 if omega_rpm > 0 else -1
    view = _drum_view(geom, half, sign, px, width_px, height_px, d)
    pos = _drum_initial_packing(rng, geom, d, gap_mm, phi, 0.95 * d)
    X, Z = pos[:, 0].copy(), pos[:, 2].copy()
    depth = pos[:, 1]
    brightness = np.exp(look.brightness_sigma * rng.standard_normal(len(X)))
    hl_px, amp, body = _bead_shading(look, depth, brightness, d, gap_mm, px)
    back_first = np.argsort(-depth, kind="stable")
    disc_px = d / 2 / px
    edge_px = max(look.edge * d / px, 0.15)
    ss = camera.supersample
    background = _drum_background(view, geom.L_mm, ss)
    illum, glare = _illumination((height_px, width_px), camera)
    n_sub = 3
    dt = 1.0 / fps
    # (X, Z) is the state when frame k's exposure opens, at t = k / fps
    for k in range(n_frames):
        exposures = []
        Xs, Zs, t_prev = X.copy(), Z.copy(), 0.0
        for j in range(n_sub):
            t = (j + 0.5) / n_sub * shutter_s
            _advance_in_place(geom, Xs, Zs, t - t_prev)
            t_prev = t
            col = (sign * Xs - view.X0_mm) / px
            row = (view.Z0_mm - Zs) / px
            near = ((col > -disc_px - 1) & (col < width_px + disc_px) &
                    (row > -disc_px - 1) & (row < height_px + disc_px))
            exposures.append((col, row, back_first[near[back_first]], hl_px, amp, body))
        scene = _render_scene((height_px, width_px), background, exposures, look, camera, disc_px, edge_px)
        cv2.imwrite(str(frames_dir / f"frame_{k:05d}.png"), _expose(scene, illum, glare, noise, camera, rng))
        _advance_in_place(geom, X, Z, dt)

    X_grid = 0.5 * np.arange(math.ceil(view.X0_mm / 0.5 - 1e-9),
                             math.floor((view.X0_mm + (width_px - 1) * px) / 0.5 + 1e-9) + 1)
    prof = drum_truth_profiles(geom, sign * X_grid, d)
    prof["X_mm"] = X_grid
    if sign < 0:
        prof["theta_deg"] = -prof["theta_deg"]
    centre = view.centre_px
    units = dict(X_mm="mm", H_mm="mm", S_mm="mm", S_top_mm="mm", R_mm="mm", theta_deg="deg", s_mm="mm",
                 x_mm="mm", q_mm2_per_s="mm^2/s", p_eff_per_s="1/s")
    with _truth_file(out_dir / "truth.h5") as f:
        for name, data in prof.items():
            write(f, f"truth/{name}", data, units[name])
        f.attrs.update(_interface_attrs(geom, sign, px, view))
        f.attrs.update(dict(
            generator="synthetic.independent.render_independent_drum", seed=seed, n_frames=n_frames,
            omega_rpm=omega_rpm, p_per_s=p_per_s, scenario=scenario, half=half,
            r0_mm=geom.r0_mm, theta_deg=sign * theta_deg, diameter_mm=diameter_mm, gap_mm=gap_mm,
            bead_diameter_mm=d, fps=fps, pixel_size_mm=px, width_px=width_px, height_px=height_px, phi=phi,
            noise=noise, shutter_s=shutter_s, l_mm=geom.l_mm, L_centres_mm=geom.Lc_mm,
            R_max_mm=float(geom.R_mm(0.0)), centre_px=np.array(centre), n_beads=len(X),
            H_definition="H: boundary between the centres of the beads turning with the drum and of the flowing beads",
            S_definition="S: top of the bead centres' layer (q = p_eff R^2); S_top: S + d/2 along the normal"))
    _write_scene(out_dir, "drum", fps, px, d, {"diameter_mm": diameter_mm, "gap_mm": gap_mm,
                                               "omega_rpm": omega_rpm, "centre_px": list(centre)})
    return out_dir


def _interface_attrs(geom: DrumChord | DrumArc, sign: int, px: float, view: DrumView) -> dict:
    """Truth attrs that describe the interface (image frame: X mirrored when omega < 0).

    ``interface`` ("chord" or "arc"); ``p_eff_per_s`` (the chord's constant p_eff, or the arc's at
    its middle M; the arc's p_eff along the layer is the dataset /truth/p_eff_per_s); for an arc
    also ``arc_radius_mm``, ``arc_centre_mm`` = [X, Z] and ``arc_centre_px`` = [COL, ROW] of its
    centre, ``arc_phi_max_deg`` (half its opening between Q and P), ``theta_P_deg`` and
    ``theta_Q_deg`` (the slopes at its ends, signed like theta_deg).
    """
    if not isinstance(geom, DrumArc):
        return dict(interface="chord", p_eff_per_s=geom.p_eff_per_s)
    Cx, Cz = geom.centre_mm
    half = math.degrees(geom.phi_max)
    return dict(interface="arc", p_eff_per_s=float(geom.p_eff_per_s(0.0)), arc_radius_mm=geom.arc_radius_mm,
                arc_centre_mm=np.array([sign * Cx, Cz]),
                arc_centre_px=np.array([(sign * Cx - view.X0_mm) / px, (view.Z0_mm - Cz) / px]),
                arc_phi_max_deg=half, theta_P_deg=sign * (geom.theta_deg + half),
                theta_Q_deg=sign * (geom.theta_deg - half))


def _drum_background(view: DrumView, L: float, ss: int) -> np.ndarray:
    """Supersampled background: dim back plate inside the drum, a brighter rim ring, dark outside."""
    h, w = view.height_px * ss, view.width_px * ss
    jj, ii = np.mgrid[0:h, 0:w].astype(np.float64)
    X = view.X0_mm + ((ii + 0.5) / ss - 0.5) * view.pixel_size_mm
    Z = view.Z0_mm - ((jj + 0.5) / ss - 0.5) * view.pixel_size_mm
    r = np.hypot(X, Z)
    return np.where(r < L, 8.0, np.where(r < L + 1.5, 30.0, 1.0)).astype(np.float32)


# ------------------------------------------------------------------------------------- scoring


def score_slice_run(run, truth_h5: Path, *, match_px: float = 1.5, border_px: float = 4.0) -> dict:
    """Compare a ``drumflow run`` output on an independent slice movie with its truth.

    Parameters
    ----------
    run : Results
        The run's output as ``pipeline.load_results`` reads it: its ``features`` (frame, x_px,
        y_px), ``slice.attrs`` (the fitted parameters) and ``slice.profile`` (z_mm, z_mean_mm,
        vx_mm_per_s) are used.  The caller loads it, so that this renderer reads no output
        layout of the pipeline's.
    truth_h5 : Path
        The truth written by :func:`render_independent_slice`.

    Returns a dict: ``found`` (fraction of visible beads at least ``border_px`` inside the frame
    with a feature within ``match_px``), ``found_clean`` (the same for unclipped highlights),
    ``centroid_rms_px`` and ``centroid_median_px`` (feature to truth over matched, unclipped,
    visible beads), ``features_on_hidden`` (fraction of features nearest a bead whose centre is
    hidden, or further than match_px from any visible centre), the fitted parameters with
    ``*_error`` against the truth (theta against both ``theta_deg`` and ``theta_realised_deg``),
    and ``vx_rms_layer_mm_per_s`` (profile against the law over the layers inside -R < z < 0).
    """
    feats = {k: np.asarray(run.features[k]) for k in ("frame", "x_px", "y_px")}
    fit = dict(run.slice.attrs)
    prof = {k: np.asarray(run.slice.profile[k]) for k in ("z_mm", "z_mean_mm", "vx_mm_per_s")
            if k in run.slice.profile}
    with h5py.File(truth_h5, "r") as tru:
        beads = {k: tru["beads"][k][:] for k in tru["beads"]}
        t = dict(tru.attrs)
    w, h = int(t["width_px"]), int(t["height_px"])
    dists, n_vis, n_found, n_clean, n_clean_found, n_feat, n_feat_hidden = [], 0, 0, 0, 0, 0, 0
    for k in np.unique(beads["frame"]):
        fb = beads["frame"] == k
        ff = feats["frame"] == k
        fxy = np.column_stack([feats["x_px"][ff], feats["y_px"][ff]])
        txy = np.column_stack([beads["x_px"][fb], beads["y_px"][fb]])
        vis = beads["visible"][fb] == 1
        clean = vis & (beads["highlight_fraction"][fb] > 0.99)
        inner = ((txy[:, 0] >= border_px) & (txy[:, 0] <= w - 1 - border_px) &
                 (txy[:, 1] >= border_px) & (txy[:, 1] <= h - 1 - border_px))
        if len(fxy):
            d_t, _ = cKDTree(fxy).query(txy)
            d_f, j_f = cKDTree(txy).query(fxy)
        else:
            d_t, d_f, j_f = np.full(len(txy), np.inf), np.empty(0), np.empty(0, int)
        n_vis += int((vis & inner).sum())
        n_found += int((vis & inner & (d_t < match_px)).sum())
        n_clean += int((clean & inner).sum())
        n_clean_found += int((clean & inner & (d_t < match_px)).sum())
        dists.append(d_t[clean & inner & (d_t < match_px)])
        n_feat += len(fxy)
        n_feat_hidden += int(((d_f >= match_px) | ~vis[j_f]).sum())
    dist = np.concatenate(dists) if dists else np.empty(0)
    law = dict(gamma_dot_per_s=t["gamma_dot_per_s"], R_mm=t["R_mm"], lambda_creep_mm=t["lambda_creep_mm"],
               v_creep_mm_per_s=t["v_creep_mm_per_s"])
    # a layer's mean velocity belongs at the mean height of its tracks (z_mean_mm), not at its centre
    z_at = prof["z_mean_mm"] if "z_mean_mm" in prof else prof["z_mm"]
    layer = (z_at > -t["R_mm"]) & (z_at < 0)
    resid = prof["vx_mm_per_s"][layer] - slice_velocity_mm_per_s(z_at[layer], **law)
    return dict(
        found=n_found / max(n_vis, 1), found_clean=n_clean_found / max(n_clean, 1),
        centroid_rms_px=float(np.sqrt(np.mean(dist ** 2))) if dist.size else float("nan"),
        centroid_median_px=float(np.median(dist)) if dist.size else float("nan"),
        features_on_hidden=n_feat_hidden / max(n_feat, 1),
        theta_deg=fit["theta_deg"], theta_error_deg=fit["theta_deg"] - t["theta_deg"],
        theta_error_vs_realised_deg=fit["theta_deg"] - t["theta_realised_deg"],
        flow_direction_ok=int(fit["flow_direction"]) == int(t["flow_direction"]),
        gamma_dot_per_s=fit["gamma_dot_per_s"],
        gamma_dot_rel_error=fit["gamma_dot_per_s"] / t["gamma_dot_per_s"] - 1,
        R_mm=fit["R_mm"], R_error_mm=fit["R_mm"] - t["R_mm"],
        lambda_creep_mm=fit["lambda_creep_mm"],
        lambda_rel_error=fit["lambda_creep_mm"] / t["lambda_creep_mm"] - 1,
        vx_rms_layer_mm_per_s=float(np.sqrt(np.mean(resid ** 2))) if resid.size else float("nan"),
    )


def score_drum_run(run, truth_h5: Path) -> dict:
    """Compare a ``drumflow run`` output on an independent half-drum movie with its truth.

    ``run`` is the output as ``pipeline.load_results`` reads it: its ``interfaces`` (X_mm, H_mm,
    S_mm), ``curvilinear`` (X_mm, R_mm) and ``closures.attrs`` are used; ``truth_h5`` is the truth
    written by :func:`render_independent_drum`.  H and S are scored over the central 80 % (in X) of
    the part of the layer where both the run and the truth define them; R likewise at the run's
    points.  Returns RMS errors (mm), mean offsets (run - truth), ``p_a_rel_error`` and
    ``p_b_rel_error`` against the p each closure should find (chord: p_eff and
    p_eff / sqrt(sin theta), both exact; arc: only the rendered scenario's, p, the other NaN),
    ``p_rel_error`` (the rendered scenario's), the run's ``best``, ``best_expected`` ("undecided"
    for a chord, whose constant slope cannot tell a from b; the scenario for an arc) and
    ``best_ok``.
    """
    ri = {k: np.asarray(run.interfaces[k]) for k in ("X_mm", "H_mm", "S_mm")}
    rc = {k: np.asarray(run.curvilinear[k]) for k in ("X_mm", "R_mm")}
    clo = dict(run.closures.attrs) if run.closures is not None else {}
    with h5py.File(truth_h5, "r") as tru:
        tr = {k: tru["truth"][k][:] for k in tru["truth"]}
        t = dict(tru.attrs)

    def truth_at(name: str, X: np.ndarray) -> np.ndarray:
        ok = np.isfinite(tr[name])
        return np.interp(X, tr["X_mm"][ok], tr[name][ok], left=np.nan, right=np.nan)

    def central(X: np.ndarray, valid: np.ndarray) -> np.ndarray:
        if not valid.any():
            return valid
        lo, hi = X[valid].min(), X[valid].max()
        return valid & (X >= lo + 0.1 * (hi - lo)) & (X <= hi - 0.1 * (hi - lo))

    out: dict = {}
    for name, X, val in (("H", ri["X_mm"], ri["H_mm"]), ("S", ri["X_mm"], ri["S_mm"]),
                         ("R", rc["X_mm"], rc["R_mm"])):
        ref = truth_at(f"{name}_mm", X)
        sel = central(X, np.isfinite(val) & np.isfinite(ref) & np.isfinite(truth_at("R_mm", X)))
        err = val[sel] - ref[sel]
        out[f"{name}_rms_mm"] = float(np.sqrt(np.mean(err ** 2))) if err.size else float("nan")
        out[f"{name}_offset_mm"] = float(np.mean(err)) if err.size else float("nan")
        out[f"{name}_points"] = int(sel.sum())
    scenario = str(t["scenario"])
    if str(t.get("interface", "chord")) == "arc":
        p_true = {k: float(t["p_per_s"]) if k == scenario else float("nan") for k in "ab"}
        expected = scenario
    else:
        p_eff = float(t["p_eff_per_s"])
        p_true = {"a": p_eff, "b": p_eff / math.sqrt(math.sin(math.radians(abs(float(t["theta_deg"])))))}
        expected = "undecided"
    for k in "ab":
        if f"p_{k}_per_s" in clo:
            out[f"p_{k}_per_s"] = float(clo[f"p_{k}_per_s"])
            out[f"p_{k}_rel_error"] = float(clo[f"p_{k}_per_s"]) / p_true[k] - 1
    if f"p_{scenario}_rel_error" in out:
        out["p_rel_error"] = out[f"p_{scenario}_rel_error"]
    if "best" in clo:
        out["best"] = str(clo["best"])
        out["best_expected"] = expected
        out["best_ok"] = out["best"] == expected
    return out


# ------------------------------------------------------------------------------------------- CLI


def main(argv: list[str] | None = None) -> int:
    """Render or score independent movies.

    ``python -m synthetic.independent {slice,drum} OUT_DIR [--seed N] [--frames N] [--force] [--set K=V]``
    renders.  To score a run against the truth, load it with ``pipeline.load_results`` and pass it
    to :func:`score_slice_run` or :func:`score_drum_run`.
    """
    ap = argparse.ArgumentParser(prog="python -m synthetic.independent", description=main.__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("kind", choices=["slice", "drum"])
    ap.add_argument("paths", type=Path, nargs=1, help="OUT_DIR")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=None)
    ap.add_argument("--force", action="store_true")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="another keyword argument, e.g. --set theta_deg=40 --set half=right")
    args = ap.parse_args(argv)
    kw: dict = {"seed": args.seed, "force": args.force}
    if args.frames is not None:
        kw["n_frames"] = args.frames
    for item in args.set:
        key, _, raw = item.partition("=")
        try:
            kw[key] = int(raw) if raw.lstrip("+-").isdigit() else float(raw)
        except ValueError:
            kw[key] = raw
    render = render_independent_slice if args.kind == "slice" else render_independent_drum
    try:
        out = render(args.paths[0], **kw)
    except (RenderError, TypeError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
