"""Profiles across the layer: velocity and volume fraction in layers one bead diameter wide.

Each layer is a strip z_lo < z < z_hi of the rotated frame clipped to the part of the frame it
crosses.  Per layer: the mean v_x with its 99 % confidence interval, the fluctuation RMS, the mean
v_z and v_x^2, the number of track windows; and the volume fraction of the visible bead centres,
rho_view = (beads per frame) (pi d^3 / 6) / (layer area in view x gap), corrected by the porthole
factor: rho = k rho_view.

z = 0 is the free surface: d/2 above the height where the density of bead centres falls to half its
mean in the flowing layer (:func:`free_surface`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import stdtrit


def polygon_width(poly: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Width in x (mm) of a convex polygon (m, 2) at each height ``z`` (k,): 0 outside it."""
    a, b = poly, np.roll(poly, -1, axis=0)
    za, zb = a[:, 1][None, :], b[:, 1][None, :]
    zz = np.asarray(z, float)[:, None]
    crosses = (np.minimum(za, zb) <= zz) & (zz <= np.maximum(za, zb)) & (za != zb)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = a[:, 0] + (zz - za) / (zb - za) * (b[:, 0] - a[:, 0])
    lo = np.where(crosses, x, np.inf).min(1)
    hi = np.where(crosses, x, -np.inf).max(1)
    return np.where(np.isfinite(lo) & np.isfinite(hi), np.maximum(hi - lo, 0.0), 0.0)


def strip_areas(poly: np.ndarray, edges: np.ndarray) -> np.ndarray:
    """Area in view (mm^2) of each strip between consecutive ``edges`` (ascending z).

    The width of a convex polygon is linear in z between its corners' heights (it may jump at a
    horizontal side), so between consecutive levels of the edges and the corners' heights the
    midpoint rule is exact.
    """
    edges = np.asarray(edges, float)
    levels = np.union1d(edges, poly[:, 1][(poly[:, 1] > edges[0]) & (poly[:, 1] < edges[-1])])
    w_mid = polygon_width(poly, 0.5 * (levels[1:] + levels[:-1]))
    below = np.concatenate([[0.0], np.cumsum(w_mid * np.diff(levels))])
    return np.diff(np.interp(edges, levels, below))


def centre_density(z_mm: np.ndarray, n_frames: int, poly: np.ndarray, d_mm: float, *,
                   step_mm: float | None = None, sigma_mm: float | None = None,
                   z_range_mm: tuple[float, float] | None = None,
                   weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Number density of bead centres per frame (1/mm^2) against z, Gaussian-smoothed.

    Parameters
    ----------
    z_mm : (n,) heights of the centres (mm), all frames together.
    n_frames : frames the centres come from.
    poly : (m, 2) the view polygon (x, z) in mm; the density is per area in view.
    d_mm : bead diameter; the defaults are bins of d/8 smoothed over sigma = d/2.
    step_mm, sigma_mm : bin width and smoothing (mm).
    z_range_mm : (lo, hi) the heights to cover (default: the view's).
    weights : (n,) counts per entry (e.g. a histogram's), default 1.

    Returns
    -------
    z_grid : (k,) bin centres (mm), dens : (k,) centres per mm^2 per frame (NaN where no area in view)
    """
    step = step_mm or d_mm / 8
    sigma = (sigma_mm or d_mm / 2) / step
    lo, hi = z_range_mm if z_range_mm is not None else (poly[:, 1].min(), poly[:, 1].max())
    edges = np.arange(lo, hi + step, step)
    counts, _ = np.histogram(z_mm, edges, weights=weights)
    area = strip_areas(poly, edges)
    half = int(math.ceil(4 * sigma))
    kern = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma) ** 2)
    num = np.convolve(counts.astype(float), kern, "same")
    den = np.convolve(area, kern, "same")
    with np.errstate(invalid="ignore", divide="ignore"):
        dens = np.where(den > 1e-9 * step, num / den / max(n_frames, 1), np.nan)
    return (edges[:-1] + edges[1:]) / 2, dens


def _last_crossing(zg: np.ndarray, dn: np.ndarray, level: float) -> float:
    """Highest z where dn falls through ``level`` (linear interpolation between the two bins)."""
    i = np.flatnonzero(dn >= level)[-1]
    if i + 1 >= len(zg):
        return float(zg[i])
    f = (dn[i] - level) / (dn[i] - dn[i + 1])
    return float(zg[i] + f * (zg[i + 1] - zg[i]))


def half_density_height(z_grid: np.ndarray, dens: np.ndarray, d_mm: float,
                        layer_mm: float | None = None) -> tuple[float, float]:
    """Highest height where the density falls to half its mean in the flowing layer.

    The mean is taken over the band ``layer_mm`` thick (3 d by default) ending d/2 below the
    crossing; crossing and mean are found together in three passes.

    Returns
    -------
    z_half : float (mm, the frame of z_grid); mean : float, the layer's mean density.
    """
    ok = np.isfinite(dens)
    if not ok.any() or np.nanmax(dens) <= 0:
        raise ValueError("no bead centres to find the free surface")
    zg, dn = z_grid[ok], dens[ok]
    band = max(layer_mm or 3 * d_mm, 2 * d_mm)
    z_half = zg[np.flatnonzero(dn > 0.2 * dn.max())[-1]]
    ref = dn.max()
    for _ in range(3):
        sel = (zg <= z_half - d_mm / 2) & (zg >= z_half - band)
        ref = dn[sel].mean() if sel.any() else dn.max()
        z_half = _last_crossing(zg, dn, 0.5 * ref)
    return z_half, float(ref)


def free_surface(z_mm: np.ndarray, n_frames: int, poly: np.ndarray, d_mm: float, *,
                 weights: np.ndarray | None = None, layer_mm: float | None = None) -> float:
    """Height of the free surface: d/2 above where the density of bead centres falls to half its
    mean in the flowing layer.

    Two resolutions.  A density smoothed over d/2 finds the crossing and the layer's mean without
    being fooled by the layering of beads; the crossing itself is then read from a density smoothed
    over only d/100 within d of it.  The fine pass matters at a sharp top edge: under a free
    surface the topmost beads form a dense sheet (as under any wall), and smoothing over d/2
    spreads that sheet upwards and puts the crossing up to ~0.6 mm too high.  Where the edge is
    smooth the two passes agree.

    Parameters
    ----------
    z_mm : (n,) heights of the visible centres (mm), all frames; weights : (n,) their counts.
    n_frames : frames they come from.  poly : (m, 2) view polygon (x, z) in mm.
    d_mm : bead diameter (mm).  layer_mm : band for the layer's mean (3 d by default).

    Returns
    -------
    float, the free surface height in the frame of ``z_mm`` (mm).
    """
    zg, dens = centre_density(z_mm, n_frames, poly, d_mm, weights=weights)
    z_coarse, ref = half_density_height(zg, dens, d_mm, layer_mm)
    zf, df = centre_density(z_mm, n_frames, poly, d_mm, step_mm=d_mm / 300, sigma_mm=d_mm / 100,
                            z_range_mm=(z_coarse - d_mm, z_coarse + d_mm), weights=weights)
    ok = np.isfinite(df)
    if not np.any(df[ok] >= 0.5 * ref):  # too few centres for the fine pass
        return z_coarse + d_mm / 2
    return _last_crossing(zf[ok], df[ok], 0.5 * ref) + d_mm / 2


@dataclass(frozen=True)
class Profile:
    """Layer-by-layer profile; every array (n_layers,), top layer first."""

    z_mm: np.ndarray
    z_mean_mm: np.ndarray      # mean height of the track windows in each layer (where the mean v_x is)
    vx_mm_per_s: np.ndarray
    vx_mm_per_s_ci99: np.ndarray
    vx_std_mm_per_s: np.ndarray
    vz_mm_per_s: np.ndarray
    vx2_mm2_per_s2: np.ndarray
    n: np.ndarray
    rho_view: np.ndarray
    rho: np.ndarray
    area_mm2: np.ndarray


def layer_edges(z_top_mm: float, z_bottom_mm: float, width_mm: float) -> np.ndarray:
    """Ascending layer edges from the bottom of the view up to the top layer containing z_top."""
    n_up = max(0, int(math.ceil(z_top_mm / width_mm)))
    n_down = int(math.ceil(-z_bottom_mm / width_mm))
    return np.arange(-n_down, n_up + 1) * width_mm


def velocity_profile(z_mm: np.ndarray, vx: np.ndarray, vz: np.ndarray, edges: np.ndarray) -> dict[str, np.ndarray]:
    """Per-layer statistics of track velocities (layers between ascending ``edges``)."""
    idx = np.digitize(z_mm, edges) - 1
    m = len(edges) - 1
    inside = (idx >= 0) & (idx < m)
    idx, vx, vz = idx[inside], vx[inside], vz[inside]
    n = np.bincount(idx, minlength=m)
    s1 = np.bincount(idx, weights=vx, minlength=m)
    s2 = np.bincount(idx, weights=vx * vx, minlength=m)
    sz = np.bincount(idx, weights=vz, minlength=m)
    szz = np.bincount(idx, weights=z_mm[inside], minlength=m)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / n
        var = np.maximum(s2 / n - mean ** 2, 0) * n / np.maximum(n - 1, 1)
        std = np.sqrt(var)
        tq = stdtrit(np.maximum(n - 1, 1), 0.995)  # Student's t quantile
        ci99 = np.where(n > 1, tq * std / np.sqrt(n), np.nan)
        return {"n": n, "vx": mean, "ci99": ci99, "std": std, "vz": sz / n, "vx2": s2 / n, "z": szz / n}


def volume_fraction(z_mm: np.ndarray, n_frames: int, poly: np.ndarray, edges: np.ndarray, d_mm: float,
                    gap_mm: float, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """rho_view per layer from visible centres (z of every located bead in ``n_frames`` frames;
    ``weights``: the count of each entry, e.g. a histogram cell's, default 1).

    Returns (rho_view, area_mm2), each (n_layers,).
    """
    counts, _ = np.histogram(z_mm, edges, weights=weights)
    area = strip_areas(poly, edges)
    vol = math.pi * d_mm ** 3 / 6
    with np.errstate(invalid="ignore", divide="ignore"):
        rho_view = np.where(area > 0, counts / max(n_frames, 1) * vol / (area * gap_mm), np.nan)
    return rho_view, area


def build_profile(track_z: np.ndarray, track_vx: np.ndarray, track_vz: np.ndarray, feature_z: np.ndarray,
                  n_frames: int, poly: np.ndarray, d_mm: float, gap_mm: float, layer_mm: float,
                  porthole, feature_weights: np.ndarray | None = None) -> Profile:
    """The layer profile from track velocities and feature positions (z from the free surface).

    ``porthole`` is a number k or a callable k(rho_view) (the "auto" factor).  ``feature_weights``
    counts each feature position (a bead-centre histogram's cells: memory stays that of the
    histogram, not of every bead of every frame).
    """
    edges = layer_edges(max(track_z.max(initial=0.0), feature_z.max(initial=0.0)), poly[:, 1].min(), layer_mm)
    vp = velocity_profile(track_z, track_vx, track_vz, edges)
    rho_view, area = volume_fraction(feature_z, n_frames, poly, edges, d_mm, gap_mm, feature_weights)
    k = porthole(rho_view) if callable(porthole) else float(porthole)
    keep = (area > 0.05 * np.nanmax(area)) & ((vp["n"] > 0) | (rho_view > 0))
    # top layer first, as the paper plots them
    order = np.flatnonzero(keep)[::-1]
    centres = (edges[:-1] + edges[1:]) / 2
    k_arr = np.broadcast_to(np.asarray(k, float), rho_view.shape)
    return Profile(centres[order], vp["z"][order], vp["vx"][order], vp["ci99"][order], vp["std"][order], vp["vz"][order],
                   vp["vx2"][order], vp["n"][order], rho_view[order], (k_arr * rho_view)[order], area[order])
