"""Slice fit: gamma_dot and R from the linear layer, lambda_creep from the creep below it.

The model (section IV of the paper): v_x = gamma_dot (z + R) + v_c in the flowing layer
(-R < z < 0) and v_x = v_c exp((z + R) / lambda) below it.  The fit works on the track velocities
themselves (one per track window), so the layer is resolved finer than one bead:

1. a first interface from the profile (where the linear part of the top layers reaches zero);
2. repeat until R stops moving: a straight-line least-squares fit of v_x against z over the tracks
   in -R + d/2 < z (away from the kink at the interface) gives gamma_dot and the intercept a; a
   weighted exponential fit of the trimmed layer means below -R (layers one d wide starting at the
   interface, down to the measurement floor: the first layer whose mean is below 3 standard errors)
   gives v_c and lambda; R = (a - v_c) / gamma_dot.

If the drum's rotation and axis are known, the bed's rigid-rotation velocity is subtracted from the
tracks below the interface before the creep fit, so the creep is measured in the drum's frame (the
layer's velocities stay lab-frame, as the paper measures them).  Intervals are 95 % (t quantiles,
delta method for R).

Each scalar also gets ``NAME_sys``, an estimate of its systematic error (:func:`systematics`): the
largest change of the scalar when an analysis choice the model leaves open is made the other
reasonable way (the layer fit's lower cut, the creep's top layer), and for R the free surface's
placement.  It is quoted beside the 95 % interval, not folded into it.

The closures of eqs. 11-12 are checked on the measured profile itself (:func:`layer_averages`):
<v> and <v^2> are depth averages over the flowing layer, -R < z < 0, weighted as the paper does
(eq. 3, <A> = (1/R) integral of A dz: uniform in z, rho taken as constant, as section IV argues; a
mean over the tracks would weigh by the density, <rho v>/<rho>), of the layer-mean velocities in
layers aligned on the interface; <v^2> is that of the mean profile, as eq. 12 is (the velocity
fluctuations are not in it).  The ratios <v>/(gamma_dot R/2) and <v^2>/(gamma_dot^2 R^2/3) are 1
for the paper's linear profile.  Their intervals come from a block jackknife over time that
refits gamma_dot and R each time (:func:`jackknife_ci95`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.special import chdtrc, stdtrit


@dataclass(frozen=True)
class SliceFit:
    gamma_dot_per_s: float
    gamma_dot_per_s_ci95: float
    R_mm: float
    R_mm_ci95: float
    lambda_creep_mm: float
    lambda_creep_mm_ci95: float
    v_creep_mm_per_s: float
    v_creep_mm_per_s_ci95: float
    creep_floor_mm_per_s: float
    creep_range_mm: tuple[float, float]
    layer_range_mm: tuple[float, float]
    n_layer_tracks: int
    gamma_dot_per_s_sys: float = 0.0
    R_mm_sys: float = 0.0
    lambda_creep_mm_sys: float = 0.0
    v_creep_mm_per_s_sys: float = 0.0
    v_mean_mm_per_s: float = math.nan
    v_mean_mm_per_s_ci95: float = math.nan
    v2_mean_mm2_per_s2: float = math.nan
    v2_mean_mm2_per_s2_ci95: float = math.nan
    v_mean_ratio: float = math.nan
    v_mean_ratio_ci95: float = math.nan
    v2_mean_ratio: float = math.nan
    v2_mean_ratio_ci95: float = math.nan
    v_mean_ratio_sys: float = math.nan
    v2_mean_ratio_sys: float = math.nan

    def systematics(self) -> dict[str, float]:
        """``NAME -> NAME_sys`` for the four fitted scalars (their units)."""
        return {n: float(getattr(self, n + "_sys")) for n in SYS_SCALARS}


SYS_SCALARS = ("gamma_dot_per_s", "R_mm", "lambda_creep_mm", "v_creep_mm_per_s")

SURFACE_SYS_D = 0.1
"""The free surface's placement systematic, in bead diameters: R is measured from the free
surface, so an error of its height is an error of R one for one.  On movies of
:mod:`synthetic.independent` the surface found from the density of detected centres sits
0.02-0.13 d above the true one (0.07-0.39 mm at d = 3 mm, mean ~0.06 d), as does R above its
truth; 0.1 d covers most of them."""


def line_fit(z: np.ndarray, v: np.ndarray) -> tuple[float, float, np.ndarray, int]:
    """Least squares v = b z + a; returns (b, a, covariance of (b, a), dof).

    The closed form about the mean height (centred sums, as stable as a QR solve for two
    parameters): the fit runs on every track window of a movie, dozens of times per fit.
    """
    if len(z) < 2 or np.ptp(z) <= 0:  # two points fix a line: first_interface fits two layer means of a thin layer
        raise ValueError(f"a straight line needs at least 2 tracks at different heights, got {len(z)}")
    z_mean, v_mean = float(z.mean()), float(v.mean())
    dz = z - z_mean
    b = float(np.sum(dz * (v - v_mean))) / float(np.sum(dz * dz))  # sums of products: no BLAS threads
    a = v_mean - b * z_mean
    dof = max(len(z) - 2, 1)
    resid = v - (b * z + a)
    s2 = float(np.sum(resid * resid)) / dof
    return float(b), float(a), s2 * line_normal_inverse(z), dof


def line_normal_inverse(z: np.ndarray) -> np.ndarray:
    """(A^T A)^-1 for the design A = [z, 1] of :func:`line_fit` (2 x 2), in closed form from the
    centred heights: [[1, -m], [-m, S / n + m^2]] / S with m the mean of z and S = sum (z - m)^2."""
    m = float(z.mean())
    dz = z - m
    S = float(np.sum(dz * dz))
    return np.array([[1.0, -m], [-m, S / len(z) + m * m]]) / S


def binned_means(z: np.ndarray, v: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Mean, standard error and count of v per bin, and the bins' mean z."""
    idx = np.digitize(z, edges) - 1
    m = len(edges) - 1
    ok = (idx >= 0) & (idx < m)
    idx, z, v = idx[ok], z[ok], v[ok]
    n = np.bincount(idx, minlength=m).astype(float)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(idx, weights=v, minlength=m) / n
        zm = np.bincount(idx, weights=z, minlength=m) / n
        var = np.bincount(idx, weights=v * v, minlength=m) / n - mean ** 2
        se = np.sqrt(np.maximum(var, 0) / np.maximum(n - 1, 1))
    return zm, mean, se, n


def trimmed_binned_means(z: np.ndarray, v: np.ndarray, edges: np.ndarray, cut: float = 0.1
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`binned_means`, with the mean of v trimmed by ``cut`` at each end per bin.

    The standard error is the Tukey-McLaughlin one: the winsorised standard deviation over
    (1 - 2 cut) sqrt(n).  Bins with fewer than five values get NaN.
    """
    idx = np.digitize(z, edges) - 1
    m = len(edges) - 1
    zm, mean, se = (np.full(m, np.nan) for _ in range(3))
    inside = (idx >= 0) & (idx < m)
    idx, z, v = idx[inside], z[inside], v[inside]
    n = np.bincount(idx, minlength=m).astype(float)
    # grouped by bin in one stable sort (a radix sort on 16-bit bin numbers)
    order = np.argsort(idx.astype(np.int16) if m < 2 ** 15 else idx, kind="stable")
    starts = np.concatenate([[0], np.cumsum(n)]).astype(int)
    v_grouped, z_grouped = v[order], z[order]
    for i in np.flatnonzero(n >= 5):
        vs = np.sort(v_grouped[starts[i]:starts[i + 1]])
        k = int(cut * vs.size)
        lo, hi = vs[k], vs[vs.size - 1 - k]
        mean[i] = vs[k:vs.size - k].mean()
        zm[i] = z_grouped[starts[i]:starts[i + 1]].mean()
        se[i] = np.clip(vs, lo, hi).std(ddof=1) / ((1 - 2 * k / vs.size) * math.sqrt(vs.size))
    return zm, mean, se, n


def creep_fit(z: np.ndarray, v: np.ndarray, R: float, d: float, top_mm: float = 0.0
              ) -> tuple[float, float, np.ndarray, float, tuple[float, float]]:
    """Weighted exponential fit v = v_c exp((z + R) / lambda) of the layer means below -R.

    The layer means are trimmed by 10 % at each end: a few mm/s of creep sit under track
    velocities whose spread is ten times larger and whose tails are not symmetric (beads of the
    flowing layer just above the interface, the odd wrong link), and a plain mean of them put
    lambda 20-26 % low on independently rendered movies (trimmed: within 5 %).

    ``top_mm`` lowers the top of the first layer below -R by that much (the layers start at
    -R - top_mm): :func:`systematics` uses it to see how much the choice of the creep's top matters.
    v_c stays the value at z = -R.

    Returns (v_c, lambda, covariance, floor, (z_lo, z_hi)).
    """
    if len(z) < 5:
        raise ValueError(f"{len(z)} tracks below the layer (z < -R = {-R:.3g} mm): too few to fit the creep")
    zmin = z.min()
    top = -R - top_mm
    edges = top - d * np.arange(max(int(math.ceil((top - zmin) / d)), 0) + 1)[::-1]
    if len(edges) < 3:
        raise ValueError("the view holds too little of the bed below the layer to fit the creep")
    zm, mean, se, n = trimmed_binned_means(z, v, edges)
    # from the interface down, stop at the first layer below the measurement floor
    order = np.arange(len(mean))[::-1]
    use = []
    floor = math.nan
    for i in order:
        if n[i] < 5 or not np.isfinite(mean[i]) or mean[i] < 3 * se[i]:
            floor = 3 * se[i] if np.isfinite(se[i]) else math.nan
            break
        use.append(i)
    if len(use) < 2:
        raise ValueError("the creep below the layer is under the measurement floor within two layers: no creep fit")
    use = np.array(use)
    zz, vv, ss = zm[use], mean[use], np.maximum(se[use], 1e-9)
    # a weighted straight line through log v (var(log v) = (se / v)^2), the weights re-taken from the
    # fitted curve once so that noisy low points do not weigh by their own scatter
    x = zz + R
    w = (vv / ss) ** 2
    for _ in range(2):
        A = np.stack([np.ones_like(x), x], 1)
        Aw = A * w[:, None]
        cov_ab = np.linalg.inv(A.T @ Aw)
        a, b = cov_ab @ (Aw.T @ np.log(vv))
        fitted = np.exp(a + b * x)
        w = (fitted / ss) ** 2
    resid = (np.log(vv) - (a + b * x)) * np.sqrt(w)
    dof = max(len(x) - 2, 1)
    cov_ab = cov_ab * max(float(resid @ resid) / dof, 1.0)  # scale by the reduced chi-square if > 1
    if b <= 0:
        raise ValueError("the velocity below the layer does not decay into the pile: no creep fit")
    vc, lam = math.exp(a), 1.0 / b
    # (v_c, lambda) covariance from (a, b) by the delta method
    J = np.array([[vc, 0.0], [0.0, -lam * lam]])
    cov = J @ cov_ab @ J.T
    p = (vc, lam)
    return float(p[0]), float(p[1]), cov, floor, (float(zz.min() - d / 2), float(zz.max() + d / 2))


BLOCKS = 20
"""Blocks of consecutive frames the layer fit's tracks are grouped in by :func:`block_line_cov`."""


def block_line_cov(z: np.ndarray, v: np.ndarray, t_frame: np.ndarray, b: float, a: float,
                   n_blocks: int = BLOCKS) -> tuple[np.ndarray, float]:
    """Covariance of the line fit v = b z + a with tracks correlated in time.

    A bead keeps its place, and part of its velocity's deviation, from one track window to the
    next, so the residuals of tracks close in time are correlated and the textbook covariance
    (independent tracks) is too small.  The movie's frames are cut into ``n_blocks`` blocks of
    consecutive frames; the fit's score per block, s_k = sum over its tracks of (z, 1) e (e the
    residual), is a series in time.  Its variance is taken about each block (the cluster-robust
    sandwich, bread (sum_k s_k s_k^T) bread) and widened for the correlation between blocks: each
    component's series is taken as AR(1) with its lag-one correlation r (corrected for the bias of
    a short series, as in :func:`halves_agree`), whose mean has f(G, r) times the variance of
    independent blocks (:func:`_mean_variance_factor`).  This is the analytic counterpart of a
    block bootstrap over time windows, for correlations longer than a block too.

    Returns (2 x 2 covariance of (b, a), the effective number of independent blocks G / f).
    """
    block = time_blocks(t_frame, len(z), n_blocks)
    e = v - (b * z + a)
    bread = line_normal_inverse(z)
    score = np.stack([np.bincount(block, weights=w, minlength=n_blocks) for w in (z * e, e)], 1)
    score = score[np.bincount(block, minlength=n_blocks) > 0]
    g = len(score)
    f = np.ones(2)
    if g >= 6:
        for j in range(2):
            s_j = score[:, j] - score[:, j].mean()
            den = float(s_j @ s_j)
            r_raw = float(s_j[1:] @ s_j[:-1]) / den if den > 0 else 0.0
            r = min(max((r_raw * g + 1) / (g - 3), 0.0), 0.95)
            f[j] = _mean_variance_factor(g, r)
    scale = np.sqrt(f)
    meat = (score.T @ score) * np.outer(scale, scale)
    return bread @ meat @ bread * (g / max(g - 1, 1)), g / float(f.max())


def first_interface(z: np.ndarray, v: np.ndarray, d: float) -> float:
    """A first R: where a line through the fast top layers reaches zero."""
    edges = np.arange(z.min(), z.max() + d, d)
    zm, mean, se, n = binned_means(z, v, edges)
    ok = (n >= 5) & np.isfinite(mean)
    if not ok.any():
        raise ValueError(f"no flowing layer: no layer one bead ({d:.3g} mm) thick holds 5 tracks")
    vmax = np.nanmax(mean[ok])
    if not vmax > 0:
        raise ValueError("no flowing layer: no layer moves along the mean flow direction")
    fast = ok & (mean > 0.3 * vmax)
    if fast.sum() < 2:
        raise ValueError("no flowing layer: fewer than two layers move faster than 30 % of the top speed")
    b, a, _, _ = line_fit(zm[fast], mean[fast])
    if b <= 0:
        raise ValueError("no flowing layer: the velocity does not decrease into the pile")
    return a / b


def fit_slice(z: np.ndarray, vx: np.ndarray, d: float, vx_rotation: np.ndarray | None = None,
              max_iter: int = 20, t_frame: np.ndarray | None = None, averages: bool = False) -> SliceFit:
    """Fit the layer and the creep from track velocities.

    Parameters
    ----------
    z : (n,) track heights from the free surface (mm)
    vx : (n,) track velocities along the flow (mm/s)
    d : bead diameter (mm)
    vx_rotation : (n,), optional
        The bed's rigid-rotation velocity along x at each track (mm/s), subtracted below the interface.
    t_frame : (n,), optional
        The first frame of each track window.  With it the layer's intervals allow for tracks
        that are correlated in time (:func:`block_line_cov`); without it they are independent.
    averages : bool
        Also measure <v>, <v^2> and their ratios to eqs. 11-12 on the measured profile
        (:func:`layer_average_fields`: a jackknife of 20 line refits, ~30 ms for 14 000 tracks); False,
        the default, leaves them NaN.
    """
    z, vx = np.asarray(z, float), np.asarray(vx, float)
    if len(z) < 10 or not (np.isfinite(z).all() and np.isfinite(vx).all()):
        raise ValueError(f"{len(z)} tracks with finite heights and velocities are needed, at least 10")
    g, a, cov_l, dof, layer, R, vc, lam, cov_c, floor, crange = converge_layer(z, vx, d, vx_rotation, max_iter)
    tq = stdtrit(dof, 0.975)
    if t_frame is not None:
        cov_b, n_eff = block_line_cov(z[layer], vx[layer], np.asarray(t_frame)[layer], g, a)
        if cov_b[0, 0] > cov_l[0, 0]:
            cov_l, tq = cov_b, stdtrit(max(n_eff - 1, 2.0), 0.975)
    var_g, var_a, cov_ga = cov_l[0, 0], cov_l[1, 1], cov_l[0, 1]
    vb_all = vx - (vx_rotation if vx_rotation is not None else 0.0)
    half_vc, half_lam = 1.96 * math.sqrt(cov_c[0, 0]), 1.96 * math.sqrt(cov_c[1, 1])
    if t_frame is not None:
        bed = z < -R
        half_vc, half_lam = np.fmax((half_vc, half_lam),
                                       creep_jackknife_ci95(z[bed], vb_all[bed], np.asarray(t_frame)[bed], R, d))
    var_vc = (half_vc / 1.96) ** 2
    num = a - vc
    var_R = (var_a + var_vc) / g ** 2 + num ** 2 / g ** 4 * var_g - 2 * num / g ** 3 * cov_ga
    sys = systematics(z, vx, vb_all, d, g, a, R, vc, lam)
    means = (layer_average_fields(z, vx, d, t_frame, g, R, vc,
                                  alternative_layers(z, vx, vb_all, d, g, a, R, vc)) if averages else {})
    return SliceFit(g, tq * math.sqrt(var_g), R, tq * math.sqrt(max(var_R, 0)), lam,
                    float(half_lam), vc, float(half_vc), floor, crange,
                    (float(-R + d / 2), float(z[layer].max())), int(layer.sum()), **sys, **means)


def converge_layer(z: np.ndarray, vx: np.ndarray, d: float, vx_rotation: np.ndarray | None = None,
                   max_iter: int = 20) -> tuple:
    """Iterate the layer and creep fits until R stops moving (steps 1-2 of the module docstring).

    Returns (gamma_dot, intercept a, line covariance, dof, layer mask, R, v_c, lambda, creep
    covariance, creep floor, creep range); ValueError when there is no flowing layer to fit.
    """
    R = first_interface(z, vx, d)
    for _ in range(max_iter):
        if not (math.isfinite(R) and R > 0):
            raise ValueError(f"no flowing layer: the interface depth R = {R:.3g} mm is not a positive depth")
        layer = z > -R + d / 2
        if layer.sum() < 10:
            raise ValueError("too few tracks in the flowing layer to fit gamma_dot")
        g, a, cov_l, dof = line_fit(z[layer], vx[layer])
        bed = z < -R
        vb = vx[bed] - (vx_rotation[bed] if vx_rotation is not None else 0.0)
        vc, lam, cov_c, floor, crange = creep_fit(z[bed], vb, R, d)
        if not g > 0:
            raise ValueError(f"no flowing layer: the shear rate fitted in the layer is {g:.3g} 1/s, not positive")
        R_new = (a - vc) / g
        converged = abs(R_new - R) < 1e-4
        R = R_new
        if converged:
            break
    return g, a, cov_l, dof, layer, R, vc, lam, cov_c, floor, crange


G_MM_PER_S2 = 9810.0
"""Gravity (mm/s^2), for the layer's Froude number."""

MIN_BIN_TRACKS = 5
"""Track windows a layer of :func:`layer_points` needs to give a point of the measured profile."""


def layer_points(z: np.ndarray, vx: np.ndarray, R: float, d: float) -> tuple[np.ndarray, np.ndarray]:
    """The measured profile inside the flowing layer: mean z and mean v_x of the track windows in
    round(R / d) layers of equal width between the interface -R and the free surface 0.

    Aligned on the interface, no layer straddles it (a layer holding creeping beads of the bed
    would bend the profile's lower end).  Layers with fewer than :data:`MIN_BIN_TRACKS` tracks are
    left out.  Returns (z_k, v_k), each (m,), ascending z, mm and mm/s.
    """
    n = max(1, int(round(R / d)))
    edges = np.linspace(-R, 0.0, n + 1)
    zm, mean, _, cnt = binned_means(z, vx, edges)
    ok = (cnt >= MIN_BIN_TRACKS) & np.isfinite(mean)
    return zm[ok], mean[ok]


def depth_averages(z_k: np.ndarray, v_k: np.ndarray, R: float) -> tuple[float, float]:
    """<v> and <v^2> = (1/R) integral over -R < z < 0 of v and v^2 (eq. 3, uniform in z).

    v(z) is the straight line through consecutive points (z_k, v_k) (ascending z), extended to -R
    and to 0 by the line through the two end points on each side (a single point: a constant).
    Both integrals are exact for that piecewise-linear v (for v^2 per segment h (a^2 + a b + b^2) / 3),
    so a linear profile gives exactly its own means: gamma_dot R / 2 + v_c, and so on.

    Examples
    --------
    >>> z = np.array([-10.5, -7.5, -4.5, -1.5]); v = 34.0 * (z + 12.0)
    >>> m, m2 = depth_averages(z, v, 12.0)
    >>> round(m / (34 * 12 / 2), 12), round(m2 / (34 ** 2 * 12 ** 2 / 3), 12)
    (1.0, 1.0)
    """
    z_k, v_k = np.asarray(z_k, float), np.asarray(v_k, float)
    if z_k.size == 0 or not R > 0:
        return math.nan, math.nan
    if z_k.size == 1:
        return float(v_k[0]), float(v_k[0] ** 2)

    def at(z0: float, i: int, j: int) -> float:
        return float(v_k[i] + (v_k[j] - v_k[i]) * (z0 - z_k[i]) / (z_k[j] - z_k[i]))

    zn = np.concatenate([[-R], z_k, [0.0]])
    vn = np.concatenate([[at(-R, 0, 1)], v_k, [at(0.0, -2, -1)]])
    h = np.diff(zn)
    a, b = vn[:-1], vn[1:]
    return float(np.sum(h * (a + b) / 2) / R), float(np.sum(h * (a * a + a * b + b * b) / 3) / R)


def layer_averages(z: np.ndarray, vx: np.ndarray, d: float, g: float, R: float) -> np.ndarray:
    """(4,): <v> (mm/s), <v^2> (mm^2/s^2), <v> / (g R / 2), <v^2> / (g^2 R^2 / 3) of track windows
    (z mm, vx mm/s) for a fit gamma_dot = g (1/s), R (mm)."""
    m, m2 = depth_averages(*layer_points(z, vx, R, d), R)
    return np.array([m, m2, m / (g * R / 2), m2 / (g * g * R * R / 3)])


def time_blocks(t_frame: np.ndarray | None, n: int, n_blocks: int = BLOCKS) -> np.ndarray:
    """(n,) block index of each track window: ``n_blocks`` blocks of consecutive frames, or, without
    frame times, of consecutive windows as stored."""
    if t_frame is None:
        return np.minimum(np.arange(n) * n_blocks // max(n, 1), n_blocks - 1)
    t = np.asarray(t_frame, float)
    span = max(float(t.max() - t.min()), 1.0)
    return np.minimum(((t - t.min()) / span * n_blocks).astype(int), n_blocks - 1)


def creep_jackknife_ci95(z: np.ndarray, v: np.ndarray, t_frame: np.ndarray, R: float, d: float,
                         n_blocks: int = BLOCKS) -> np.ndarray:
    """95 % half-widths of (v_c, lambda) from a jackknife over blocks of frames.

    Below the interface a bead creeps for many windows with nearly the same velocity, so the track
    windows of a layer are not independent and the creep fit's weights (the layer means' standard
    errors) make its interval too narrow (on independently rendered movies by 10-40 %).  The creep
    is refitted ``n_blocks`` times, each time without one block of consecutive frames
    (:func:`time_blocks`); the jackknife variance (G - 1)/G sum (p_k - mean p)^2 with Student's t
    of G - 1 degrees of freedom gives the half-widths.  NaN where fewer than three refits succeed.

    Parameters
    ----------
    z, v, t_frame : (n,) the bed's track windows: height (mm), velocity less the bed's rotation
        (mm/s), first frame
    R : layer thickness (mm); d : bead diameter (mm)

    Returns
    -------
    (2,) half-widths of v_c (mm/s) and lambda (mm)
    """
    block = time_blocks(t_frame, len(z), n_blocks)
    refits = []
    for k in np.unique(block):
        keep = block != k
        try:
            vc, lam, *_ = creep_fit(z[keep], v[keep], R, d)
        except ValueError:
            continue
        refits.append((vc, lam))
    if len(refits) < 3:
        return np.full(2, np.nan)
    p = np.array(refits)
    g = len(p)
    var = (g - 1) / g * ((p - p.mean(0)) ** 2).sum(0)
    return stdtrit(g - 1, 0.975) * np.sqrt(var)


def jackknife_ci95(z: np.ndarray, vx: np.ndarray, d: float, R: float, vc: float,
                   t_frame: np.ndarray | None, n_blocks: int = BLOCKS) -> np.ndarray:
    """95 % half-widths of :func:`layer_averages` by a delete-one-block jackknife over time.

    Each of ``n_blocks`` blocks of consecutive frames is left out in turn; gamma_dot and the
    intercept a are refitted on the layer's tracks (z > -R + d/2 of the full fit) and R = (a - v_c)
    / gamma_dot, with the creep velocity v_c at the interface kept at the full fit's (its error
    moves R by se(v_c) / gamma_dot, ~0.01 mm), then the averages; so the ratios' intervals hold
    the errors of gamma_dot and R with their correlation to the averages.  The leave-one-out
    estimates are taken as an AR(1) series (a bead's tracks span blocks), widening the variance by
    f(G, r) as :func:`block_line_cov` does; the quantile is Student's t on G / f - 1 degrees of
    freedom.  Returns (4,) half-widths in the units of :func:`layer_averages` (NaN when fewer than
    6 blocks fit).
    """
    block = time_blocks(t_frame, len(z), n_blocks)
    layer = z > -R + d / 2
    est = []
    for k in np.unique(block):
        keep = block != k
        try:
            g_k, a_k, _, _ = line_fit(z[keep & layer], vx[keep & layer])
        except ValueError:
            continue
        if g_k > 0:
            est.append(layer_averages(z[keep], vx[keep], d, g_k, (a_k - vc) / g_k))
    est = np.array(est)
    G = len(est)
    if G < 6:
        return np.full(4, math.nan)
    dev = est - est.mean(0)
    var = (G - 1) / G * np.sum(dev * dev, 0)
    f = np.ones(4)
    for j in range(4):
        den = float(dev[:, j] @ dev[:, j])
        r_raw = float(dev[1:, j] @ dev[:-1, j]) / den if den > 0 else 0.0
        f[j] = _mean_variance_factor(G, min(max((r_raw * G + 1) / (G - 3), 0.0), 0.95))
    return stdtrit(np.maximum(G / f - 1, 2.0), 0.975) * np.sqrt(var * f)


def layer_average_fields(z: np.ndarray, vx: np.ndarray, d: float, t_frame: np.ndarray | None, g: float,
                         R: float, vc: float,
                         alternatives: list[tuple[float, float]]) -> dict[str, float]:
    """The :class:`SliceFit` fields of eqs. 11-12: the averages and ratios (:func:`layer_averages`),
    their 95 % half-widths (:func:`jackknife_ci95`) and the ratios' systematics, the largest change
    of each ratio over the fit's alternative analysis choices (``alternatives``: (gamma_dot, R)
    pairs from :func:`alternative_layers`)."""
    vals = layer_averages(z, vx, d, g, R)
    ci = jackknife_ci95(z, vx, d, R, vc, t_frame)
    sys = np.zeros(2)
    for g2, R2 in alternatives:
        alt = layer_averages(z, vx, d, g2, R2)
        if np.all(np.isfinite(alt[2:])):
            sys = np.maximum(sys, np.abs(alt[2:] - vals[2:]))
    out = {n: float(v) for n, v in zip(AVERAGE_NAMES, vals)}
    out.update({n + "_ci95": float(c) for n, c in zip(AVERAGE_NAMES, ci)})
    out.update({"v_mean_ratio_sys": float(sys[0]), "v2_mean_ratio_sys": float(sys[1])})
    return out


AVERAGE_NAMES = ("v_mean_mm_per_s", "v2_mean_mm2_per_s2", "v_mean_ratio", "v2_mean_ratio")
"""The :class:`SliceFit` fields of eqs. 11-12 (each with ``_ci95``; the two ratios with ``_sys``)."""


def froude(v_mean_mm_per_s: float, R_mm: float, theta_deg: float) -> float:
    """The layer's Froude number <v>^2 / (g R cos theta) (g = 9810 mm/s^2; mm/s, mm, deg).

    Not the paper's Fr = Omega^2 D0 / (2 g) (section III), the drum's: this one compares the
    layer's own kinetic energy with its weight across it.

    Examples
    --------
    >>> round(froude(204.0, 12.0, 35.0), 3)
    0.432
    """
    return v_mean_mm_per_s ** 2 / (G_MM_PER_S2 * R_mm * math.cos(math.radians(theta_deg)))


def froude_ci95(v_mean: float, v_ci95: float, R: float, R_ci95: float, theta_deg: float, theta_ci95: float) -> float:
    """95 % half-width of :func:`froude` by the delta method, the three errors taken as independent
    (an overestimate: <v> and R are positively correlated and enter with opposite signs)."""
    fr = froude(v_mean, R, theta_deg)
    rel = math.hypot(2 * v_ci95 / v_mean, R_ci95 / R)
    return fr * math.hypot(rel, math.tan(math.radians(theta_deg)) * math.radians(theta_ci95))


def alternative_layers(z: np.ndarray, vx: np.ndarray, vx_bed: np.ndarray, d: float, g: float, a: float,
                       R: float, vc: float) -> list[tuple[float, float]]:
    """(gamma_dot, R) of the fit with each alternative analysis choice of :func:`systematics` that
    can be made: the layer fit's lower cut at -R + d, the creep's top layer d/2 lower."""
    out = []
    cut = z > -R + d
    if cut.sum() >= 10:
        g2, a2, _, _ = line_fit(z[cut], vx[cut])
        if g2 > 0:
            out.append((g2, (a2 - vc) / g2))
    bed = z < -R
    try:
        vc2, *_ = creep_fit(z[bed], vx_bed[bed], R, d, top_mm=d / 2)
        out.append((g, (a - vc2) / g))
    except ValueError:
        pass
    return out


def systematics(z: np.ndarray, vx: np.ndarray, vx_bed: np.ndarray, d: float, g: float, a: float, R: float,
                vc: float, lam: float) -> dict[str, float]:
    """The systematic error estimates ``NAME_sys`` of a converged slice fit (units of NAME).

    Two choices of the fit are not fixed by the model, and each is made the other reasonable way
    at the converged R:

    * the layer fit's lower cut, -R + d (instead of -R + d/2): tracks within a bead of the
      interface average the kink between the linear law and the creep over their height;
    * the creep's top layer, d/2 lower: the first layer below -R holds beads of both sides.

    NAME_sys is the largest change of NAME, and for R the quadrature sum of that and the free
    surface's placement (:data:`SURFACE_SYS_D` d).  A choice whose fit is not possible (too few
    tracks) adds nothing.

    Parameters
    ----------
    z, vx : (n,) track heights (mm, from the free surface) and velocities (mm/s).
    vx_bed : (n,) the velocities the creep is fitted to (drum rotation removed), mm/s.
    d : bead diameter (mm).  g, a, R, vc, lam : the converged fit (1/s, mm/s, mm, mm/s, mm).
    """
    dg = dR = dlam = dvc = 0.0
    cut = z > -R + d
    if cut.sum() >= 10:
        g2, a2, _, _ = line_fit(z[cut], vx[cut])
        if g2 > 0:
            dg, dR = abs(g2 - g), abs((a2 - vc) / g2 - R)
    bed = z < -R
    try:
        vc2, lam2, _, _, _ = creep_fit(z[bed], vx_bed[bed], R, d, top_mm=d / 2)
        dvc, dlam = abs(vc2 - vc), abs(lam2 - lam)
        dR = max(dR, abs((a - vc2) / g - R))
    except ValueError:
        pass
    return {"gamma_dot_per_s_sys": float(dg), "R_mm_sys": float(math.hypot(dR, SURFACE_SYS_D * d)),
            "lambda_creep_mm_sys": float(dlam), "v_creep_mm_per_s_sys": float(dvc)}


def _mean_variance_factor(n: int, r: float) -> float:
    """f with Var(mean of n points) = sigma^2 f / n for an AR(1) series of lag-one correlation r."""
    k = np.arange(1, n)
    return float(1 + 2 * np.sum((1 - k / n) * r ** k))


def halves_agree(z_mm: np.ndarray, vx_mm_per_s: np.ndarray, t_frame: np.ndarray, edges: np.ndarray,
                 n_frames: int, *, min_windows: int = 6, alpha: float = 0.01) -> tuple[bool, float]:
    """Do the first and second halves of the movie give the same velocity profile?

    The tracks of one bead in successive windows are correlated (it keeps its place and much of
    its velocity), so tracks are not independent samples.  Per layer the series of window means
    (the mean v_x of the layer's tracks in each window of frames) is taken as an AR(1) process
    whose lag-one correlation r is pooled over the layers (about each half's mean, corrected for
    the bias of short series).  A half of n windows then has Var(mean) = sigma^2 f(n, r) / n,
    with sigma^2 = sum (y - mean)^2 / (n - f) (the scatter about a mean of correlated points
    reads low).  Per layer (at least ``min_windows`` windows in each half) the difference of the
    halves over its error is a normal score; the sum of their squares is chi-square over layers.

    Parameters
    ----------
    z_mm, vx_mm_per_s, t_frame : (n,) per track window: height, velocity, first frame.
    edges : (m + 1,) ascending layer edges (mm).  n_frames : frames in the movie.

    Returns
    -------
    (agree at level alpha, p-value)
    """
    layer = np.digitize(z_mm, edges) - 1
    m = len(edges) - 1
    starts, window = np.unique(np.asarray(t_frame), return_inverse=True)
    inside = (layer >= 0) & (layer < m)
    cell = layer[inside] * len(starts) + window[inside]
    n = np.bincount(cell, minlength=m * len(starts)).reshape(m, len(starts))
    s1 = np.bincount(cell, weights=vx_mm_per_s[inside], minlength=m * len(starts)).reshape(m, len(starts))
    second = starts >= n_frames / 2
    num = den = 0.0
    series = []
    for k in range(m):
        have = n[k] > 0
        y, half = s1[k, have] / n[k, have], second[have]
        if (~half).sum() < min_windows or half.sum() < min_windows:
            continue
        dev = y - np.where(half, y[half].mean(), y[~half].mean())
        num += float(np.sum(dev[1:] * dev[:-1] * (half[1:] == half[:-1])))
        den += float(np.sum(dev * dev))
        series.append((y[~half], y[half]))
    if not series:
        return True, 1.0
    n_min = min(min(len(a), len(b)) for a, b in series)
    # the lag-one autocorrelation about a mean of n points reads low by ~(1 + 3 r) / n (Kendall)
    r_raw = num / den if den > 0 else 0.0
    r = min(max((r_raw * n_min + 1) / (n_min - 3), 0.0), 0.95)
    z2 = 0.0
    for a, b in series:
        var = 0.0
        for y in (a, b):
            f = min(_mean_variance_factor(len(y), r), 0.9 * len(y))
            var += np.sum((y - y.mean()) ** 2) / (len(y) - f) * f / len(y)
        z2 += (a.mean() - b.mean()) ** 2 / max(var, 1e-12)
    p = float(chdtrc(len(series), z2))
    return p > alpha, p
