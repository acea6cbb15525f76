"""Appendix C on exact, noise-free interfaces (and noisy ones, seeded).

The exact profiles are built here, independently of the code under test:

* a straight chord at distance r0 below the axis with its semi-ellipse, R(s) = sqrt(|Omega|
  (l^2 - s^2) / (2p)), s from the chord's midpoint, uphill positive (physics.md);
* a curved interface from the steady slope law of physics.md, integrated from P on the wall
  (dX/ds = -cos theta, dH/ds = -sin theta) with a high-order ODE solver, its free surface offset
  along the normal by R = sqrt(q/p) (scenario a) or sqrt(q / (p sqrt(sin theta))) (b).

The free surface is sampled on the X grid by inverting the offset curve X_S(s) exactly
(bisection), on its single-valued part only; NaN elsewhere, as an extraction would leave it.

These helpers are shared with test_fitting.py.  (Once closures/steady_drum.py exists, its
``solve_steady_drum`` gives the same interface.)
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from closures.geometry import (UniformCubicSpline, bisect_roots, cubic_design_matrix, curvilinear, foot_points,
                               smooth_profile)
from closures.exceptions import ClosureError
from pipeline.store.drum_output import write_curvilinear

G = 9810.0  # mm/s^2
L = 225.0  # drum radius (mm)
MU = np.tan(np.radians(23.5))


@dataclass(frozen=True)
class ExactDrum:
    """A sampled exact profile and its truth as functions of the arc length s from P."""

    X_mm: np.ndarray
    H_mm: np.ndarray
    S_mm: np.ndarray
    length_mm: float  # arc length from P to Q
    point: Callable  # s -> (X, H, theta)
    R: Callable  # s -> R


def _bisect(fun, target, lo, hi, iters=80):
    """Vectorised bisection for fun(s) = target, fun monotone on [lo, hi] (either direction)."""
    a = np.full(np.shape(target), lo, dtype=float)
    b = np.full(np.shape(target), hi, dtype=float)
    rising = fun(np.array([hi]))[0] > fun(np.array([lo]))[0]
    for _ in range(iters):
        m = 0.5 * (a + b)
        above = (fun(m) > target) == rising
        b, a = np.where(above, m, b), np.where(above, a, m)
    return 0.5 * (a + b)


def _free_surface(X, point, R, length, n_fine=100001):
    """S on the grid X from the offset curve X_S(s) = X(s) - R sin th, on its single-valued part."""
    def surf(s):
        Xs, Hs, th = point(s)
        r = R(s)
        return Xs - r * np.sin(th), Hs + r * np.cos(th)

    ss = np.linspace(0.0, length, n_fine)
    d = np.diff(surf(ss)[0])
    bad = ~(np.isfinite(d) & (d < 0))  # X_S must decrease along s (downhill)
    s_hi = ss[np.argmax(bad)] if bad.any() else length
    S = np.full(X.shape, np.nan)
    ok = (X >= surf(np.array([s_hi]))[0][0]) & (X <= surf(np.array([0.0]))[0][0])
    s_of_X = _bisect(lambda s: surf(s)[0], X[ok], 0.0, s_hi)
    S[ok] = surf(s_of_X)[1]
    return S


def straight_chord(r0_mm=20.0, theta_deg=30.0, omega_rad_s=np.pi / 10, p=14.0, n=1500) -> ExactDrum:
    """A straight interface at distance r0 below the axis with the semi-ellipse of scenario (a)."""
    th = np.radians(theta_deg)
    half = np.sqrt(L ** 2 - r0_mm ** 2)
    Xm, Hm = r0_mm * np.sin(th), -r0_mm * np.cos(th)  # foot of the perpendicular from the axis

    def point(s):  # s = arc length from P
        u = half - np.asarray(s, dtype=float)  # from the midpoint, uphill positive
        return Xm + u * np.cos(th), Hm + u * np.sin(th), np.full(np.shape(u), th)

    def R(s):
        u = half - np.asarray(s, dtype=float)
        return np.sqrt(np.clip(abs(omega_rad_s) * (half ** 2 - u ** 2) / (2 * p), 0, None))

    X = np.linspace(Xm - half * np.cos(th), Xm + half * np.cos(th), n)
    H = X * np.tan(th) - r0_mm / np.cos(th)
    return ExactDrum(X, H, _free_surface(X, point, R, 2 * half), 2 * half, point, R)


def slope_law_drum(omega_rpm=6.0, p=14.0, mu=MU, eta_per_m=10.0, gamma_dot=34.0, phi_P_deg=60.0,
                   n=1500, scenario="a") -> ExactDrum:
    """The steady interface of physics.md's slope law, from P = L (cos phi, sin phi) down to Q."""
    om = abs(omega_rpm) * 2 * np.pi / 60
    a = gamma_dot ** 2 * om / (2 * p * G)
    b = eta_per_m * 1e-3 * gamma_dot ** 2 / (3 * G)

    def theta(X, H):
        R2 = om * np.maximum(L ** 2 - X ** 2 - H ** 2, 0) / (2 * p)
        A, B = 1 - a * H, mu + a * X
        return np.arctan2(B, A) + np.arcsin(b * R2 / np.hypot(A, B))

    def rhs(s, y):
        th = theta(y[0], y[1])
        return [-np.cos(th), -np.sin(th)]

    def wall(s, y):
        return y[0] ** 2 + y[1] ** 2 - L ** 2
    wall.terminal, wall.direction = True, 1

    phi = np.radians(phi_P_deg)
    y0 = [L * np.cos(phi) * (1 - 1e-15), L * np.sin(phi) * (1 - 1e-15)]
    sol = solve_ivp(rhs, (0, 3 * L), y0, method="DOP853", rtol=1e-13, atol=1e-12,
                    dense_output=True, events=wall)
    length = float(sol.t_events[0][0])

    def point(s):
        Xs, Hs = sol.sol(np.clip(np.asarray(s, dtype=float), 0, length))
        return Xs, Hs, theta(Xs, Hs)

    def R(s):
        Xs, Hs, th = point(s)
        q = 0.5 * om * np.maximum(L ** 2 - Xs ** 2 - Hs ** 2, 0)
        if scenario == "a":
            return np.sqrt(q / p)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(np.sin(th) > 0, np.sqrt(q / (p * np.sqrt(np.abs(np.sin(th))))), np.nan)

    X = np.linspace(sol.y_events[0][0][0], y0[0], n)
    H = point(_bisect(lambda s: point(s)[0], X, 0.0, length))[1]
    return ExactDrum(X, H, _free_surface(X, point, R, length), length, point, R)


def noisy(d: ExactDrum, sigma_mm: float, seed: int, step: int = 1) -> tuple[np.ndarray, ...]:
    """The profile sampled every ``step`` points with Gaussian noise on H and S."""
    rng = np.random.default_rng(seed)
    X = d.X_mm[::step]
    return (X, d.H_mm[::step] + rng.normal(0, sigma_mm, X.size),
            d.S_mm[::step] + rng.normal(0, sigma_mm, X.size))


def mirrored(X, H, S):
    return -X[::-1], H[::-1], S[::-1]


# ------------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def chord():
    return straight_chord()


@pytest.fixture(scope="module")
def curved():
    return slope_law_drum()


@pytest.mark.parametrize("sign", [1, -1])
def test_straight_chord_R_within_1e_3_of_the_semi_ellipse(chord, sign):
    X, H, S = (chord.X_mm, chord.H_mm, chord.S_mm) if sign > 0 else mirrored(chord.X_mm, chord.H_mm, chord.S_mm)
    c = curvilinear(X, H, S, radius_mm=L, omega_sign=sign)
    half = chord.length_mm / 2
    s = half - c.x_mm  # from the midpoint, uphill positive
    inner = np.abs(s) < 0.9 * half
    assert c.x0_kind == "P"
    XP, HP, _ = chord.point(np.array([0.0]))
    assert c.x0_X_mm == pytest.approx(sign * XP[0], abs=1e-6)
    assert c.x0_H_mm == pytest.approx(HP[0], abs=1e-6)
    assert c.valid[inner].all()
    np.testing.assert_allclose(c.R_mm[inner], chord.R(c.x_mm[inner]), rtol=1e-3)
    np.testing.assert_allclose(c.theta_deg, 30.0, atol=1e-4)
    # x is the arc length from P: the interface point at x is the exact one
    Xt, Ht, _ = chord.point(c.x_mm)
    np.testing.assert_allclose(c.X_mm, sign * Xt, atol=1e-6)
    np.testing.assert_allclose(c.H_mm, Ht, atol=1e-6)
    assert c.x_mm[-1] == pytest.approx(chord.length_mm, abs=1e-6)
    assert np.all(np.diff(c.x_mm) > 0)


def test_straight_chord_end_where_the_free_surface_folds_is_masked(chord):
    """Near Q the offset surface folds back (dX_S/ds changes sign): no single-valued S there."""
    c = curvilinear(chord.X_mm, chord.H_mm, chord.S_mm, radius_mm=L)
    s = chord.length_mm / 2 - c.x_mm
    assert not c.valid[s < -0.999 * chord.length_mm / 2].any()
    assert np.all(np.isnan(c.R_mm[~c.valid]))


def test_folded_free_surface_given_as_its_upper_envelope_is_masked():
    """An extraction that keeps the top of a folded surface: the normals there are masked."""
    d = straight_chord(omega_rad_s=2 * np.pi / 10, p=6.0)  # thick layer: a wide fold near Q
    ss = np.linspace(0, d.length_mm, 400001)
    Xp, Hp, th = d.point(ss)
    XS, ZS = Xp - d.R(ss) * np.sin(th), Hp + d.R(ss) * np.cos(th)
    S = np.full(d.X_mm.shape, -np.inf)
    k = np.clip(np.searchsorted(d.X_mm, XS), 0, d.X_mm.size - 1)  # upper envelope, binned
    np.maximum.at(S, k, ZS)
    S[~np.isfinite(S)] = np.nan
    c = curvilinear(d.X_mm, d.H_mm, S, radius_mm=L)
    s = d.length_mm / 2 - c.x_mm
    fold_start = ss[np.argmax(np.diff(XS) >= 0)]  # X_S stops decreasing along s: the fold
    folded = c.x_mm > fold_start
    assert folded.any() and not c.valid[folded & (s < -0.999 * d.length_mm / 2)].any()
    good = c.valid & (np.abs(s) < 0.9 * d.length_mm / 2)
    np.testing.assert_allclose(c.R_mm[good], d.R(c.x_mm[good]), rtol=2e-3)


def test_slope_law_interface_gives_R_theta_and_x_exactly(curved):
    c = curvilinear(curved.X_mm, curved.H_mm, curved.S_mm, radius_mm=L)
    half = curved.length_mm / 2
    inner = np.abs(c.x_mm - half) < 0.9 * half
    assert c.x0_kind == "P"
    assert c.valid[inner].all()
    np.testing.assert_allclose(c.R_mm[inner], curved.R(c.x_mm[inner]), rtol=1e-3)
    Xt, Ht, tht = curved.point(c.x_mm)
    np.testing.assert_allclose(c.theta_deg[inner], np.degrees(tht[inner]), atol=1e-3)
    np.testing.assert_allclose(c.X_mm, Xt, atol=1e-3)
    assert c.x_mm[-1] == pytest.approx(curved.length_mm, abs=1e-3)
    assert c.theta_deg.max() > 55 and c.theta_deg.min() < 0  # the strongly varying 6 rpm slope


def test_mirrored_drum_gives_the_mirrored_profile(curved):
    c = curvilinear(curved.X_mm, curved.H_mm, curved.S_mm, radius_mm=L, omega_sign=+1)
    m = curvilinear(*mirrored(curved.X_mm, curved.H_mm, curved.S_mm), radius_mm=L, omega_sign=-1)
    assert m.omega_sign == -1 and m.x0_kind == "P"
    np.testing.assert_allclose(m.x_mm, c.x_mm, atol=1e-9)
    np.testing.assert_allclose(m.X_mm, -c.X_mm, atol=1e-9)
    np.testing.assert_allclose(m.theta_deg, c.theta_deg, atol=1e-7)
    np.testing.assert_allclose(m.R_mm, c.R_mm, atol=1e-7, equal_nan=True)
    assert m.x0_X_mm == pytest.approx(-c.x0_X_mm)


def test_lower_half_view_starts_at_the_uppermost_point_seen(curved):
    """The left half (X < 0) does not see P: x = 0 at the uppermost interface point in view."""
    half = curved.X_mm < 0
    c = curvilinear(curved.X_mm[half], curved.H_mm[half], curved.S_mm[half], radius_mm=L)
    assert c.x0_kind == "uppermost"
    assert c.x0_X_mm == pytest.approx(curved.X_mm[half].max())
    s_top = _bisect(lambda s: curved.point(s)[0], np.array([c.x0_X_mm]), 0.0, curved.length_mm)[0]
    s = s_top + c.x_mm  # the true arc length from P
    Xt, _, _ = curved.point(s)
    np.testing.assert_allclose(c.X_mm, Xt, atol=1e-3)
    inner = s < 0.9 * curved.length_mm
    assert c.valid[inner].all()  # the normals lean uphill: they reach the free surface in view
    np.testing.assert_allclose(c.R_mm[inner], curved.R(s[inner]), rtol=1e-3)


def test_given_origin(curved):
    c = curvilinear(curved.X_mm, curved.H_mm, curved.S_mm, radius_mm=L, x0=50.0)
    assert c.x0_kind == "given" and c.x0_X_mm == 50.0
    i = np.argmin(np.abs(c.X_mm - 50.0))
    assert abs(c.x_mm[i]) < 0.5
    assert np.all(np.diff(c.x_mm) > 0) and c.x_mm[0] < 0  # uphill of the origin x < 0


def test_noisy_profile_recovers_R_and_theta_with_honest_errors(curved):
    """0.3 mm noise on H and S sampled every 0.56 mm, about the camera's 0.468 mm (seeded)."""
    X, H, S = noisy(curved, 0.3, seed=1, step=2)
    c = curvilinear(X, H, S, radius_mm=L)
    assert c.H_noise_mm == pytest.approx(0.3, rel=0.1)
    assert c.S_noise_mm == pytest.approx(0.3, rel=0.1)
    central = c.valid & (c.x_mm > 0.1 * curved.length_mm) & (c.x_mm < 0.9 * curved.length_mm)
    Xt, Ht, tht = curved.point(c.x_mm)
    dth = c.theta_deg - np.degrees(tht)
    assert np.sqrt(np.mean(dth[central] ** 2)) < 0.3
    assert np.sqrt(np.mean((c.R_mm - curved.R(c.x_mm))[central] ** 2)) < 0.15
    z = dth[c.valid] / c.theta_std_deg[c.valid]  # the slope's standard error is about right
    assert 0.5 < np.sqrt(np.mean(z ** 2)) < 2.0
    assert c.valid.sum() > 0.95 * c.x_mm.size


def test_smoothing_fit_reproduces_parabolas_for_any_penalty():
    X = np.linspace(-100.0, 150.0, 400)
    y = 3.0 + 0.4 * X - 2e-3 * X ** 2
    for lam in ("gcv", 0.0, 1.0, 1e4):
        f = smooth_profile(X, y, lam)
        np.testing.assert_allclose(f(X), y, atol=1e-7)
        np.testing.assert_allclose(f(X, 1), 0.4 - 4e-3 * X, atol=1e-6)


def test_uniform_cubic_splines_are_scipys_bsplines():
    """The numpy basis and its derivatives equal scipy's BSpline on the same uniform knots, inside
    the knot range and extrapolated (the end polynomials)."""
    from scipy.interpolate import BSpline

    x0, h, n_int = -3.0, 0.7, 9
    t = x0 + h * np.arange(-3, n_int + 4)
    rng = np.random.default_rng(3)
    coef = rng.normal(size=(n_int + 3, 2))
    ours = UniformCubicSpline(x0, h, n_int, coef)
    X = np.concatenate([np.linspace(x0 - 1.0, x0 + n_int * h + 1.0, 301), x0 + h * np.arange(n_int + 1)])
    for nu in range(4):
        at = X if nu < 3 else X[:301]  # the third derivative jumps at the knots: either side is right there
        ref = BSpline(t, coef, 3)(at, nu)
        np.testing.assert_allclose(ours(at, nu), ref, rtol=1e-11, atol=1e-11)
        np.testing.assert_allclose(cubic_design_matrix(at, x0, h, n_int, nu), BSpline(t, np.eye(n_int + 3), 3)(at, nu), atol=1e-11)
    inside = X[(X >= x0) & (X <= x0 + n_int * h)]
    np.testing.assert_allclose(cubic_design_matrix(inside, x0, h, n_int), BSpline.design_matrix(inside, t, 3).toarray(), atol=1e-14)
    np.testing.assert_allclose(cubic_design_matrix(inside, x0, h, n_int).sum(axis=1), 1.0, atol=1e-14)  # a partition of unity


def test_bisection_finds_every_root_to_its_tolerance():
    c = np.linspace(0.1, 50.0, 40)
    roots = bisect_roots(lambda u: u ** 3 - c, np.zeros_like(c), np.full_like(c, 4.0))
    np.testing.assert_allclose(roots, np.cbrt(c), atol=1e-12)
    # a root at a bracket's end, and a decreasing function
    np.testing.assert_allclose(bisect_roots(lambda u: 2.0 - u, np.array([0.0, 2.0]), np.array([2.0, 5.0])), 2.0,
                               atol=1e-12)


def test_foot_points_lie_on_the_normal_and_on_the_surface():
    """For a straight interface under a parabolic free surface, each foot point satisfies the
    orthogonality condition and lies on S, to the bisection's tolerance."""
    X = np.linspace(-100.0, 100.0, 300)
    S_fit = smooth_profile(X, 30.0 + 0.5 * X - 1e-3 * X ** 2, 0.0)
    Xp = np.linspace(-80.0, 80.0, 33)
    th = np.full_like(Xp, np.arctan(0.5))
    Hp = 20.0 + 0.5 * Xp
    XS, ZS = foot_points(Xp, Hp, th, S_fit, (X[0], X[-1]))
    assert np.all(np.isfinite(XS))
    np.testing.assert_allclose((Xp - XS) * np.cos(th) + (Hp - ZS) * np.sin(th), 0.0, atol=1e-9)
    np.testing.assert_allclose(ZS, 30.0 + 0.5 * XS - 1e-3 * XS ** 2, atol=1e-8)


def test_bad_input_is_refused(chord):
    X, H, S = chord.X_mm, chord.H_mm, chord.S_mm
    with pytest.raises(ClosureError, match="one length"):
        curvilinear(X, H[:-1], S, radius_mm=L)
    with pytest.raises(ClosureError, match="monotone"):
        curvilinear(np.r_[X[:10], X[5]], H[:11], S[:11], radius_mm=L)
    with pytest.raises(ClosureError, match="no layer"):
        curvilinear(X, np.full_like(H, np.nan), S, radius_mm=L)
    with pytest.raises(ClosureError, match="Omega = 0"):
        curvilinear(X, H, S, radius_mm=L, omega_sign=0)
    with pytest.raises(ClosureError, match="omega_rpm"):  # rises to the right: not for Omega < 0
        curvilinear(X, H, S, radius_mm=L, omega_sign=-1)
    with pytest.raises(ClosureError, match="x0"):
        curvilinear(X, H, S, radius_mm=L, x0=1000.0)
    with pytest.raises(ClosureError, match="smoothing"):
        curvilinear(X, H, S, radius_mm=L, smoothing="lots")


def test_write_curvilinear_layout(tmp_path, chord):
    c = curvilinear(chord.X_mm, chord.H_mm, chord.S_mm, radius_mm=L)
    with h5py.File(tmp_path / "out.h5", "w") as f:
        write_curvilinear(f.create_group("interfaces/curvilinear"), c, np.zeros_like(c.x_mm))
    with h5py.File(tmp_path / "out.h5", "r") as f:
        g = f["interfaces/curvilinear"]
        for name, units in [("x_mm", "mm"), ("X_mm", "mm"), ("theta_deg", "deg"), ("R_mm", "mm"),
                            ("q_mm2_per_s", "mm^2/s")]:
            assert g[name].attrs["units"] == units and g[name].shape == c.x_mm.shape
        assert g.attrs["x0_kind"] == "P"
        assert g.attrs["x0_X_mm"] == pytest.approx(c.x0_X_mm)


@pytest.mark.parametrize("seed", [1, 2])
def test_x_and_theta_across_the_unseen_centre_of_two_half_views(curved, seed):
    """Two half views: the slope-law profile (6 rpm) seen every 2.7 mm with 0.3 mm of noise (the
    paper's error on H and S, seeded), nothing seen for 28 mm about the centre.  Truth: the exact
    arc length from P and slope of the profile.  x must go on across the gap and theta be right at
    its edges; R is not stated on the bridge."""
    X, H, S = noisy(curved, 0.3, seed=seed, step=9)
    seen = (X < -2.0) | (X > 26.0)
    c = curvilinear(X[seen], H[seen], S[seen], radius_mm=L)
    s_true = _bisect(lambda s: curved.point(s)[0], c.X_mm, 0.0, curved.length_mm)
    assert c.x0_kind == "P"
    assert np.max(np.abs(c.x_mm - s_true)) < 1.5  # mm, over the whole profile, across the gap
    th_true = np.degrees(curved.point(s_true)[2])
    near = np.abs(c.X_mm - 12.0) < 14.0 + 15.0  # the gap's edges and 15 mm beyond
    assert np.max(np.abs(c.theta_deg - th_true)[near]) < 2.5
    assert np.all(np.diff(c.x_mm) > 0)
    assert not c.valid[np.abs(c.X_mm - 12.0) < 14.0 + 2.0].any()  # no R measured on the bridge
    inner = c.valid & (c.x_mm > 0.1 * curved.length_mm) & (c.x_mm < 0.9 * curved.length_mm)
    assert np.sqrt(np.mean((c.R_mm - curved.R(c.x_mm))[inner] ** 2)) < 0.5
