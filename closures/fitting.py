"""The closure relations fitted from whole-drum profiles (paper sections IV-V).

Everything here is a pure function of 1-D arrays along the interface, ordered by the curvilinear
coordinate x (from the top point P downhill), in mm and s; viscous-like coefficients are reported
per metre (``eta_per_m``).  Frame and signs are physics.md's: for Omega > 0 the layer flows to the
left and the bed feeds the layer at the rate |Omega| w per unit length, with

    w = X cos(theta) + H sin(theta)             (X mirrored, X -> -X, when Omega < 0),
    dq/dx = +|Omega| w,  q = R <v>              (eq. 6, feed positive),
    q = (|Omega| / 2) (L^2 - X^2 - H^2)         (its exact integral with P on the wall).

Closures tested and fitted:

* scenario (a) q = p R^2 and scenario (b) q = p R^2 sqrt(sin theta) (section V), p by least
  squares on R, and which of the two the profile prefers;
* the force, eq. 14, F/rho = (gamma_dot^2 / (2 p)) R |Omega| w, in the paper's convention
  p = gamma_dot / 2 (F/rho = gamma_dot R |Omega| w) and with the fitted p;
* F/(rho gamma_dot R) = F1(theta) - F2 R^2 per slope bin over the range of constant slope
  L_Omega (eq. 15), and mu, eta of eq. 17 with rho restored in its last term,
  F/rho = g R (sin theta - mu cos theta) - eta gamma_dot^2 R^3 / 3;
* on a slice profile: <v> = gamma_dot R / 2 and <v^2> = gamma_dot^2 R^2 / 3 (eqs. 11-12).

Intervals are 95 % half-widths.  Residuals along a profile are correlated over many samples (the
smoothing fits, the finite camera resolution), so the bootstrap resamples moving blocks of
consecutive points, with a block length taken from the residuals' own correlation length.  Every
bootstrap is seeded.
"""
from __future__ import annotations

import logging
import dataclasses
from dataclasses import dataclass, field

import numpy as np

from closures.exceptions import ClosureError

from closures.geometry import Curvilinear

log = logging.getLogger("drumflow")

G_MM_PER_S2 = 9810.0  # gravity (mm/s^2)
Z95 = 1.959963984540054  # two-sided 95 % normal quantile
MIN_FIT_POINTS = 10


# ----------------------------------------------------------------------------------------------
# Mass balance (eq. 6)
# ----------------------------------------------------------------------------------------------

def rpm_to_rad_s(omega_rpm: float) -> float:
    """Rotation speed in rad/s from rpm (sign kept)."""
    return float(omega_rpm) * 2.0 * np.pi / 60.0


def exchange_w_mm(X_mm, H_mm, theta_rad, omega_sign: float) -> np.ndarray:
    """w = X cos(theta) + H sin(theta), the bed's velocity into the layer over |Omega| (mm).

    ``X_mm`` is in the gravity frame; it is mirrored for ``omega_sign < 0`` (theta is the flow
    frame's slope, see :mod:`closures.geometry`).  w > 0 where the bed feeds the layer.
    """
    sign = 1.0 if omega_sign > 0 else -1.0
    theta = np.asarray(theta_rad, dtype=float)
    return sign * np.asarray(X_mm, dtype=float) * np.cos(theta) + np.asarray(H_mm, dtype=float) * np.sin(theta)


def flow_rate_exact(X_mm, H_mm, omega_rad_s: float, radius_mm: float) -> np.ndarray:
    """q = (|Omega|/2) (L^2 - X^2 - H^2), the exact integral of eq. 6 with P on the wall (mm^2/s).

    Exact for any interface shape, because w dx = -(X dX + H dH); it needs no view of P and no
    derivative of the profile.

    Parameters
    ----------
    X_mm, H_mm : array_like, shape (N,)
        The interface points in the gravity frame, origin on the drum axis (mm); any broadcastable
        shapes work.
    omega_rad_s : float
        Rotation speed Omega (rad/s, signed; only |Omega| enters); not 0.
    radius_mm : float
        Drum radius L (mm).

    Returns
    -------
    np.ndarray, shape (N,)
        The flow rate per unit width q at each point (mm^2/s); negative outside the disc.

    Raises
    ------
    ClosureError
        If Omega = 0 or is not finite.

    Examples
    --------
    >>> import numpy as np
    >>> flow_rate_exact(np.array([0.0]), np.array([0.0]), 1.0, 10.0)  # (1/2) L^2 at the axis
    array([50.])
    """
    _check_omega(omega_rad_s)
    X, H = np.asarray(X_mm, dtype=float), np.asarray(H_mm, dtype=float)
    return 0.5 * abs(omega_rad_s) * (radius_mm ** 2 - X ** 2 - H ** 2)


def flow_rate_integrated(x_mm, X_mm, H_mm, theta_rad, omega_rad_s: float, q0: float = 0.0) -> np.ndarray:
    """q(x) = q0 + integral from x[0] to x of |Omega| w, eq. 6 integrated numerically (mm^2/s).

    Composite Simpson rule on the (possibly non-uniform) x samples
    (``scipy.integrate.cumulative_simpson``), fourth order in the spacing.  ``q0`` is q at x[0] (0 when x[0] is the top point P).

    Parameters
    ----------
    x_mm : array_like, shape (N,)
        Curvilinear coordinate along the interface, finite and strictly increasing, N >= 2 (mm).
    X_mm, H_mm : array_like, shape (N,)
        The interface points in the gravity frame, origin on the drum axis (mm).
    theta_rad : array_like, shape (N,)
        Slope of the interface in the flow frame (rad).
    omega_rad_s : float
        Rotation speed Omega (rad/s, signed: its sign mirrors X, see :func:`exchange_w_mm`); not 0.
    q0 : float
        The flow rate at x[0] (mm^2/s).

    Returns
    -------
    np.ndarray, shape (N,)
        The flow rate per unit width q at each x (mm^2/s); ``q[0] == q0``.

    Raises
    ------
    ClosureError
        If x is not finite and strictly increasing, or Omega = 0.

    Examples
    --------
    >>> import numpy as np
    >>> x = np.linspace(0.0, 2.0, 9)
    >>> q = flow_rate_integrated(x, x ** 2, np.zeros(9), np.zeros(9), 1.0)  # w = X = x^2
    >>> round(float(q[-1]), 12)  # 2^3 / 3
    2.666666666667
    """
    _check_omega(omega_rad_s)
    x = np.asarray(x_mm, dtype=float)
    if x.ndim != 1 or x.size < 2 or not np.all(np.isfinite(x)) or np.any(np.diff(x) <= 0):
        raise ClosureError("flow_rate_integrated: x_mm must be finite and strictly increasing")
    w = exchange_w_mm(X_mm, H_mm, theta_rad, omega_rad_s)
    if not np.all(np.isfinite(w)):
        raise ClosureError("flow_rate_integrated: X, H and theta must be finite")
    from scipy.integrate import cumulative_simpson

    return q0 + abs(omega_rad_s) * cumulative_simpson(w, x=x, initial=0.0)


def _check_omega(omega_rad_s: float) -> None:
    if not np.isfinite(omega_rad_s) or omega_rad_s == 0:
        raise ClosureError("Omega = 0: the drum must turn for a steady surface flow")


# ----------------------------------------------------------------------------------------------
# Block bootstrap
# ----------------------------------------------------------------------------------------------

def block_length(resid: np.ndarray) -> int:
    """Moving-block length for correlated residuals: twice their correlation length.

    The correlation length is the first lag at which the sample autocorrelation falls below
    1/e; the block is at least n^(1/3) (the usual rule for weakly correlated series) and at most
    n/4, so that a resample still mixes several blocks.
    """
    r = np.asarray(resid, dtype=float)
    n = r.size
    floor = max(1, int(round(n ** (1.0 / 3.0))))
    cap = max(1, n // 4)
    r = r - r.mean()
    var = float(np.dot(r, r))
    if n < 4 or var == 0.0 or not np.isfinite(var):
        return min(floor, cap)
    spec = np.fft.rfft(r, 2 * n)
    acf = np.fft.irfft(spec * np.conj(spec))[:n] / var
    below = np.flatnonzero(acf < np.exp(-1.0))
    tau = int(below[0]) if below.size else n
    return int(min(max(2 * tau, floor), cap))


def block_bootstrap_indices(n: int, block: int, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, n) indices of moving-block resamples of a series of length n."""
    block = max(1, min(block, n))
    n_blocks = -(-n // block)
    starts = rng.integers(0, n - block + 1, size=(n_boot, n_blocks))
    idx = (starts[:, :, None] + np.arange(block)).reshape(n_boot, -1)
    return idx[:, :n]


def ci95_half_width(samples: np.ndarray, axis: int = 0) -> np.ndarray:
    """Half the width of the central 95 % percentile interval of bootstrap samples."""
    lo, hi = np.nanpercentile(samples, [2.5, 97.5], axis=axis)
    return 0.5 * (hi - lo)


# ----------------------------------------------------------------------------------------------
# Scenarios (a) and (b)
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ScenarioFit:
    """Fits of q = p R^2 (a) and q = p R^2 sqrt(sin theta) (b) to a measured R(x).

    Attributes
    ----------
    p_a_per_s, p_b_per_s : fitted p (1/s), with 95 % half-widths ``*_ci95``.
    rms_a_mm, rms_b_mm : RMS of R_th - R_exp over the points used (mm).
    best : "a", "b" or "undecided".
    reason : why ``best`` was chosen, in words.
    R_a_mm, R_b_mm : (N,) predicted profiles sqrt(q / p) and sqrt(q / (p sqrt(sin theta))) (mm;
        NaN where q < 0, or sin theta <= 0 for (b)).
    used : (N,) bool, the points of the fit.
    slope_contrast : spread (5th-95th percentile, relative to the median) of (sin theta)^(-1/4)
        over the points used: how different the shapes of the two predicted profiles can be.
    d_msq_mm2, d_msq_mm2_lo, d_msq_mm2_hi : rms_a^2 - rms_b^2 and its 95 % bootstrap interval.
    """

    p_a_per_s: float
    p_a_per_s_ci95: float
    p_b_per_s: float
    p_b_per_s_ci95: float
    rms_a_mm: float
    rms_b_mm: float
    best: str
    reason: str
    R_a_mm: np.ndarray = field(repr=False)
    R_b_mm: np.ndarray = field(repr=False)
    used: np.ndarray = field(repr=False)
    slope_contrast: float = float("nan")
    d_msq_mm2: float = float("nan")
    d_msq_mm2_lo: float = float("nan")
    d_msq_mm2_hi: float = float("nan")


def smooth_errors(x: np.ndarray, size_mm: np.ndarray, n_boot: int, rng: np.random.Generator) -> np.ndarray:
    """(n_boot, N) random smooth errors along x of rms ``size_mm`` (mm): a random quadratic per replicate.

    a0 + a1 P1(t) + a2 P2(t) with t = x mapped onto [-1, 1], Legendre polynomials P1, P2 and
    a_j ~ N(0, 1) / sqrt(1 / (2 j + 1) * 3) so that the mean square over t is size^2 on average:
    an offset, a tilt and a bow of the whole profile, the shapes a biased interface gives.
    """
    t = 2.0 * (x - x.min()) / max(float(np.ptp(x)), 1e-12) - 1.0
    basis = np.stack([np.ones_like(t), t, 0.5 * (3.0 * t * t - 1.0)])  # mean squares 1, 1/3, 1/5
    scale = 1.0 / np.sqrt(np.array([1.0, 1.0 / 3.0, 1.0 / 5.0]) * 3.0)
    a = rng.standard_normal((n_boot, 3)) * scale
    return (a @ basis) * size_mm[None, :]


def fit_scenarios(x_mm, R_mm, theta_rad, q_mm2_per_s, valid, *, min_contrast: float = 0.02,
                  R_sys_mm=0.0, n_boot: int = 1000, seed: int = 0) -> ScenarioFit:
    """Fit scenarios (a) q = p R^2 and (b) q = p R^2 sqrt(sin theta) to the measured R(x).

    As in the paper (fig. 9b), each scenario predicts R_th(x) from the flow rate q(x) and p is
    chosen to minimise |R_th - R_exp|, here in the least-squares sense.  With R_th = c g(x),
    g = sqrt(q) (a) or sqrt(q / sqrt(sin theta)) (b), that is linear in c = p^(-1/2):
    c = sum(g R) / sum(g^2), p = 1 / c^2.

    The decision ("undecided" unless both tests pass):

    1. the slope must vary: (sin theta)^(-1/4), the ratio of the shapes of the two predictions,
       must spread by at least ``min_contrast`` (5th to 95th percentile over its median) along
       the points used; on a straight chord it does not spread at all;
    2. the difference must be significant: the 95 % bootstrap interval of rms_a^2 - rms_b^2
       (both p refitted on every resample) must exclude 0.  Each replicate resamples moving
       blocks of points (the random, locally correlated error) and adds a random smooth error of
       rms ``R_sys_mm`` along the whole profile (:func:`smooth_errors`: offset, tilt, bow), the
       systematic error of a measured interface, which is correlated over the whole layer and
       which no resampling of the points can reveal.  A tilt of R by a millimetre or two across
       one half of the drum looks like the slope dependence of (b); with its size stated, the fit
       says "undecided" instead of picking the wrong scenario confidently.

    Then ``best`` is the scenario with the smaller RMS residual.  The p intervals include the
    systematic error too.

    Parameters
    ----------
    x_mm : (N,) curvilinear coordinate, increasing (mm); orders the points for the bootstrap.
    R_mm : (N,) measured thickness (mm).
    theta_rad : (N,) slope (rad).
    q_mm2_per_s : (N,) flow rate (mm^2/s).
    valid : (N,) bool, where R was measured.
    min_contrast : float
        Smallest slope contrast at which the scenarios count as distinguishable.
    R_sys_mm : float or (N,) array
        Systematic uncertainty of the measured R (mm, one sigma), smooth along the layer; 0 for
        profiles whose errors are purely random.
    n_boot, seed : bootstrap replicates and seed.

    Raises
    ------
    ClosureError
        Fewer than 10 usable points (valid, R > 0, q > 0, theta > 0).
    """
    x, R, th, q = (np.asarray(a, dtype=float) for a in (x_mm, R_mm, theta_rad, q_mm2_per_s))
    valid = np.asarray(valid, dtype=bool)
    with np.errstate(invalid="ignore"):
        used = valid & np.isfinite(R) & (R > 0) & np.isfinite(q) & (q > 0) & np.isfinite(th) & (np.sin(th) > 0)
    if used.sum() < MIN_FIT_POINTS:
        raise ClosureError(f"no layer to fit: only {used.sum()} points with R > 0, q > 0 and theta > 0")
    with np.errstate(invalid="ignore", divide="ignore"):
        shape_b = np.where(np.sin(th) > 0, np.sin(th) ** -0.25, np.nan)
        g_a = np.sqrt(np.where(q >= 0, q, np.nan))
    g_b = g_a * shape_b
    Ru, ga, gb = R[used], g_a[used], g_b[used]

    c_a, c_b = ga @ Ru / (ga @ ga), gb @ Ru / (gb @ gb)
    R_a, R_b = c_a * g_a, c_b * g_b
    e_a, e_b = Ru - c_a * ga, Ru - c_b * gb
    rms_a, rms_b = float(np.sqrt(np.mean(e_a ** 2))), float(np.sqrt(np.mean(e_b ** 2)))

    rng = np.random.default_rng(seed)
    block = max(block_length(e_a), block_length(e_b))
    idx = block_bootstrap_indices(Ru.size, block, n_boot, rng)
    Rb, gab, gbb = Ru[idx], ga[idx], gb[idx]
    sys_mm = np.broadcast_to(np.asarray(R_sys_mm, dtype=float), R.shape)[used]
    if not np.all(np.isfinite(sys_mm) & (sys_mm >= 0)):
        raise ClosureError("fit_scenarios: R_sys_mm must be finite and >= 0")
    if np.any(sys_mm > 0):  # the same smooth error on the original points, carried by the resample
        Rb = Rb + np.take_along_axis(smooth_errors(x[used], sys_mm, n_boot, rng), idx, axis=1)
    ca_s = (gab * Rb).sum(1) / (gab ** 2).sum(1)
    cb_s = (gbb * Rb).sum(1) / (gbb ** 2).sum(1)
    d_s = np.mean((Rb - ca_s[:, None] * gab) ** 2 - (Rb - cb_s[:, None] * gbb) ** 2, axis=1)
    d_lo, d_hi = np.percentile(d_s, [2.5, 97.5])

    s5, s50, s95 = np.percentile(shape_b[used], [5, 50, 95])
    contrast = float((s95 - s5) / s50)
    if contrast < min_contrast:
        best, reason = "undecided", (f"the slope hardly varies along the layer (contrast {contrast:.3g} "
                                     f"< {min_contrast:g}): (a) and (b) predict the same shape")
    elif d_lo <= 0.0 <= d_hi:
        best, reason = "undecided", ("the residual difference is not significant (95 % interval of "
                                     f"rms_a^2 - rms_b^2: [{d_lo:.3g}, {d_hi:.3g}] mm^2)")
    else:
        best = "a" if rms_a < rms_b else "b"
        reason = f"rms_{best} is smaller and the difference is significant (95 % bootstrap)"
    return ScenarioFit(
        p_a_per_s=float(c_a ** -2), p_a_per_s_ci95=float(ci95_half_width(ca_s ** -2.0)),
        p_b_per_s=float(c_b ** -2), p_b_per_s_ci95=float(ci95_half_width(cb_s ** -2.0)),
        rms_a_mm=rms_a, rms_b_mm=rms_b, best=best, reason=reason, R_a_mm=R_a, R_b_mm=R_b, used=used,
        slope_contrast=contrast, d_msq_mm2=rms_a ** 2 - rms_b ** 2, d_msq_mm2_lo=float(d_lo),
        d_msq_mm2_hi=float(d_hi))


# ----------------------------------------------------------------------------------------------
# The force (eqs. 14-17)
# ----------------------------------------------------------------------------------------------

def force_per_rho(R_mm, X_mm, H_mm, theta_rad, omega_rad_s: float, gamma_dot_per_s: float,
                  p_per_s: float | None = None) -> np.ndarray:
    """F/rho from eq. 14 with the Omega^2 term of eq. 7 dropped (mm^2/s^2).

    F/rho = d(R<v^2>)/dx with <v^2> = gamma_dot^2 R^2 / 3 and q = p R^2, dq/dx = |Omega| w:
    F/rho = (gamma_dot^2 / (2 p)) R |Omega| w.  ``p_per_s=None`` is the paper's convention,
    p = gamma_dot / 2, F/rho = gamma_dot R |Omega| w; otherwise the fitted p.
    """
    _check_omega(omega_rad_s)
    coef = gamma_dot_per_s if p_per_s is None else gamma_dot_per_s ** 2 / (2.0 * p_per_s)
    w = exchange_w_mm(X_mm, H_mm, theta_rad, omega_rad_s)
    return coef * np.asarray(R_mm, dtype=float) * abs(omega_rad_s) * w


@dataclass(frozen=True)
class SlopeRange:
    """The range L_Omega of constant slope: x_start_mm..x_end_mm, mean slope theta_deg, mask (N,)."""

    x_start_mm: float
    x_end_mm: float
    theta_deg: float
    mask: np.ndarray = field(repr=False)


def constant_slope_range(x_mm, theta_rad, valid, *, tol_deg: float = 1.5) -> SlopeRange:
    """L_Omega: the longest run of consecutive valid points whose slope stays within 2 tol_deg.

    Points are in increasing x; the run is found in one pass with two monotone queues (sliding
    window maximum and minimum).  On the paper's profiles this is the upper part of the layer,
    where the thickness grows while the slope barely changes (fig. 8).
    """
    x, th = np.asarray(x_mm, dtype=float), np.degrees(np.asarray(theta_rad, dtype=float))
    idx = np.flatnonzero(np.asarray(valid, dtype=bool) & np.isfinite(th))
    if idx.size == 0:
        raise ClosureError("no valid point on the profile: no range of constant slope")
    t = th[idx]
    best_lo, best_hi, lo = 0, 0, 0
    qmax: list[int] = []
    qmin: list[int] = []
    head_max = head_min = 0
    for hi in range(t.size):
        while len(qmax) > head_max and t[qmax[-1]] <= t[hi]:
            qmax.pop()
        qmax.append(hi)
        while len(qmin) > head_min and t[qmin[-1]] >= t[hi]:
            qmin.pop()
        qmin.append(hi)
        while t[qmax[head_max]] - t[qmin[head_min]] > 2.0 * tol_deg:
            lo += 1
            if qmax[head_max] < lo:
                head_max += 1
            if qmin[head_min] < lo:
                head_min += 1
        if hi - lo > best_hi - best_lo:
            best_lo, best_hi = lo, hi
    sel = idx[best_lo:best_hi + 1]
    mask = np.zeros(th.shape, dtype=bool)
    mask[sel] = True
    return SlopeRange(x_start_mm=float(x[sel[0]]), x_end_mm=float(x[sel[-1]]),
                      theta_deg=float(np.mean(th[sel])), mask=mask)


@dataclass(frozen=True)
class F1F2Fit:
    """Per slope bin: F/(rho gamma_dot R) = F1 - F2 R^2 (eq. 15), arrays of one length (bins).

    theta_deg: mean slope of the bin's points; F1_mm_per_s, F2_per_mm_per_s with 95 % half-widths
    ``*_ci95``; n_points: points in the bin.
    """

    theta_deg: np.ndarray
    F1_mm_per_s: np.ndarray
    F1_mm_per_s_ci95: np.ndarray
    F2_per_mm_per_s: np.ndarray
    F2_per_mm_per_s_ci95: np.ndarray
    n_points: np.ndarray


def fit_F1F2(theta_rad, R_mm, gamma_mm_per_s, use, *, gamma_dot_per_s: float, mu: float,
             bin_deg: float = 1.0, min_points: int = MIN_FIT_POINTS, n_boot: int = 1000,
             seed: int = 0) -> F1F2Fit:
    """Fit Gamma = F/(rho gamma_dot R) = F1(theta) - F2 R^2 by least squares in each slope bin.

    F1 changes by about 5 mm/s per degree (g/gamma_dot ~ 290 mm/s), and along the layer slope and
    thickness vary together, so taking F1 constant across a bin biases F2.  Each point's Gamma is
    therefore first moved to the bin's mean slope theta_c with the shape of eq. 17's F1,
    Gamma_c = Gamma - (g/gamma_dot) [(sin theta - mu cos theta) - (sin theta_c - mu cos theta_c)],
    with ``mu`` from the global fit (:func:`fit_mu_eta`; the correction is insensitive to it:
    d/dmu ~ (g/gamma_dot) sin theta dtheta), and then Gamma_c = F1(theta_c) - F2 R^2 is fitted.

    Parameters
    ----------
    theta_rad, R_mm, gamma_mm_per_s : (N,) slope (rad), thickness (mm) and Gamma (mm/s), ordered
        by x.
    use : (N,) bool, the points to bin (e.g. the range of constant slope).
    gamma_dot_per_s, mu : the shear rate (1/s) and the friction coefficient of the same convention.
    bin_deg : the bins' target width (deg); the bins are chosen from the data
        (:func:`slope_bins`), so that any ``min_points`` points or more get at least one fit.
    min_points : the fewest points of a bin; a bin without spread of R is skipped.

    Intervals: moving-block bootstrap of the bin's points (in x order).
    """
    th = np.asarray(theta_rad, dtype=float)
    R, gam = np.asarray(R_mm, dtype=float), np.asarray(gamma_mm_per_s, dtype=float)
    use = np.asarray(use, dtype=bool) & np.isfinite(th) & np.isfinite(R) & np.isfinite(gam)
    th_deg = np.degrees(th)
    shape = (G_MM_PER_S2 / gamma_dot_per_s) * (np.sin(th) - mu * np.cos(th))
    rows: list[tuple[float, float, float, float, float, int]] = []
    if use.any():
        rng = np.random.default_rng(seed)
        for sel in slope_bins(th_deg, use, bin_deg=bin_deg, min_points=min_points):
            R2 = R[sel] ** 2
            if np.ptp(R2) <= 0:
                continue
            th_c = th[sel].mean()
            shape_c = (G_MM_PER_S2 / gamma_dot_per_s) * (np.sin(th_c) - mu * np.cos(th_c))
            y = gam[sel] - (shape[sel] - shape_c)
            A = np.column_stack([np.ones(sel.size), -R2])
            coef, *_ = np.linalg.lstsq(A, y, rcond=None)
            idx = block_bootstrap_indices(sel.size, block_length(y - A @ coef), n_boot, rng)
            hw = ci95_half_width(_batched_lstsq(A[idx], y[idx]))
            rows.append((float(np.degrees(th_c)), coef[0], hw[0], coef[1], hw[1], sel.size))
    cols = list(zip(*rows)) if rows else [[]] * 6
    return F1F2Fit(*(np.asarray(c, dtype=float) for c in cols[:5]), n_points=np.asarray(cols[5], dtype=int))


def slope_bins(theta_deg, use, *, bin_deg: float = 1.0, min_points: int = MIN_FIT_POINTS) -> list[np.ndarray]:
    """The slope bins of the F1/F2 fit, chosen from the data: index arrays (ascending, x order).

    The points ``use`` are sorted by slope and cut into consecutive groups of equal count
    (+- 1): as many as the slope range spans ``bin_deg`` widths (at least one), but no more than
    keep ``min_points`` points in each.  Fixed-width bins on multiples of ``bin_deg`` would
    split a short range (the constant-slope range at 6 rpm spans ~3 deg with ~20 points) into
    bins too small to fit, and leave that speed without F1/F2.  No bin when fewer than
    ``min_points`` points are given.

    Parameters
    ----------
    theta_deg : (N,) slopes (deg).
    use : (N,) bool, the points to bin.
    bin_deg : target width of a bin (deg), > 0.
    min_points : fewest points of a bin.
    """
    th = np.asarray(theta_deg, dtype=float)
    idx = np.flatnonzero(np.asarray(use, dtype=bool) & np.isfinite(th))
    if idx.size < min_points:
        return []
    by_slope = idx[np.argsort(th[idx], kind="stable")]
    n_width = int(np.ceil(np.ptp(th[idx]) / bin_deg)) if np.ptp(th[idx]) > 0 else 1
    n_bins = max(1, min(n_width, idx.size // min_points))
    return [np.sort(part) for part in np.array_split(by_slope, n_bins)]


def _batched_lstsq(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least squares for a batch: A (B, n, k), y (B, n) -> (B, k), by the normal equations.

    Columns are scaled to unit RMS first so the normal equations stay well conditioned.
    """
    scale = np.sqrt(np.mean(A ** 2, axis=(0, 1)))
    As = A / scale
    AtA = np.einsum("bni,bnj->bij", As, As)
    Aty = np.einsum("bni,bn->bi", As, y)
    with np.errstate(all="ignore"):
        try:
            sol = np.linalg.solve(AtA, Aty[..., None])[..., 0]
        except np.linalg.LinAlgError:  # a degenerate resample: solve one by one
            sol = np.array([np.linalg.lstsq(m, v, rcond=None)[0] for m, v in zip(AtA, Aty)])
    return sol / scale


@dataclass(frozen=True)
class MuEtaFit:
    """mu and eta of eq. 17 in the paper's convention (p = gamma_dot/2) and with the fitted p.

    ``p_per_s`` is the fitted p of scenario (a) on the same points (1/s), ``n_points`` their number.
    """

    mu: float
    mu_ci95: float
    eta_per_m: float
    eta_per_m_ci95: float
    mu_fitted_p: float
    mu_fitted_p_ci95: float
    eta_fitted_p_per_m: float
    eta_fitted_p_per_m_ci95: float
    p_per_s: float
    n_points: int


def fit_mu_eta(R_mm, X_mm, H_mm, theta_rad, q_mm2_per_s, omega_rad_s: float, gamma_dot_per_s: float,
               *, use=None, n_boot: int = 1000, seed: int = 0) -> MuEtaFit:
    """mu and eta from eq. 17 by linear least squares, with bootstrap 95 % intervals.

    With F/rho from eq. 14 (:func:`force_per_rho`), eq. 17 with rho restored,
    F/rho = g R (sin theta - mu cos theta) - eta gamma_dot^2 R^3 / 3, is linear in (mu, eta):

        F/rho - g R sin theta = mu (-g R cos theta) + eta (-gamma_dot^2 R^3 / 3).

    Fitted twice: with the paper's p = gamma_dot/2 (``mu``, ``eta_per_m``) and with p fitted by
    scenario (a), q = p R^2, on the same points (``mu_fitted_p``, ``eta_fitted_p_per_m``; the
    least squares of :func:`fit_scenarios`).  The intervals come from a moving-block bootstrap of
    the points along x (block length from the residuals' correlation); each replicate refits p
    too, so p's uncertainty, and its correlation with the thickness errors, is carried into mu
    and eta.

    Parameters
    ----------
    R_mm, X_mm, H_mm, theta_rad, q_mm2_per_s : (N,) profiles along x (gravity-frame X,
        flow-frame theta, q from eq. 6).
    omega_rad_s : rotation speed (rad/s, signed as the drum turns).
    gamma_dot_per_s : shear rate (1/s).
    use : (N,) bool, optional; default every point with finite R > 0 and q > 0.

    Raises
    ------
    ClosureError
        Fewer than 10 usable points.
    """
    R, th, q = (np.asarray(a, dtype=float) for a in (R_mm, theta_rad, q_mm2_per_s))
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(R) & (R > 0) & np.isfinite(th) & np.isfinite(q) & (q > 0)
    if use is not None:
        ok &= np.asarray(use, dtype=bool)
    if ok.sum() < MIN_FIT_POINTS:
        raise ClosureError(f"mu/eta: only {ok.sum()} usable points (need {MIN_FIT_POINTS})")
    R, th, q = R[ok], th[ok], q[ok]
    w = exchange_w_mm(np.asarray(X_mm, dtype=float)[ok], np.asarray(H_mm, dtype=float)[ok], th, omega_rad_s)
    A = np.column_stack([-G_MM_PER_S2 * R * np.cos(th), -(gamma_dot_per_s ** 2 / 3.0) * R ** 3])
    weight = G_MM_PER_S2 * R * np.sin(th)
    base = R * abs(omega_rad_s) * w  # F/rho = coefficient * base
    g = np.sqrt(q)
    p_fit = float((g @ g / (g @ R)) ** 2)  # scenario (a): R = p^(-1/2) sqrt(q) in least squares

    rng = np.random.default_rng(seed)
    out = {}
    for name in ("paper", "fitted"):
        coef = gamma_dot_per_s if name == "paper" else gamma_dot_per_s ** 2 / (2.0 * p_fit)
        y = coef * base - weight
        sol, *_ = np.linalg.lstsq(A, y, rcond=None)
        idx = block_bootstrap_indices(R.size, block_length(y - A @ sol), n_boot, rng)
        if name == "fitted":  # refit p on each resample
            gb = g[idx]
            coef = gamma_dot_per_s ** 2 / (2.0 * ((gb * gb).sum(1) / (gb * R[idx]).sum(1)) ** 2)[:, None]
        boot = _batched_lstsq(A[idx], coef * base[idx] - weight[idx])
        out[name] = (sol, ci95_half_width(boot))
    (mu, eta), (mu_hw, eta_hw) = out["paper"]
    (mu_f, eta_f), (mu_f_hw, eta_f_hw) = out["fitted"]
    return MuEtaFit(mu=float(mu), mu_ci95=float(mu_hw), eta_per_m=1e3 * float(eta),
                    eta_per_m_ci95=1e3 * float(eta_hw), mu_fitted_p=float(mu_f),
                    mu_fitted_p_ci95=float(mu_f_hw), eta_fitted_p_per_m=1e3 * float(eta_f),
                    eta_fitted_p_per_m_ci95=1e3 * float(eta_f_hw), p_per_s=p_fit,
                    n_points=int(R.size))


# ----------------------------------------------------------------------------------------------
# Slice check (eqs. 11-12)
# ----------------------------------------------------------------------------------------------

def slice_closure_check(z_mm, vx_mm_per_s, vx2_mm2_per_s2, n, gamma_dot_per_s: float,
                        R_mm: float) -> dict:
    """<v> against gamma_dot R / 2 and <v^2> against gamma_dot^2 R^2 / 3 on a slice profile.

    The depth average <A> = (1/R) integral from -R to 0 of A dz uses the layers inside
    -R < z < 0 (z = 0 at the free surface), each weighted by its cell: from the midpoints
    between neighbouring layers, clipped to [-R, 0] (the midpoint rule, exact for a linear
    profile sampled at the centres of layers that tile the flowing layer).

    Intervals (95 %) propagate each layer's standard error: var(v)/n with var(v) = <v^2> - <v>^2
    of the layer, and for v^2 the normal-theory var(v^2) = 4 <v>^2 var(v) + 2 var(v)^2.

    Parameters
    ----------
    z_mm : (K,) layer centres (mm, negative below the free surface).
    vx_mm_per_s, vx2_mm2_per_s2 : (K,) mean of v_x and of v_x^2 in each layer.
    n : (K,) samples (bead velocities) per layer.
    gamma_dot_per_s, R_mm : the shear rate and layer thickness tested.

    Returns
    -------
    dict with v_ratio, v_ratio_ci95, v2_ratio, v2_ratio_ci95, mean_v_mm_per_s,
    mean_v2_mm2_per_s2, n_layers.
    """
    z, v, v2, cnt = (np.asarray(a, dtype=float) for a in (z_mm, vx_mm_per_s, vx2_mm2_per_s2, n))
    if not (gamma_dot_per_s > 0 and R_mm > 0):
        raise ClosureError(f"slice check needs gamma_dot > 0 and R > 0, got {gamma_dot_per_s}, {R_mm}")
    inside = (z > -R_mm) & (z < 0) & np.isfinite(v) & np.isfinite(v2) & (cnt > 0)
    if inside.sum() < 2:
        raise ClosureError(f"slice check: only {inside.sum()} layers with data inside the flowing layer")
    order = np.argsort(z[inside])
    z, v, v2, cnt = (a[inside][order] for a in (z, v, v2, cnt))
    mids = 0.5 * (z[1:] + z[:-1])
    edges = np.concatenate([[-R_mm], mids, [0.0]])
    cell = np.diff(edges) / R_mm  # sums to 1
    var = np.maximum(v2 - v ** 2, 0.0)
    se_v = np.sqrt(var / cnt)
    se_v2 = np.sqrt((4.0 * v ** 2 * var + 2.0 * var ** 2) / cnt)
    mean_v, mean_v2 = float(cell @ v), float(cell @ v2)
    ref_v, ref_v2 = gamma_dot_per_s * R_mm / 2.0, gamma_dot_per_s ** 2 * R_mm ** 2 / 3.0
    return {
        "v_ratio": mean_v / ref_v,
        "v_ratio_ci95": Z95 * float(np.sqrt(np.sum((cell * se_v) ** 2))) / ref_v,
        "v2_ratio": mean_v2 / ref_v2,
        "v2_ratio_ci95": Z95 * float(np.sqrt(np.sum((cell * se_v2) ** 2))) / ref_v2,
        "mean_v_mm_per_s": mean_v,
        "mean_v2_mm2_per_s2": mean_v2,
        "n_layers": int(z.size),
    }


# ----------------------------------------------------------------------------------------------
# The drum stage
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class DrumClosures:
    """Everything the drum stage writes under ``/closures`` (made by :func:`fit_drum`).

    Arrays along the profile have shape (N,), N the length of the :class:`Curvilinear` fitted.

    Attributes
    ----------
    scenarios : ScenarioFit
        Scenarios (a) and (b): p_a_per_s, p_b_per_s (1/s, with ``_ci95``), rms_a_mm, rms_b_mm (mm),
        the verdict ``best`` and the predicted profiles R_a_mm, R_b_mm, shape (N,) (mm).
    mu_eta : MuEtaFit or None
        mu (1) and eta_per_m (1/m) of eq. 17 in the paper's convention and with the fitted p
        (``mu_fitted_p``, ``eta_fitted_p_per_m``), each with ``_ci95``; None without gamma_dot.
    slope_range : SlopeRange
        The range L_Omega of constant slope (x_start_mm, x_end_mm in mm, theta_deg in deg, mask
        of shape (N,)).
    F1F2 : F1F2Fit or None
        F1 (mm/s) and F2 (1/(mm s)) per slope bin, shape (bins,), in the paper's convention; None
        without gamma_dot.
    F1F2_fitted_p : F1F2Fit or None
        The same with the fitted p.
    gamma_dot_per_s : float or None
        The shear rate the force fits used (1/s); None when none was given: then mu, eta, F/rho
        and F1/F2 are not fitted (``needs_gamma_dot`` says so) and everything else is.
    omega_rpm : float
        Rotation speed (rpm, signed).
    q_agreement : float
        max |q_integrated - q_exact| / max q_exact (1); NaN when P is not in view.
    x_mm : np.ndarray, shape (N,)
        Curvilinear coordinate from the top point downhill (mm).
    q_mm2_per_s : np.ndarray, shape (N,)
        Flow rate from the exact integral of eq. 6 (mm^2/s).
    q_integrated_mm2_per_s : np.ndarray, shape (N,)
        Flow rate from eq. 6 integrated numerically from P (mm^2/s); NaN when P is not in view.
    F_per_rho_mm2_per_s2 : np.ndarray, shape (N,), or None
        The force of eq. 14 per unit density with p = gamma_dot / 2 (mm^2/s^2); None without gamma_dot.
    F_per_rho_fitted_p_mm2_per_s2 : np.ndarray, shape (N,), or None
        The same with the fitted p of scenario (a) (mm^2/s^2).
    scenarios_zero_lag : ScenarioFit or None
        The scenario fit of the profile extrapolated to zero lag (None if not made).
    best_single_lag : str
        The verdict before the check of :func:`check_zero_lag` ("" without it).
    scenarios_zero_lag_no_reach : ScenarioFit or None
        The zero-lag fit with H's highlight-reach correction undone (the other end of that
        systematic; None if not made).

    Examples
    --------
    >>> from closures import Bonamy, curvilinear, solve_steady_drum
    >>> d = solve_steady_drum(Bonamy(p_per_s=14.0), 4.0, n_points=401)
    >>> dc = fit_drum(curvilinear(d.X_mm, d.H_mm, d.S_mm, radius_mm=225.0), 4.0, 225.0, 34.0, n_boot=20)
    >>> dc.omega_rpm, dc.x_mm.shape
    (4.0, (401,))
    """

    scenarios: ScenarioFit
    mu_eta: MuEtaFit | None
    slope_range: SlopeRange
    F1F2: F1F2Fit | None
    F1F2_fitted_p: F1F2Fit | None
    gamma_dot_per_s: float | None
    omega_rpm: float
    q_agreement: float
    x_mm: np.ndarray = field(repr=False)
    q_mm2_per_s: np.ndarray = field(repr=False)
    q_integrated_mm2_per_s: np.ndarray = field(repr=False)
    F_per_rho_mm2_per_s2: np.ndarray | None = field(repr=False)
    F_per_rho_fitted_p_mm2_per_s2: np.ndarray | None = field(repr=False)
    scenarios_zero_lag: ScenarioFit | None = field(default=None, repr=False)
    best_single_lag: str = ""
    scenarios_zero_lag_no_reach: ScenarioFit | None = field(default=None, repr=False)
    mu_eta_zero_lag: MuEtaFit | None = field(default=None, repr=False)
    scenarios_second: ScenarioFit | None = field(default=None, repr=False)
    mu_eta_second: MuEtaFit | None = field(default=None, repr=False)

    def systematics(self) -> dict[str, float]:
        """``NAME -> NAME_sys`` of p_a_per_s, p_b_per_s and (with a shear rate) mu, eta_per_m,
        mu_fitted_p, eta_fitted_p_per_m: the farthest each moves when it is fitted on another
        measure of the interface, the profile extrapolated to zero lag or the second profile given
        to :func:`fit_drum` (:func:`lag_systematics`).  Empty without either."""
        out = lag_systematics(self.scenarios, self.scenarios_zero_lag, self.mu_eta, self.mu_eta_zero_lag)
        for k, v in lag_systematics(self.scenarios, self.scenarios_second, self.mu_eta, self.mu_eta_second).items():
            out[k] = max(v, out.get(k, 0.0))
        return out

    @property
    def needs_gamma_dot(self) -> str:
        """One line naming what was not fitted for want of a shear rate ("" when it was given)."""
        if self.gamma_dot_per_s is not None:
            return ""
        return ("mu, eta, F/rho and F1/F2 (eqs. 14-17) need the shear rate: give closure.slice (a slice "
                "result) or closure.gamma_dot_per_s")


def check_zero_lag(scen: ScenarioFit, scen0: ScenarioFit, scen0_no_reach: ScenarioFit | None = None) -> ScenarioFit:
    """The scenario verdict, checked against the profile extrapolated to zero lag.

    H measured from frame differences k apart carries a bias linear in k that tilts R across a
    half drum by as much as (a) and (b) differ there (docs/drum.md); ``scen0`` is the fit of R
    from H0 = 2 H(k) - H(2k), where that part cancels (but a lag-independent bias does not, and
    the extrapolation doubles the noise, so p and R are taken from ``scen``).

    - If ``scen0`` itself tells the scenarios apart (its own significance test passed), its
      verdict is kept: the lag cannot have made it.
    - Otherwise the verdict of ``scen`` stands if ``scen0`` favours the same scenario (its
      rms_a^2 - rms_b^2 has the same sign); if not, the lag made it, and it becomes "undecided".

    ``scen0_no_reach``: the same zero-lag fit with H's highlight-reach correction undone
    (:func:`pipeline.drum.interfaces.restore_highlight_offset`).  That correction is a systematic of
    its own size (the lowest flowing beads sit above the interface by about as much; docs/drum.md), so the sign test is made over its range: the verdict of ``scen`` also stands if
    ``scen0_no_reach`` favours it.  It becomes "undecided" only if the zero-lag fit favours the
    other scenario at both ends.
    """
    if scen0.best in ("a", "b"):
        if scen0.best == scen.best:
            return scen
        return dataclasses.replace(
            scen, best=scen0.best,
            reason=(f"the profile extrapolated to zero lag tells the scenarios apart ({scen0.reason}); "
                    f"the lag-{'' if scen.best == 'undecided' else 'biased '}fit alone says {scen.best!r}"))
    if scen.best == "undecided":
        return scen
    def favoured(fit: ScenarioFit) -> str:  # the scenario with the smaller rms, significant or not
        return "a" if fit.d_msq_mm2 < 0 else "b"

    favoured0 = favoured(scen0)
    if favoured0 == scen.best:
        return scen
    if scen0_no_reach is not None and favoured(scen0_no_reach) == scen.best:
        return dataclasses.replace(
            scen, reason=(f"{scen.reason}; the profile extrapolated to zero lag favours {favoured0!r} "
                          f"(rms_a^2 - rms_b^2 = {scen0.d_msq_mm2:.3g} mm^2) but {scen.best!r} without H's "
                          f"highlight-reach correction ({scen0_no_reach.d_msq_mm2:.3g} mm^2): within that "
                          "systematic, no evidence against the verdict"))
    return dataclasses.replace(
        scen, best="undecided",
        reason=(f"the fit alone says {scen.best!r} but the profile extrapolated to zero lag favours "
                f"{favoured0!r} (rms_a^2 - rms_b^2 = {scen0.d_msq_mm2:.3g} mm^2"
                + ("" if scen0_no_reach is None else
                   f"; {scen0_no_reach.d_msq_mm2:.3g} mm^2 without H's highlight-reach correction")
                + "): the verdict depends on the lag's bias of H"))


MU_ETA_FIELDS = ("mu", "eta_per_m", "mu_fitted_p", "eta_fitted_p_per_m")


def lag_systematics(scen: ScenarioFit, scen0: ScenarioFit | None, mu_eta: MuEtaFit | None,
                    mu_eta0: MuEtaFit | None) -> dict[str, float]:
    """The closure scalars' systematic estimates, ``NAME -> NAME_sys`` (units of NAME).

    Two measures of the interface are compared: the fitted one (``scen``, ``mu_eta``) and the
    second one (``scen0``, ``mu_eta0``: in the drum stage, the edge of the region of beads that
    moved during a lag, extrapolated to zero lag, against the zero of the layer's velocity profile).
    Their difference is smooth along the layer, which no resampling of the points reveals, so
    NAME_sys = |NAME(second) - NAME|.  Scalars without a second fit get none.
    """
    out: dict[str, float] = {}
    if scen0 is not None:
        out["p_a_per_s"] = abs(scen0.p_a_per_s - scen.p_a_per_s)
        out["p_b_per_s"] = abs(scen0.p_b_per_s - scen.p_b_per_s)
    if mu_eta is not None and mu_eta0 is not None:
        for name in MU_ETA_FIELDS:
            out[name] = abs(getattr(mu_eta0, name) - getattr(mu_eta, name))
    return {k: float(v) for k, v in out.items() if np.isfinite(v)}


def fit_drum(curv: Curvilinear, omega_rpm: float, radius_mm: float, gamma_dot_per_s: float | None, *,
             slope_tol_deg: float = 1.5, bin_deg: float = 1.0, min_contrast: float = 0.02,
             R_sys_mm=0.0, n_boot: int = 1000, seed: int = 0,
             curv_zero_lag: Curvilinear | None = None, R_sys_zero_lag_mm: float = 0.0,
             curv_zero_lag_no_reach: Curvilinear | None = None,
             curv_second: Curvilinear | None = None) -> DrumClosures:
    """All closure fits of sections IV-V on one drum profile.

    q from the exact integral (needs no view of P) drives the scenario fits; where P is in view,
    eq. 6 is also integrated from P and the two are compared (``q_agreement``).  mu and eta are
    fitted on the points of the scenario fit (valid, R > 0, q > 0, theta > 0), F1/F2 per slope bin
    on the range of constant slope L_Omega.

    Parameters
    ----------
    curv : the appendix C profile (:func:`closures.geometry.curvilinear`).
    omega_rpm : rotation speed (rpm, signed: > 0 the right side rises); must match
        ``curv.omega_sign``.
    radius_mm : drum radius L (mm).
    gamma_dot_per_s : shear rate from a slice result or the config (1/s); None: q, the scenarios
        and L_Omega only (mu, eta, F/rho and F1/F2 need it).
    slope_tol_deg : L_Omega is the longest run whose slope stays within +- this (deg).
    bin_deg : target width of the F1/F2 fit's slope bins (deg; :func:`slope_bins`).
    min_contrast, R_sys_mm : see :func:`fit_scenarios` (R_sys_mm: scalar or one per profile point).
    n_boot, seed : bootstrap replicates and seed (every interval is reproducible).
    curv_zero_lag : the same profile with H extrapolated to zero lag
        (:func:`pipeline.drum.interfaces.extrapolate_lag`), or None; with it the scenario verdict must
        survive :func:`check_zero_lag`.
    R_sys_zero_lag_mm : the systematic error of the zero-lag profile's R (mm, one sigma, smooth
        along the layer; ``R_sys_mm`` of its :func:`fit_scenarios`): the drum stage states the rms
        of H(2k) - H(k) about its lag-bias model (:func:`pipeline.drum.interfaces.fit_lag_bias`).
    curv_zero_lag_no_reach : the zero-lag profile with H's highlight-reach correction undone
        (:func:`pipeline.drum.interfaces.restore_highlight_offset`), or None: the other end of that
        systematic in :func:`check_zero_lag`'s sign test (fitted with the same R_sys_zero_lag_mm).
    curv_second : another measure of the same interface, or None: the scalars fitted on it too
        (scenarios, mu and eta; intervals unused) bound their systematics with the zero-lag ones
        (:meth:`DrumClosures.systematics`). The drum stage gives the flagged region's H at lag k.

    Returns
    -------
    DrumClosures
        The scenario fits (p_a_per_s, p_b_per_s in 1/s with 95 % half-widths, the verdict
        ``best``), mu and eta (1, 1/m), the range L_Omega, the F1/F2 fits per slope bin and the
        profiles along the layer (arrays of shape (N,), N the length of ``curv``): q exact and
        integrated (mm^2/s) and F/rho in both conventions (mm^2/s^2).

    Raises
    ------
    ClosureError
        Omega = 0 or of the other sign than the profile's, gamma_dot <= 0, or too few valid points.

    Examples
    --------
    >>> from closures import Bonamy, curvilinear, solve_steady_drum
    >>> d = solve_steady_drum(Bonamy(p_per_s=14.0), 4.0, n_points=401)
    >>> curv = curvilinear(d.X_mm, d.H_mm, d.S_mm, radius_mm=225.0)
    >>> dc = fit_drum(curv, 4.0, 225.0, 34.0, n_boot=20)
    >>> round(dc.scenarios.p_a_per_s, 2), dc.scenarios.best
    (14.0, 'a')
    """
    omega = rpm_to_rad_s(omega_rpm)
    _check_omega(omega)
    if (1 if omega > 0 else -1) != curv.omega_sign:
        raise ClosureError(f"omega_rpm = {omega_rpm} has the other sign than the profile's Omega")
    if gamma_dot_per_s is not None and not gamma_dot_per_s > 0:
        raise ClosureError(f"gamma_dot must be > 0, got {gamma_dot_per_s}")
    X, H, th, R, x = curv.X_mm, curv.H_mm, curv.theta_rad, curv.R_mm, curv.x_mm
    q = flow_rate_exact(X, H, omega, radius_mm)
    q_int = np.full_like(q, np.nan)
    agreement = float("nan")
    if curv.x0_kind == "P":
        q_int = flow_rate_integrated(x, X, H, th, omega, q0=0.0)
        agreement = float(np.max(np.abs(q_int - q)) / np.max(q))
        log.info("eq. 6 integrated from P agrees with its exact integral to %.2g of max q", agreement)

    scen = fit_scenarios(x, R, th, q, curv.valid, min_contrast=min_contrast, R_sys_mm=R_sys_mm,
                         n_boot=n_boot, seed=seed)
    scen0, scen0_nr, best_single = None, None, ""

    def fit_zero_lag(c0: Curvilinear) -> ScenarioFit | None:
        q0 = flow_rate_exact(c0.X_mm, c0.H_mm, omega, radius_mm)
        try:
            return fit_scenarios(c0.x_mm, c0.R_mm, c0.theta_rad, q0, c0.valid, min_contrast=min_contrast,
                                 R_sys_mm=R_sys_zero_lag_mm, n_boot=n_boot, seed=seed)
        except ClosureError as exc:  # too few points: no check possible, no verdict either
            log.info("zero-lag profile not fitted (%s)", exc)
            return None

    if curv_zero_lag is not None:
        scen0 = fit_zero_lag(curv_zero_lag)
        scen0_nr = fit_zero_lag(curv_zero_lag_no_reach) if curv_zero_lag_no_reach is not None else None
        best_single = scen.best
        scen = check_zero_lag(scen, scen0, scen0_nr) if scen0 is not None else dataclasses.replace(
            scen, best="undecided", reason="the profile extrapolated to zero lag could not be fitted")
    p_sys = lag_systematics(scen, scen0, None, None)
    log.info("scenario a: p = %.3g +- %.2g (stat) +- %.2g (sys) /s, rms %.3g mm; b: p = %.3g +- %.2g (stat) "
             "+- %.2g (sys) /s, rms %.3g mm; best: %s (%s)",
             scen.p_a_per_s, scen.p_a_per_s_ci95, p_sys.get("p_a_per_s", float("nan")), scen.rms_a_mm,
             scen.p_b_per_s, scen.p_b_per_s_ci95, p_sys.get("p_b_per_s", float("nan")), scen.rms_b_mm,
             scen.best, scen.reason)
    use = curv.valid & np.isfinite(R) & (R > 0)
    lomega = constant_slope_range(x, th, use, tol_deg=slope_tol_deg)
    if gamma_dot_per_s is None:
        log.info("no shear rate given: mu, eta, F/rho and F1/F2 not fitted")
        return DrumClosures(scenarios=scen, mu_eta=None, slope_range=lomega, F1F2=None, F1F2_fitted_p=None,
                            gamma_dot_per_s=None, scenarios_zero_lag=scen0, best_single_lag=best_single,
                            scenarios_zero_lag_no_reach=scen0_nr, omega_rpm=float(omega_rpm), x_mm=x,
                            q_mm2_per_s=q, q_integrated_mm2_per_s=q_int, q_agreement=agreement,
                            F_per_rho_mm2_per_s2=None, F_per_rho_fitted_p_mm2_per_s2=None)
    mu_eta = fit_mu_eta(R, X, H, th, q, omega, gamma_dot_per_s, use=scen.used, n_boot=n_boot, seed=seed)
    mu_eta0 = None
    if scen0 is not None:  # the same fit on the zero-lag profile, for the lag's systematic (its interval unused)
        c0 = curv_zero_lag
        try:
            mu_eta0 = fit_mu_eta(c0.R_mm, c0.X_mm, c0.H_mm, c0.theta_rad,
                                 flow_rate_exact(c0.X_mm, c0.H_mm, omega, radius_mm), omega, gamma_dot_per_s,
                                 use=scen0.used, n_boot=2, seed=seed)
        except ClosureError as exc:
            log.info("mu/eta not fitted on the zero-lag profile (%s): no lag systematic for them", exc)
    scen2, mu_eta2 = None, None
    if curv_second is not None:  # another measure of the interface, for the systematics only
        c2 = curv_second
        try:
            q2 = flow_rate_exact(c2.X_mm, c2.H_mm, omega, radius_mm)
            scen2 = fit_scenarios(c2.x_mm, c2.R_mm, c2.theta_rad, q2, c2.valid, min_contrast=min_contrast,
                                  n_boot=2, seed=seed)
            mu_eta2 = fit_mu_eta(c2.R_mm, c2.X_mm, c2.H_mm, c2.theta_rad, q2, omega, gamma_dot_per_s,
                                 use=scen2.used, n_boot=2, seed=seed)
        except ClosureError as exc:
            log.info("the second profile was not fitted (%s): no systematic from it", exc)
    F_paper = force_per_rho(R, X, H, th, omega, gamma_dot_per_s)
    F_fit = force_per_rho(R, X, H, th, omega, gamma_dot_per_s, p_per_s=scen.p_a_per_s)
    with np.errstate(invalid="ignore", divide="ignore"):
        gam_paper, gam_fit = F_paper / (gamma_dot_per_s * R), F_fit / (gamma_dot_per_s * R)
    f12 = fit_F1F2(th, R, gam_paper, lomega.mask, gamma_dot_per_s=gamma_dot_per_s, mu=mu_eta.mu,
                   bin_deg=bin_deg, n_boot=n_boot, seed=seed)
    f12_fit = fit_F1F2(th, R, gam_fit, lomega.mask, gamma_dot_per_s=gamma_dot_per_s,
                       mu=mu_eta.mu_fitted_p, bin_deg=bin_deg, n_boot=n_boot, seed=seed)
    if not f12.theta_deg.size and not f12_fit.theta_deg.size:
        log.warning("F1/F2 (eq. 15) not fitted at %g rpm: the constant-slope range holds %d valid points "
                    "(need %d with a spread of R)", omega_rpm, int(np.sum(lomega.mask & use)), MIN_FIT_POINTS)
    return DrumClosures(scenarios=scen, mu_eta=mu_eta, slope_range=lomega, F1F2=f12,
                        F1F2_fitted_p=f12_fit, gamma_dot_per_s=float(gamma_dot_per_s),
                        scenarios_zero_lag=scen0, best_single_lag=best_single,
                        scenarios_zero_lag_no_reach=scen0_nr, mu_eta_zero_lag=mu_eta0,
                        scenarios_second=scen2, mu_eta_second=mu_eta2,
                        omega_rpm=float(omega_rpm), x_mm=x, q_mm2_per_s=q,
                        q_integrated_mm2_per_s=q_int, q_agreement=agreement,
                        F_per_rho_mm2_per_s2=F_paper, F_per_rho_fitted_p_mm2_per_s2=F_fit)
