"""The closure table of a campaign: slice and drum results combined across runs (``drumflow fit``).

From slice outputs: gamma_dot against R and theta (is it independent of both, the paper's fig. 5?),
and lambda_creep.  From drum outputs: p for scenarios (a) and (b), F1(theta) and F2, mu and eta in
both conventions (the paper's eq. 14 with p = gamma_dot/2, and with the fitted p), and the measured
centre of each steady drum (angle and thickness where the bed's feed w vanishes).

Each run brings its own estimate with a 95 % interval (bootstrap for the drum fits, least squares
for the slice).  Across runs an estimate is the inverse-variance weighted mean; its interval is
widened by the Birge ratio sqrt(chi^2 / dof) when the runs scatter more than their intervals allow,
so a parameter that truly varies between runs does not get a falsely tight interval.

A run may also bring a systematic estimate NAME_sys (docs/uncertainties.md).  Systematics are
correlated between runs (the same lag of the interface, the same placement of the free surface in
every movie), so they do not average down with the number of runs: the combined systematic is the
mean of the runs' systematics weighted as their values are (inverse variance), not a quadrature
sum over sqrt(n).  Runs without one (older outputs) are left out of that mean; with none at all
the combined estimate has no systematic.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd


Z95 = 1.959963984540054

TABLE_SCALARS = ("gamma_dot_per_s", "lambda_creep_mm", "p_a_per_s", "p_b_per_s", "mu", "eta_per_m",
                 "mu_fitted_p", "eta_fitted_p_per_m", "F2_per_mm_per_s")


@dataclass(frozen=True)
class Estimate:
    """A combined estimate: ``value`` with its 95 % half-width ``ci95`` (the value's units), from
    ``n_runs`` runs whose scatter about the mean is ``birge`` = sqrt(chi^2 / dof) (1 for one run).

    Made by :func:`combine`; the units are those of the quantity estimated (the name it is
    stored under says them, e.g. ``gamma_dot_per_s`` in 1/s).

    Attributes
    ----------
    value : float
        The inverse-variance weighted mean of the runs (NaN when no run had an estimate).
    ci95 : float
        Its 95 % half-width, widened by ``birge`` when the runs scatter (same units; NaN when no
        run had an estimate).
    n_runs : int
        Runs with a finite estimate and interval.
    birge : float
        The Birge ratio sqrt(chi^2 / dof) of the runs about the mean, at least 1 (1 for a single
        run) (1).
    sys : float or None
        The combined systematic estimate (same units): the runs' NAME_sys weighted as the values
        are, since systematics are correlated between runs and do not average down; None when
        no run used had one.

    Examples
    --------
    >>> e = combine([1.0, 1.2], [0.2, 0.2])
    >>> round(e.value, 3), e.n_runs
    (1.1, 2)
    """

    value: float
    ci95: float
    n_runs: int
    birge: float = 1.0   # sqrt(chi^2/dof) of the runs about the mean (1 when a single run)
    sys: float | None = None


def combine(values, ci95s, sys=None) -> Estimate:
    """Inverse-variance weighted mean of run estimates (NaNs ignored), with their systematic.

    Parameters
    ----------
    values, ci95s : array_like, shape (n,)
        The runs' estimates and their 95 % half-widths (same units).
    sys : array_like, shape (n,), optional
        The runs' systematic estimates NAME_sys (same units; NaN for a run without one).
        Systematics are correlated between runs, so they are combined with the values' weights
        (a weighted mean, which does not shrink with more runs), over the runs that have one.

    Returns
    -------
    Estimate
        The mean, its 95 % half-width (widened by the Birge ratio when the runs scatter more than
        their intervals allow), the number of runs used, the Birge ratio and the combined
        systematic (None when no run used had one).

    Examples
    --------
    >>> e = combine([1.0, 1.0, float("nan")], [0.1, 0.1, 0.1])
    >>> e.value, round(e.ci95, 4), e.n_runs, e.sys
    (1.0, 0.0707, 2, None)
    >>> round(combine([1.0, 1.2], [0.1, 0.2], sys=[0.05, 0.10]).sys, 3)
    0.06
    """
    v = np.asarray(values, float)
    s = np.asarray(ci95s, float) / Z95
    ok = np.isfinite(v) & np.isfinite(s) & (s > 0)
    if not ok.any():
        return Estimate(math.nan, math.nan, 0)
    v, s = v[ok], s[ok]
    w = 1.0 / s ** 2
    mean = float(np.sum(w * v) / np.sum(w))
    se = float(1.0 / math.sqrt(np.sum(w)))
    birge = 1.0
    if v.size > 1:
        chi2 = float(np.sum(w * (v - mean) ** 2))
        birge = max(1.0, math.sqrt(chi2 / (v.size - 1)))
    return Estimate(mean, Z95 * se * birge, int(v.size), birge, correlated_sys(sys, w, ok))


def correlated_sys(sys, w: np.ndarray, ok: np.ndarray) -> float | None:
    """The weighted mean of the runs' systematics ``sys`` (shape (n,), NaN where a run has none)
    with the values' weights ``w`` (of the runs ``ok``, a mask of shape (n,)); None if none has one.

    A weighted mean, not a quadrature sum over sqrt(n): the systematic of every run comes from the
    same cause, so it is fully correlated between runs and more runs do not reduce it."""
    if sys is None:
        return None
    e = np.asarray(sys, float)[ok]
    has = np.isfinite(e)
    if not has.any():
        return None
    return float(np.sum(w[has] * e[has]) / np.sum(w[has]))


def weighted_slope(x, y, ci95) -> tuple[float, float]:
    """Slope of a weighted straight-line fit y = a + b x and its 95 % half-width (NaN with < 3 points)."""
    x, y, s = (np.asarray(a, float) for a in (x, y, ci95))
    s = s / Z95
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(s) & (s > 0)
    if ok.sum() < 3 or np.ptp(x[ok]) == 0:
        return math.nan, math.nan
    x, y, w = x[ok], y[ok], 1.0 / s[ok] ** 2
    A = np.stack([np.ones_like(x), x], 1)
    cov = np.linalg.inv(A.T @ (A * w[:, None]))
    a, b = cov @ (A.T @ (w * y))
    chi2 = float(np.sum(w * (y - a - b * x) ** 2))
    scale = max(1.0, chi2 / (x.size - 2)) if x.size > 2 else 1.0
    return float(b), float(Z95 * math.sqrt(cov[1, 1] * scale))


def drum_centre(X_mm, H_mm, theta_deg, R_mm, omega_rpm: float) -> tuple[float, float]:
    """Measured centre of a steady drum: (theta, R) where w = X cos(theta) + H sin(theta) changes sign.

    (X is mirrored for Omega < 0, as in :func:`closures.fitting.exchange_w_mm`.)  NaN if not in view.
    """
    X, H, th, R = (np.asarray(a, float) for a in (X_mm, H_mm, theta_deg, R_mm))
    Xs = X if omega_rpm > 0 else -X
    w = Xs * np.cos(np.radians(th)) + H * np.sin(np.radians(th))
    ok = np.isfinite(w) & np.isfinite(R) & np.isfinite(th)
    idx = np.flatnonzero(ok)
    for i, j in zip(idx[:-1], idx[1:]):
        if j == i + 1 and w[i] * w[j] <= 0 and w[i] != w[j]:
            f = w[i] / (w[i] - w[j])
            return float(th[i] + f * (th[j] - th[i])), float(R[i] + f * (R[j] - R[i]))
    return math.nan, math.nan


@dataclass(frozen=True)
class ClosureTable:
    """The campaign's closures: combined scalars, one row per run, F1(theta) rows, measured profiles.

    Made by :func:`build_table`.

    Attributes
    ----------
    scalars : dict of str to Estimate
        The combined closure scalars, keyed by name with units in the name (every name of
        ``TABLE_SCALARS``: gamma_dot_per_s (1/s), lambda_creep_mm (mm), p_a_per_s, p_b_per_s
        (1/s), mu, mu_fitted_p (1), eta_per_m, eta_fitted_p_per_m (1/m), F2_per_mm_per_s
        (1/(mm s)); NaN with n_runs = 0 where no run measured it).
    runs : pandas.DataFrame
        One row per run (the :attr:`RunRecord.row` of each, columns as there).
    F1F2 : pandas.DataFrame
        The drum runs' F1(theta), F2 rows: theta_deg, F1_mm_per_s, F2_per_mm_per_s with their
        ``_ci95``, omega_rpm (no rows without drum runs).
    profiles : pandas.DataFrame
        The drum runs' measured profiles (x_mm, X_mm, H_mm, theta_deg, R_mm, omega_rpm), one after
        the other; empty without drum runs.
    gamma_dot_vs_R : tuple of float
        Slope of gamma_dot against R over the slice runs and its 95 % half-width (1/(s mm));
        NaN with fewer than three slice runs.
    gamma_dot_vs_theta : tuple of float
        Slope of gamma_dot against theta and its 95 % half-width (1/(s deg)); NaN likewise.
    best : str
        The flux scenario the drum runs favour: "a", "b" or "undecided".
    sources : tuple of str
        The path of each run's output, in order.

    Examples
    --------
    >>> t = build_table([RunRecord({"path": "s.h5", "kind": "slice", "omega_rpm": 2.0, "theta_deg": 30.0,
    ...     "R_mm": 12.0, "R_mm_ci95": 0.2, "gamma_dot_per_s": 34.0, "gamma_dot_per_s_ci95": 1.0,
    ...     "lambda_creep_mm": 7.6, "lambda_creep_mm_ci95": 0.5})])
    >>> t.scalars["gamma_dot_per_s"].value, t.gamma_dot_independent
    (34.0, 'undetermined')
    """

    scalars: dict[str, Estimate]
    runs: pd.DataFrame
    F1F2: pd.DataFrame
    profiles: pd.DataFrame = field(repr=False)
    gamma_dot_vs_R: tuple[float, float] = (math.nan, math.nan)      # slope (1/(s mm)), ci95
    gamma_dot_vs_theta: tuple[float, float] = (math.nan, math.nan)  # slope (1/(s deg)), ci95
    best: str = "undecided"
    sources: tuple[str, ...] = ()

    @property
    def gamma_dot_independent(self) -> str:
        """"yes" if both slopes are consistent with zero, "no" if one is not, "undetermined" otherwise."""
        slopes = [self.gamma_dot_vs_R, self.gamma_dot_vs_theta]
        if any(not math.isfinite(b) for b, _ in slopes):
            return "undetermined"
        return "yes" if all(abs(b) <= hw for b, hw in slopes) else "no"


@dataclass(frozen=True)
class RunRecord:
    """What one slice or drum output brings to the table.

    Attributes
    ----------
    row : dict
        The run's row: ``path``, ``kind`` ("slice" or "drum"), ``omega_rpm``, and its estimates
        with ``_ci95`` (slice: theta_deg, R_mm, gamma_dot_per_s, lambda_creep_mm; drum: p_a_per_s,
        p_b_per_s, mu, eta_per_m, mu_fitted_p, eta_fitted_p_per_m, rms_a_mm, rms_b_mm, best,
        gamma_dot_drum_per_s, theta_centre_deg, R_centre_mm).
    F1F2 : pandas.DataFrame or None
        Drum runs: the F1(theta), F2 rows (theta_deg, F1_mm_per_s, F2_per_mm_per_s with _ci95,
        omega_rpm).
    profile : pandas.DataFrame or None
        Drum runs: the measured profile (x_mm, X_mm, H_mm, theta_deg, R_mm, omega_rpm).

    Examples
    --------
    >>> rec = RunRecord({"path": "s.h5", "kind": "slice", "omega_rpm": 2.0, "theta_deg": 30.0, "R_mm": 12.0,
    ...                  "R_mm_ci95": 0.2, "gamma_dot_per_s": 34.0, "gamma_dot_per_s_ci95": 1.0,
    ...                  "lambda_creep_mm": 7.6, "lambda_creep_mm_ci95": 0.5})
    >>> rec.row["kind"]
    'slice'
    """

    row: dict
    F1F2: pd.DataFrame | None = None
    profile: pd.DataFrame | None = field(default=None, repr=False)


def build_table(records: list[RunRecord]) -> ClosureTable:
    """Combine the runs of a campaign into its closure table.

    Parameters
    ----------
    records : list of RunRecord
        One per slice or drum output (``pipeline.store.closure_table.read_run`` reads them).

    Returns
    -------
    ClosureTable
        Combined scalars (inverse-variance means, 95 % intervals widened by the Birge ratio, the
        runs' NAME_sys combined with the same weights where the runs have them), the
        runs, the F1F2 rows, the profiles, the slopes of gamma_dot against R (1/(s mm)) and theta
        (1/(s deg)) and the favoured flux scenario.

    Examples
    --------
    >>> rows = [RunRecord({"path": f"s{i}.h5", "kind": "slice", "omega_rpm": 2.0, "theta_deg": th,
    ...                    "R_mm": R, "R_mm_ci95": 0.2, "gamma_dot_per_s": 34.0, "gamma_dot_per_s_ci95": 1.0,
    ...                    "lambda_creep_mm": 7.6, "lambda_creep_mm_ci95": 0.5})
    ...         for i, (th, R) in enumerate([(30.0, 10.0), (33.0, 12.0), (36.0, 14.0)])]
    >>> t = build_table(rows)
    >>> round(t.scalars["gamma_dot_per_s"].value, 3), t.scalars["gamma_dot_per_s"].n_runs
    (34.0, 3)
    >>> t.gamma_dot_independent
    'yes'
    """
    rows, f12s, profs, paths = [], [], [], []
    for rec in records:
        rows.append(rec.row)
        paths.append(rec.row.get("path", ""))
        if rec.F1F2 is not None:
            f12s.append(rec.F1F2)
        if rec.profile is not None:
            profs.append(rec.profile)
    runs = pd.DataFrame(rows)
    sl = runs[runs.kind == "slice"] if "kind" in runs else runs.iloc[:0]
    dr = runs[runs.kind == "drum"] if "kind" in runs else runs.iloc[:0]
    col = lambda df, k: df[k] if k in df else pd.Series(dtype=float)
    sys_of = lambda df, k: df[k + "_sys"] if k + "_sys" in df else None
    scal: dict[str, Estimate] = {}
    if len(sl):
        for k in ("gamma_dot_per_s", "lambda_creep_mm"):
            scal[k] = combine(sl[k], sl[k + "_ci95"], sys_of(sl, k))
    elif len(dr):  # the shear rate the drum fits used (from their configs or slice results)
        g = col(dr, "gamma_dot_drum_per_s").to_numpy(float)
        g = g[np.isfinite(g)]  # drum runs fitted without a shear rate have none
        scal["gamma_dot_per_s"] = Estimate(float(np.mean(g)) if g.size else math.nan, math.nan, int(g.size))
    for k in ("p_a_per_s", "p_b_per_s", "mu", "eta_per_m", "mu_fitted_p", "eta_fitted_p_per_m"):
        if len(dr):
            scal[k] = combine(dr[k], dr[k + "_ci95"], sys_of(dr, k))
    F1F2 = pd.concat(f12s, ignore_index=True) if f12s else pd.DataFrame(
        columns=["theta_deg", "F1_mm_per_s", "F1_mm_per_s_ci95", "F2_per_mm_per_s", "F2_per_mm_per_s_ci95", "omega_rpm"])
    if len(F1F2):
        scal["F2_per_mm_per_s"] = combine(F1F2.F2_per_mm_per_s, F1F2.F2_per_mm_per_s_ci95)
    for k in TABLE_SCALARS:
        scal.setdefault(k, Estimate(math.nan, math.nan, 0))
    vs_R = weighted_slope(col(sl, "R_mm"), col(sl, "gamma_dot_per_s"), col(sl, "gamma_dot_per_s_ci95"))
    vs_th = weighted_slope(col(sl, "theta_deg"), col(sl, "gamma_dot_per_s"), col(sl, "gamma_dot_per_s_ci95"))
    best = "undecided"
    if len(dr):
        ra, rb = np.nansum(dr.rms_a_mm ** 2), np.nansum(dr.rms_b_mm ** 2)
        decided = [b for b in dr.best if b in ("a", "b")]
        if decided and all(b == decided[0] for b in decided):
            best = decided[0]
        elif decided:
            best = "a" if ra < rb else "b"
    profiles = pd.concat(profs, ignore_index=True) if profs else pd.DataFrame()
    return ClosureTable(scal, runs, F1F2, profiles, vs_R, vs_th, best, tuple(map(str, paths)))


def scalar_rows(t: ClosureTable) -> pd.DataFrame:
    """One row per combined scalar: name, value, ci95, sys (NaN without a systematic), units,
    n_runs, birge_ratio."""
    return pd.DataFrame([{"name": k, "value": e.value, "ci95": e.ci95, "sys": math.nan if e.sys is None else e.sys,
                          "units": units_of(k), "n_runs": e.n_runs, "birge_ratio": e.birge}
                         for k, e in t.scalars.items()])


def to_markdown(t: ClosureTable) -> str:
    """The table as Markdown: the combined scalars (95 % interval and systematic, "-" without
    one), the slopes of gamma_dot, the verdicts and the F1(theta), F2 rows."""
    lines = ["| closure | value | 95 % interval | systematic | units | runs |", "|---|---|---|---|---|---|"]
    for _, r in scalar_rows(t).iterrows():
        sys_text = f"+- {r['sys']:.2g}" if math.isfinite(r["sys"]) else "-"
        lines.append(f"| {r['name']} | {r['value']:.4g} | +- {r['ci95']:.2g} | {sys_text} | {r['units']} | "
                     f"{r['n_runs']} |")
    b, hw = t.gamma_dot_vs_R
    lines.append(f"| d gamma_dot / d R | {b:.3g} | +- {hw:.2g} | - | 1/(s mm) | |")
    b, hw = t.gamma_dot_vs_theta
    lines.append(f"| d gamma_dot / d theta | {b:.3g} | +- {hw:.2g} | - | 1/(s deg) | |")
    lines.append(f"\ngamma_dot independent of R and theta: {t.gamma_dot_independent}; best flux scenario: {t.best}\n")
    if len(t.F1F2):
        lines += ["| Omega (rpm) | theta (deg) | F1 (mm/s) | F2 (1/(mm s)) |", "|---|---|---|---|"]
        for _, r in t.F1F2.iterrows():
            lines.append(f"| {r.omega_rpm:g} | {r.theta_deg:.2f} | {r.F1_mm_per_s:.4g} +- {r.F1_mm_per_s_ci95:.2g} | "
                         f"{r.F2_per_mm_per_s:.3g} +- {r.F2_per_mm_per_s_ci95:.2g} |")
    return "\n".join(lines) + "\n"


SUFFIX_UNITS = (("_per_mm_per_s", "1/(mm s)"), ("_mm_per_s", "mm/s"), ("_per_s_per_mm", "1/(s mm)"),
                ("_per_s_per_deg", "1/(s deg)"), ("_per_s", "1/s"), ("_per_m", "1/m"), ("_mm", "mm"),
                ("_deg", "deg"), ("_rpm", "rpm"))


def units_of(column: str) -> str:
    """Units from a column's name (the project's convention: units live in names; NAME_ci95 and
    NAME_sys have NAME's units)."""
    base = column.removesuffix("_ci95").removesuffix("_sys")
    for suffix, units in SUFFIX_UNITS:
        if base.endswith(suffix):
            return units
    return "1"
