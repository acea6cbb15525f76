"""Appendix C: the curvilinear coordinate x, the slope theta and the normal thickness R.

Input: the static/flowing interface H(X) and the free surface S(X), sampled on a common X grid in
the gravity frame (origin on the drum axis, X to the right, Z up, mm; NaN where not seen).  For
Omega > 0 (the right side rises) the layer flows down to the left and its top point P
is on the wall at the right; for Omega < 0 everything is mirrored (X -> -X), computed in that
flow frame, and the abscissae are mapped back.  So in every case

* ``x(X) = integral from X to X_0 of sqrt(1 + H'(y)^2) dy`` grows downhill from the origin X_0
  (P when P is in view),
* ``theta = atan(dH/dX)`` in the flow frame: the angle by which the interface descends along x,
  positive in the upper part of a drum, whichever way the drum turns,
* ``R`` is the distance from the interface point P_H to the free-surface point P_S along the
  normal to the interface (appendix C: P_S P_H orthogonal to e_x).

The slope is taken from a penalised cubic B-spline fit of H(X) (a P-spline) whose smoothing is
chosen from the data by generalised cross-validation (GCV), not from raw differences; S(X) gets the
same treatment so that the orthogonality condition has a single, well-bracketed root.  Both fits
reproduce lines and parabolas exactly and follow noise-free data to the spline's approximation
error (R within ~1e-5 relative on exact drum profiles sampled every 0.3 mm).  The fit's own noise
estimate gives each slope a standard error; the few end points whose slope it cannot pin down
are flagged not valid.  Where the samples have a gap (the unseen centre between two half views),
each run of samples gets its own fit and a cubic bridge joins them with their values and slopes
over the gap and one knot interval either side (:class:`PiecewiseFit`): x runs on across the gap
and theta stays continuous, and no R is stated on the bridge.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.polynomial.legendre import leggauss

from closures.exceptions import ClosureError

MIN_POINTS = 8  # fewest seen interface points worth a smoothing fit
MAX_INTERVALS = 200  # knot intervals of the smoothing fits (k^3 linear algebra)
LAM_MIN = 1e-12  # the smallest penalty weight of the smoothing fits, relative to its natural scale
GAP_SPACINGS = 6.0  # a gap in the samples wider than this many median spacings splits the fits


@dataclass(frozen=True)
class Curvilinear:
    """Appendix C profiles along the interface, ordered by x (from the top point downhill).

    All arrays are 1-D of one length N: the interface points that were seen (finite H), plus the
    top point P itself (x = 0, R = 0) when P is in view.

    Attributes
    ----------
    x_mm : (N,) curvilinear coordinate, 0 at the origin (``x0_*``), growing downhill (mm).
    X_mm : (N,) abscissa of the interface point in the gravity frame (mm).
    H_mm : (N,) height of the interface point, from the smoothing fit (mm).  The smoothed H, not
        the raw samples: x, theta and H are then mutually consistent (dX/dx = -cos theta ...).
    theta_deg : (N,) slope in the flow frame, atan(dH/dX) for Omega > 0 and atan(-dH/dX) for
        Omega < 0 (deg).
    R_mm : (N,) thickness along the normal (mm); NaN where not measured.
    valid : (N,) bool, True where R was measured and the slope is reliable (see
        ``max_theta_std_deg``).
    theta_std_deg : (N,) standard error of the slope from the smoothing fit (deg; inf on the bridge
        across a gap, where the slope is not measured).
    XS_mm, ZS_mm : (N,) the free-surface point P_S that R ends on (gravity frame, mm; NaN if none).
    x0_X_mm, x0_H_mm : where x = 0 is (gravity frame, mm).
    x0_kind : "P" if the top point P (the interface meets the wall, H = S) is in view,
        "uppermost" if x = 0 is the uppermost interface point seen, "given" if set by the caller.
    omega_sign : +1 (layer flows to the left) or -1 (mirrored, flows to the right).
    H_noise_mm, S_noise_mm : noise estimates of the smoothing fits, sqrt(RSS / (n - tr H)) (mm).

    Examples
    --------
    >>> from closures import Bonamy, solve_steady_drum
    >>> d = solve_steady_drum(Bonamy(p_per_s=14.0), 4.0, n_points=401)
    >>> c = curvilinear(d.X_mm, d.H_mm, d.S_mm, radius_mm=225.0)
    >>> c.x0_kind, c.R_mm.shape
    ('P', (401,))
    """

    x_mm: np.ndarray
    X_mm: np.ndarray
    H_mm: np.ndarray
    theta_deg: np.ndarray
    R_mm: np.ndarray
    valid: np.ndarray
    theta_std_deg: np.ndarray
    XS_mm: np.ndarray
    ZS_mm: np.ndarray
    x0_X_mm: float
    x0_H_mm: float
    x0_kind: str
    omega_sign: int
    H_noise_mm: float
    S_noise_mm: float

    @property
    def theta_rad(self) -> np.ndarray:
        return np.radians(self.theta_deg)

    @property
    def X_flow_mm(self) -> np.ndarray:
        """X in the flow frame (mirrored when Omega < 0): the X of physics.md's formulas."""
        return self.omega_sign * self.X_mm


def curvilinear(X_mm, H_mm, S_mm, *, radius_mm: float, omega_sign: float = 1.0,
                smoothing: str | float = "gcv", x0: float | None = None,
                wall_tol_mm: float | None = None, max_theta_std_deg: float = 1.0) -> Curvilinear:
    """Appendix C: x(X), theta(X) and R(x) from sampled interface and free-surface profiles.

    Parameters
    ----------
    X_mm, H_mm, S_mm : (M,) array_like
        Common abscissa grid (finite, strictly monotone) and the interface and free-surface
        heights on it (gravity frame, mm; NaN where not seen).
    radius_mm : float
        Drum radius L (mm).
    omega_sign : float
        Sign of Omega (only the sign is used): > 0 the layer flows to the left (physics.md),
        < 0 the mirror image.
    smoothing : "gcv" or float
        "gcv": smoothing chosen by generalised cross-validation; a number is the penalty weight
        relative to its natural scale (see :func:`smooth_profile`); 0 is no penalty.
    x0 : float, optional
        Gravity-frame X (mm) of the origin of x; by default P if in view, else the uppermost
        interface point seen.
    wall_tol_mm : float, optional
        P counts as in view when the uppermost interface point seen lies within this distance of
        the rim; default 1 % of the radius.
    max_theta_std_deg : float
        Points whose slope has a larger standard error (from the fit's noise estimate) are not
        valid: the last few samples at either end of a noisy profile, where the fit's end
        polynomial rests on a handful of points.

    Returns
    -------
    Curvilinear

    Raises
    ------
    ClosureError
        Bad arrays, too few interface or free-surface points, an interface that descends the wrong
        way for the sign of Omega, or an origin outside the profile.

    Examples
    --------
    >>> import numpy as np
    >>> from closures import Bonamy, solve_steady_drum
    >>> d = solve_steady_drum(Bonamy(p_per_s=14.0), 4.0, n_points=401)
    >>> c = curvilinear(d.X_mm, d.H_mm, d.S_mm, radius_mm=225.0)
    >>> R = np.interp(d.x_centre_mm, c.x_mm, c.R_mm)
    >>> bool(abs(R - d.R_centre_mm) < 0.05)  # mm
    True
    """
    X, H, S = _check_profiles(X_mm, H_mm, S_mm)
    if not np.isfinite(radius_mm) or radius_mm <= 0:
        raise ClosureError(f"drum radius must be > 0, got {radius_mm}")
    if not omega_sign or not np.isfinite(omega_sign):
        raise ClosureError("Omega = 0: the drum must turn for a steady surface flow")
    sign = 1 if omega_sign > 0 else -1
    wall_tol = 0.01 * radius_mm if wall_tol_mm is None else float(wall_tol_mm)

    Xf = sign * X  # flow frame: the layer flows towards -Xf
    order = np.argsort(Xf)
    Xf, H, S = Xf[order], H[order], S[order]
    seen_H, seen_S = np.isfinite(H), np.isfinite(S)
    if seen_H.sum() < MIN_POINTS:
        raise ClosureError(f"no layer found: only {seen_H.sum()} interface points seen (need {MIN_POINTS})")
    if seen_S.sum() < MIN_POINTS:
        raise ClosureError(f"no layer found: only {seen_S.sum()} free-surface points seen (need {MIN_POINTS})")

    # one fit per run of samples between gaps, bridged across them (:func:`smooth_pieces`)
    H_fit = smooth_pieces(Xf[seen_H], H[seen_H], smoothing)
    S_fit = smooth_pieces(Xf[seen_S], S[seen_S], smoothing)
    X_pts = Xf[seen_H]
    X_pts = X_pts[np.any((X_pts[:, None] >= H_fit.bounds[:, 0]) & (X_pts[:, None] <= H_fit.bounds[:, 1]), axis=1)]
    slope = H_fit(X_pts, 1)
    if np.median(slope) <= 0:
        way = "left" if sign > 0 else "right"
        raise ClosureError(f"the interface does not descend to the {way} as Omega's sign says "
                         "(check the sign of drum.omega_rpm)")

    x0_Xf, x0_kind = _origin(X_pts, H_fit, radius_mm, wall_tol, None if x0 is None else sign * x0)
    if x0_kind == "P":  # the top point itself closes the profile, replacing samples next to it
        X_pts = np.append(X_pts[X_pts < x0_Xf - 0.5 * np.median(np.diff(X_pts))], x0_Xf)
    H_pts = H_fit(X_pts)
    slope = H_fit(X_pts, 1)
    theta = np.arctan(slope)
    theta_std = np.degrees(H_fit.std(X_pts, 1) / (1.0 + slope ** 2))
    x = arc_length(H_fit, X_pts, x0_Xf)

    XS, ZS = foot_points(X_pts, H_pts, theta, S_fit, (Xf[seen_S][0], Xf[seen_S][-1]))
    R = (XS - X_pts) * -np.sin(theta) + (ZS - H_pts) * np.cos(theta)
    R[S_fit.near_gap(np.nan_to_num(XS))] = np.nan  # the normal meets S on a bridge: not measured
    if x0_kind == "P":
        XS[-1], ZS[-1], R[-1] = X_pts[-1], H_pts[-1], 0.0  # H = S at P by definition
    valid = mask_folds(XS, np.isfinite(R) & (R >= 0)) & (theta_std <= max_theta_std_deg)
    valid &= ~H_fit.near_gap(X_pts)  # x and theta go on across a gap; R there is not measured
    R = np.where(valid, R, np.nan)

    down = np.argsort(x, kind="stable")
    return Curvilinear(
        x_mm=x[down], X_mm=sign * X_pts[down], H_mm=H_pts[down], theta_deg=np.degrees(theta[down]),
        R_mm=R[down], valid=valid[down], theta_std_deg=theta_std[down], XS_mm=sign * XS[down],
        ZS_mm=ZS[down],
        x0_X_mm=float(sign * x0_Xf), x0_H_mm=float(H_fit(x0_Xf)), x0_kind=x0_kind, omega_sign=sign,
        H_noise_mm=H_fit.sigma, S_noise_mm=S_fit.sigma)


def _check_profiles(X_mm, H_mm, S_mm) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    X, H, S = (np.asarray(a, dtype=float) for a in (X_mm, H_mm, S_mm))
    if X.ndim != 1 or H.shape != X.shape or S.shape != X.shape:
        raise ClosureError(f"X_mm, H_mm and S_mm must be 1-D of one length, got shapes "
                         f"{X.shape}, {H.shape}, {S.shape}")
    if not np.all(np.isfinite(X)):
        raise ClosureError("X_mm must be finite (mark unseen points with NaN in H_mm or S_mm)")
    d = np.diff(X)
    if X.size > 1 and not (np.all(d > 0) or np.all(d < 0)):
        raise ClosureError("X_mm must be strictly monotone")
    return X, H, S


def cubic_basis(X: np.ndarray, x0: float, h: float, n_int: int, nu: int = 0
                ) -> tuple[np.ndarray, np.ndarray]:
    """The four cubic B-splines on uniform knots that are nonzero at each X, and their nu-th
    derivatives.

    The knots are x0 + h j (j = -3 .. n_int + 3); basis function i (0 <= i < n_int + 3) is
    supported on [x0 + h (i - 3), x0 + h (i + 1)].  On the knot interval j (x0 + h j <= X <
    x0 + h (j + 1), u = (X - x0) / h - j) the functions j .. j + 3 are the uniform cubic B-spline
    pieces (1 - u)^3 / 6, (3u^3 - 6u^2 + 4) / 6, (-3u^3 + 3u^2 + 3u + 1) / 6, u^3 / 6.  Outside
    [x0, x0 + h n_int] the end intervals' polynomials run on (the spline extrapolates with its end
    polynomials, as scipy's BSpline does).

    Returns
    -------
    first : (n,) int, the index of the first of the four functions (the knot interval j)
    values : (n, 4) float, the functions' nu-th derivatives at X (per mm^nu)
    """
    X = np.asarray(X, dtype=float)
    v = (X - x0) / h
    j = np.clip(np.floor(v), 0, n_int - 1).astype(np.intp)
    u = v - j
    if nu == 0:
        w = [(1 - u) ** 3 / 6, (3 * u ** 3 - 6 * u ** 2 + 4) / 6, (-3 * u ** 3 + 3 * u ** 2 + 3 * u + 1) / 6,
             u ** 3 / 6]
    elif nu == 1:
        w = [-(1 - u) ** 2 / 2, (3 * u ** 2 - 4 * u) / 2, (-3 * u ** 2 + 2 * u + 1) / 2, u ** 2 / 2]
    elif nu == 2:
        w = [1 - u, 3 * u - 2, 1 - 3 * u, u]
    elif nu == 3:
        one = np.ones_like(u)
        w = [-one, 3 * one, -3 * one, one]
    else:
        w = [np.zeros_like(u)] * 4
    return j, np.stack(w, axis=-1) / h ** nu


def cubic_design_matrix(X, x0: float, h: float, n_int: int, nu: int = 0) -> np.ndarray:
    """(n, n_int + 3) matrix of every basis function's nu-th derivative at X (:func:`cubic_basis`'s
    knots): the design matrix of a least-squares fit on them."""
    X = np.atleast_1d(np.asarray(X, dtype=float))
    j, w = cubic_basis(X, x0, h, n_int, nu)
    B = np.zeros((X.size, n_int + 3))
    B[np.arange(X.size)[:, None], j[:, None] + np.arange(4)] = w
    return B


@dataclass(frozen=True)
class UniformCubicSpline:
    """y(X) = sum_i coef[i] B_i(X), cubic B-splines on the knots x0 + h j (:func:`cubic_basis`).

    ``coef`` is (n_int + 3,) for one spline or (n_int + 3, m) for m of them on the same knots.
    """

    x0: float
    h: float
    n_int: int
    coef: np.ndarray = field(repr=False)

    def __call__(self, X, nu: int = 0):
        X = np.asarray(X, dtype=float)
        j, w = cubic_basis(X.ravel(), self.x0, self.h, self.n_int, nu)
        c = self.coef[j[:, None] + np.arange(4)]  # (n, 4) or (n, 4, m)
        y = np.einsum("nk,nk...->n...", w, c)
        return y.reshape(X.shape + self.coef.shape[1:])


@dataclass(frozen=True)
class ProfileFit:
    """A smoothing fit y(X): call it like a spline, ``fit(X, nu)``; ``fit.std(X, nu)`` is the
    standard error of its nu-th derivative from the noise estimate ``sigma`` (mm).

    With coefficient covariance sigma^2 W W' (W = L^-T U diag(f sqrt(1 - d ev)), see :func:`smooth_profile`),
    the variance at X of the nu-th derivative is sigma^2 |b_nu(X) W|^2.
    """

    spline: UniformCubicSpline
    sigma: float
    W: np.ndarray = field(repr=False)

    def __call__(self, X, nu: int = 0):
        return self.spline(X, nu)

    def std(self, X, nu: int = 0) -> np.ndarray:
        X = np.atleast_1d(np.asarray(X, dtype=float))
        j, w = cubic_basis(X, self.spline.x0, self.spline.h, self.spline.n_int, nu)
        bW = np.einsum("nk,nkm->nm", w, self.W[j[:, None] + np.arange(4)])  # b_nu(X) W, (n, k)
        return self.sigma * np.sqrt(np.sum(bW ** 2, axis=1))


def smooth_profile(X: np.ndarray, y: np.ndarray, smoothing: str | float) -> ProfileFit:
    """A penalised cubic B-spline fit y(X) (a P-spline), smoothing chosen by GCV or given.

    Cubic B-splines on uniform knots (about one interval per three samples, at most
    ``MAX_INTERVALS``; three more on either side beyond the data) with a third-order difference
    penalty on the coefficients (Eilers & Marx 1996): the coefficients minimise
    ``|y - B a|^2 + lam |D3 a|^2``.  The penalty vanishes on quadratics, so lines and parabolas
    are reproduced for any lam, and the fit imposes no boundary condition (a natural smoothing
    spline forces y'' = 0 at the ends).  With "gcv" lam minimises the generalised
    cross-validation score n RSS / (n - tr H)^2 (Craven & Wahba 1979), which needs no noise
    level; after one Demmler-Reinsch diagonalisation every trial costs O(intervals), so it is
    scanned on a log grid (0.1 decade), then on a 0.0005-decade grid between the best point's
    neighbours.  A number is lam relative to trace(B'B)/trace(D'D); 0 is the unpenalised
    least-squares spline.  The noise estimate is sigma^2 = RSS / (n - tr H).  The spline
    extrapolates with its end polynomials.

    Kept rather than ``scipy.interpolate.make_smoothing_spline`` (GCV): on a noisy cubic profile
    (400 points, 0.5 mm noise) its slope error is 0.09 deg rms against scipy's 0.6 deg, and it
    gives the standard error of each derivative (:meth:`ProfileFit.std`), which scipy's does not.
    """
    if isinstance(smoothing, str) and smoothing != "gcv":
        raise ClosureError(f"smoothing must be \"gcv\" or a number >= 0, got {smoothing!r}")
    if not isinstance(smoothing, str) and not float(smoothing) >= 0:
        raise ClosureError(f"smoothing must be \"gcv\" or a number >= 0, got {smoothing!r}")
    n = X.size
    n_int = int(np.clip(n // 3, 4, MAX_INTERVALS))
    h = (X[-1] - X[0]) / n_int
    B = cubic_design_matrix(X, X[0], h, n_int)
    k = B.shape[1]
    D = np.diff(np.eye(k), 3, axis=0)
    BtB, P, Bty = B.T @ B, D.T @ D, B.T @ y
    scale = np.trace(BtB) / np.trace(P)
    # Demmler-Reinsch: M = BtB + d P = L L', L^-1 P L^-T = U diag(ev) U'; then for any lam >= d
    # the fit is a = L^-T U diag(f) U' L^-1 B'y with f = 1 / (1 + (lam - d) ev).  The small d P
    # keeps L defined where knot intervals hold no sample (a gap in the profile, e.g. the unseen
    # centre between two half views) and leaves the coefficients there to the penalty, as the fit
    # itself does: a ridge (d I) would pull them towards H = 0 instead.  tr H = sum f (1 - d ev)
    # and RSS carries the matching -d a'Pa, both exact.
    d = LAM_MIN * scale
    L = np.linalg.cholesky(BtB + d * P)
    Li = np.linalg.solve(L, np.eye(k))
    ev, U = np.linalg.eigh(Li @ P @ Li.T)
    ev = np.clip(ev, 0.0, 1.0 / d)  # a'Pa <= a'(BtB + d P)a / d
    z = U.T @ (Li @ Bty)
    yy = float(y @ y)

    def rss(lam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """RSS and tr H for each lam >= d, (m,) -> (m,), (m,)."""
        f = 1.0 / (1.0 + np.multiply.outer(np.maximum(lam - d, 0.0), ev))
        r = yy - 2.0 * (f @ (z * z)) + (f * f) @ (z * z) - d * ((f * f) @ (ev * z * z))
        return np.maximum(r, 0.0), (f * (1.0 - d * ev)).sum(axis=-1)

    def gcv(u: np.ndarray) -> np.ndarray:
        r, tr = rss(10.0 ** u * scale)
        return n * r / np.maximum(n - tr, 1e-9) ** 2

    if isinstance(smoothing, str):
        grid = np.linspace(math.log10(LAM_MIN), 6.0, 181)
        j = int(np.argmin(gcv(grid)))
        fine = np.linspace(grid[max(j - 1, 0)], grid[min(j + 1, grid.size - 1)], 401)
        lam = 10.0 ** fine[int(np.argmin(gcv(fine)))] * scale
    else:
        lam = max(float(smoothing), LAM_MIN) * scale
    f = 1.0 / (1.0 + (lam - d) * ev)
    W = np.linalg.solve(L.T, U * f)
    r, tr = (float(a[0]) for a in rss(np.array([lam])))
    sigma = float(np.sqrt(r / max(n - tr, 1.0)))
    # the coefficients' covariance sigma^2 (BtB + lam P)^-1 BtB (BtB + lam P)^-1 = sigma^2 Wc Wc'
    Wc = W * np.sqrt(np.clip(1.0 - d * ev, 0.0, 1.0))
    return ProfileFit(spline=UniformCubicSpline(float(X[0]), float(h), n_int, W @ z), sigma=sigma, W=Wc)


def gap_edges(X: np.ndarray, spacings: float = GAP_SPACINGS) -> np.ndarray:
    """Indices i where (X[i], X[i+1]) is a gap: wider than ``spacings`` median spacings.

    ``X`` ascending, (n,).  A gap is where no knot interval of one smoothing fit would hold a
    sample (the fit's knots are about three samples apart): the unseen centre between two half
    views, or a band of columns not seen.
    """
    dX = np.diff(X)
    if dX.size == 0:
        return np.zeros(0, dtype=int)
    return np.flatnonzero(dX > spacings * np.median(dX))


@dataclass(frozen=True)
class PiecewiseFit:
    """Smoothing fits of the runs of samples between gaps, bridged across each gap.

    Inside a run (and beyond the outer ends) the run's :class:`ProfileFit`.  Across a gap, and
    over one knot interval of each run next to it (where a run's fit rests on its end polynomial
    and a handful of samples, and its slope follows their noise), the cubic Hermite curve that
    joins the runs' fits with their values and slopes: continuous with its slope, and no fit is
    asked to reach across samples it does not have.  Nothing is measured on a bridge:
    ``near_gap`` marks it, and ``std`` there is inf.

    Attributes
    ----------
    pieces : the runs' fits, in increasing X.
    bounds : (m, 2) first and last sample X of each run (mm).
    joins : (m - 1, 2) where each bridge starts and ends (mm).
    sigma : the runs' pooled noise estimate (mm).
    """

    pieces: tuple
    bounds: np.ndarray
    joins: np.ndarray
    sigma: float

    def in_gap(self, X) -> np.ndarray:
        """True where X lies strictly between two runs' samples."""
        X = np.asarray(X, dtype=float)
        return np.any((X[..., None] > self.bounds[:-1, 1]) & (X[..., None] < self.bounds[1:, 0]), axis=-1)

    def near_gap(self, X) -> np.ndarray:
        """True on a bridge: in a gap or within a run's last knot interval next to it."""
        X = np.asarray(X, dtype=float)
        return np.any((X[..., None] > self.joins[:, 0]) & (X[..., None] < self.joins[:, 1]), axis=-1)

    def _which(self, X: np.ndarray) -> np.ndarray:
        """Per X: the run it belongs to (2 k) or the bridge after run k (2 k + 1)."""
        if not len(self.joins):
            return np.zeros(np.shape(X), dtype=int)
        k = np.searchsorted(self.joins[:, 1], X, side="left")  # bridges that end before X
        bridge = (k < len(self.joins)) & (X > self.joins[np.minimum(k, len(self.joins) - 1), 0])
        return 2 * k + bridge

    def __call__(self, X, nu: int = 0):
        if len(self.pieces) == 1:  # no gap: the one fit (called ~100 times per profile)
            return self.pieces[0](X, nu)
        X = np.asarray(X, dtype=float)
        flat = X.ravel()
        out = np.empty(flat.shape)
        w = self._which(flat)
        for code in np.unique(w):
            sel = w == code
            k = code // 2
            if code % 2 == 0:
                out[sel] = self.pieces[k](flat[sel], nu)
                continue
            (a, b), fa, fb = self.joins[k], self.pieces[k], self.pieces[k + 1]
            ends = [float(f(np.array([u]), m)[0]) for f, u in ((fa, a), (fb, b)) for m in (0, 1)]
            out[sel] = hermite(flat[sel], a, b, *ends, nu)
        return out.reshape(X.shape)

    def std(self, X, nu: int = 0) -> np.ndarray:
        if len(self.pieces) == 1:
            return self.pieces[0].std(X, nu)
        X = np.atleast_1d(np.asarray(X, dtype=float))
        out = np.full(X.shape, np.inf)
        w = self._which(X)
        for code in np.unique(w[w % 2 == 0]):
            sel = w == code
            out[sel] = self.pieces[code // 2].std(X[sel], nu)
        return out


def hermite(X: np.ndarray, a: float, b: float, ya: float, sa: float, yb: float, sb: float, nu: int = 0) -> np.ndarray:
    """The cubic through (a, ya) with slope sa and (b, yb) with slope sb, or its nu-th derivative, at X."""
    L = b - a
    t = (X - a) / L
    if nu == 0:
        return ((2 * t ** 3 - 3 * t ** 2 + 1) * ya + (t ** 3 - 2 * t ** 2 + t) * L * sa
                + (-2 * t ** 3 + 3 * t ** 2) * yb + (t ** 3 - t ** 2) * L * sb)
    if nu == 1:
        return ((6 * t ** 2 - 6 * t) * ya + (3 * t ** 2 - 4 * t + 1) * L * sa
                + (-6 * t ** 2 + 6 * t) * yb + (3 * t ** 2 - 2 * t) * L * sb) / L
    if nu == 2:
        return ((12 * t - 6) * ya + (6 * t - 4) * L * sa + (-12 * t + 6) * yb + (6 * t - 2) * L * sb) / L ** 2
    raise ValueError(f"hermite: derivative {nu} not supported")


def smooth_pieces(X: np.ndarray, y: np.ndarray, smoothing: str | float) -> PiecewiseFit:
    """:func:`smooth_profile` on each run of samples between gaps (:func:`gap_edges`), bridged.

    ``X`` ascending (n,), ``y`` (n,).  A run with fewer than ``MIN_POINTS`` samples cannot carry
    a fit of its own and is left out (``PiecewiseFit.bounds`` says which samples are covered).
    """
    cuts = gap_edges(X) + 1
    runs = [r for r in np.split(np.arange(X.size), cuts) if r.size >= MIN_POINTS]
    if not runs:
        runs = [np.arange(X.size)]
    pieces = tuple(smooth_profile(X[r], y[r], smoothing) for r in runs)
    n = np.array([r.size for r in runs], dtype=float)
    sigma = float(np.sqrt(np.sum(n * np.array([p.sigma for p in pieces]) ** 2) / n.sum()))
    bounds = np.array([[X[r[0]], X[r[-1]]] for r in runs])
    # a bridge takes one knot interval of each run, at most a quarter of the run
    inset = np.array([min(p.spline.h, 0.25 * (hi - lo)) for p, (lo, hi) in zip(pieces, bounds)])
    joins = np.column_stack([bounds[:-1, 1] - inset[:-1], bounds[1:, 0] + inset[1:]]).reshape(-1, 2)
    return PiecewiseFit(pieces=pieces, bounds=bounds, joins=joins, sigma=sigma)


def bisect_roots(f, a: np.ndarray, b: np.ndarray, xtol: float = 1e-12, rtol: float = 4e-16) -> np.ndarray:
    """Roots of f in the brackets [a, b] (f(a) and f(b) of opposite signs), all at once, by bisection.

    ``f`` maps an (n,) array to an (n,) array.  Bisection is first order (one bit per step) but
    cannot fail on a bracket; it stops when every bracket is narrower than xtol + rtol |x|
    (at most ~60 halvings from a bracket of a metre to 1e-12 mm).
    """
    a, b = np.array(a, dtype=float), np.array(b, dtype=float)
    fa = f(a)
    for _ in range(200):
        if np.all(np.abs(b - a) <= xtol + rtol * np.abs(a)):
            break
        m = 0.5 * (a + b)
        fm = f(m)
        left = np.sign(fm) == np.sign(fa)  # the root is in [m, b]
        a, fa = np.where(left, m, a), np.where(left, fm, fa)
        b = np.where(left, b, m)
    return 0.5 * (a + b)


def _origin(X_pts: np.ndarray, H_fit: ProfileFit, radius_mm: float, wall_tol: float,
            given_Xf: float | None) -> tuple[float, str]:
    """Where x = 0 is (flow-frame X) and its kind: "given", "P" (on the rim) or "uppermost".

    P is in view when the uppermost interface point seen lies within ``wall_tol`` of the rim; P is
    then the crossing of the smoothed interface with the circle r = L (bisection), extrapolating the
    fit by at most a few ``wall_tol`` when the data stop just short of the rim.
    """
    span = X_pts[-1] - X_pts[0]
    if given_Xf is not None:
        if not X_pts[0] - 0.05 * span <= given_Xf <= X_pts[-1] + 0.05 * span:
            raise ClosureError(f"x0 = {given_Xf} mm lies outside the interface seen")
        return float(given_Xf), "given"
    top = X_pts[-1]
    r_top = np.hypot(top, H_fit(top))
    if r_top < radius_mm - wall_tol:
        return float(top), "uppermost"
    g = lambda X: X * X + H_fit(X) ** 2 - radius_mm ** 2  # noqa: E731
    lo, hi = top - 3 * wall_tol, top + 3 * wall_tol
    if g(lo) < 0 < g(hi):
        return float(bisect_roots(g, np.array([lo]), np.array([hi]))[0]), "P"
    return float(top), "P"


def arc_length(H_fit: ProfileFit, X_pts: np.ndarray, X0: float) -> np.ndarray:
    """x(X) = integral from X to X0 of sqrt(1 + H'(y)^2) dy at the points X_pts (mm).

    Gauss-Legendre quadrature (8 nodes) between consecutive points, where the cubic spline is a
    single polynomial, so the integral is accurate to round-off for dense samples.
    """
    nodes = np.unique(np.append(X_pts, X0))
    t, wq = leggauss(8)
    a, b = nodes[:-1, None], nodes[1:, None]
    y = 0.5 * (b - a) * t + 0.5 * (a + b)
    ds = 0.5 * (b - a)[:, 0] * (np.sqrt(1.0 + H_fit(y, 1) ** 2) @ wq)
    s = np.concatenate([[0.0], np.cumsum(ds)])  # arc length from the leftmost node
    s0 = s[np.searchsorted(nodes, X0)]
    return s0 - np.interp(X_pts, nodes, s)


def foot_points(X_pts, H_pts, theta, S_fit: ProfileFit, S_range: tuple[float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
    """The free-surface point P_S on the normal through each interface point (flow frame, mm).

    Solves the orthogonality condition of appendix C,
    ``f(X_S) = (X - X_S) cos theta + (H - S(X_S)) sin theta = 0``, for every point at once:
    f decreases with X_S wherever the normal crosses the free surface transversally, so a bracket
    is found by stepping left (f(X) < 0, theta > 0) or right with doubling steps, then bisected
    (:func:`bisect_roots`, to 1e-12 mm).  No bracket inside the free surface seen ("the normal
    leaves the data"), or a crossing where S folds over the normal, gives NaN.
    """
    X, H, th = (np.asarray(v, dtype=float) for v in (X_pts, H_pts, theta))
    lo_S, hi_S = S_range
    dx = (hi_S - lo_S) / max(len(X), 1)
    c, s = np.cos(th), np.sin(th)

    def f(u, idx=slice(None)):
        return (X[idx] - u) * c[idx] + (H[idx] - S_fit(u)) * s[idx]

    u0 = np.clip(X, lo_S, hi_S)
    f0 = f(u0)
    XS = np.where(f0 == 0.0, u0, np.nan)
    step = np.where(f0 < 0, -1.0, 1.0)
    h = np.maximum(np.abs(S_fit(u0) - H) * np.abs(s), dx)
    u1 = u0.copy()
    lo, hi = np.full(len(X), np.nan), np.full(len(X), np.nan)
    searching = f0 != 0.0
    while np.any(searching):  # doubling steps: at most ~log2(range / dx) rounds
        i = np.flatnonzero(searching)
        u_next = np.clip(u1[i] + step[i] * h[i], lo_S, hi_S)
        crossed = np.sign(f(u_next, i)) != np.sign(f0[i])
        lo[i[crossed]] = np.minimum(u1[i[crossed]], u_next[crossed])
        hi[i[crossed]] = np.maximum(u1[i[crossed]], u_next[crossed])
        at_end = (u_next == lo_S) | (u_next == hi_S)
        searching[i[crossed | at_end]] = False
        u1[i], h[i] = u_next, 2.0 * h[i]
    found = np.flatnonzero(np.isfinite(lo))
    if found.size:
        root = bisect_roots(lambda u: f(u, found), lo[found], hi[found])
        transversal = c[found] + S_fit(root, 1) * s[found] > 0  # else S folds over the normal
        XS[found[transversal]] = root[transversal]
    ZS = np.where(np.isfinite(XS), S_fit(np.nan_to_num(XS)), np.nan)
    return XS, ZS


def mask_folds(XS: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Keep the points whose foot points X_S move monotonically with the interface point.

    Points are in increasing flow-frame X.  Where the free surface is multivalued (it folds back
    over the interface near the ends) successive normals reach it in the wrong order; such points
    and the ones beyond them, towards the nearer end, are dropped when the fold lies in the outer
    quarter of the profile at either end; a disorder further in drops just the two points.
    """
    ok = ok.copy()
    idx = np.flatnonzero(ok)
    if idx.size < 3:
        return ok
    n = idx.size
    for k in np.flatnonzero(np.diff(XS[idx]) <= 0):  # a fold between idx[k] and idx[k+1]
        if k < n // 4:
            ok[idx[: k + 1]] = False
        elif k >= n - 1 - n // 4:
            ok[idx[k + 1:]] = False
        else:
            ok[idx[k:k + 2]] = False
    return ok
