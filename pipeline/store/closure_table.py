"""The closure table's file: reading slice and drum outputs for it, writing and reading ``TABLE.h5``.

Layout of a closure table (``drumflow fit``): ``/closures`` attrs, each combined scalar NAME with
NAME_ci95, NAME_n_runs and, when its runs brought one, NAME_sys (the runs' systematics weighted as
their values are: they are correlated between runs and do not average down), ``best``, ``gamma_dot_independent``, ``gamma_dot_vs_R_per_s_per_mm`` and
``gamma_dot_vs_theta_per_s_per_deg`` (with _ci95); groups ``/closures/runs``, ``/closures/F1F2`` and
``/closures/profiles`` of columns, each with its ``units`` attr.  The combining itself is
:func:`closures.table.build_table`.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from closures.table import ClosureTable, RunRecord, build_table, drum_centre, units_of

from pipeline.errors import InputError
from pipeline.store.results import check_output, require
from pipeline.store.writer import write, write_fitted


def _attr(g, name, default=math.nan):
    v = g.attrs.get(name, default)
    return v.decode() if isinstance(v, bytes) else v


def read_run(path: str | Path) -> RunRecord:
    """One output's row for the closure table, its F1F2 rows and its measured profile (drum runs).

    Reads ``/slice`` attrs (slice results), ``/closures`` attrs and ``/closures/F1F2`` and
    ``/interfaces/curvilinear`` (drum results).

    Raises
    ------
    InputError
        The file is not a drumflow output this version reads (root attributes and
        ``format_version``: :func:`pipeline.store.results.check_output`, the check
        ``load_results`` makes), is neither a slice nor a drum result, lacks an attribute or
        dataset the table needs (named), or cannot be read (a damaged file).
    """
    path = Path(path)
    import h5py

    try:
        f = h5py.File(path, "r")
    except OSError as exc:
        raise InputError(f"{path}: not a readable HDF5 file ({exc})") from None
    with f:
        check_output(f, path)
        if "slice" not in f and "closures" not in f:
            raise InputError(f"{path}: neither a slice nor a drum result (no /slice, no /closures)")
        try:
            return _read_run(f, path)
        except (KeyError, ValueError, TypeError, OSError, RuntimeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise InputError(f"{path}: a damaged or incomplete drumflow output ({first})") from None


SLICE_NEEDS = ("theta_deg", "R_mm", "R_mm_ci95", "gamma_dot_per_s", "gamma_dot_per_s_ci95", "lambda_creep_mm",
               "lambda_creep_mm_ci95")
DRUM_NEEDS = ("omega_rpm", "p_a_per_s", "p_a_per_s_ci95", "p_b_per_s", "p_b_per_s_ci95")
DRUM_SHEAR_NEEDS = ("mu", "mu_ci95", "eta_per_m", "eta_per_m_ci95", "gamma_dot_per_s")
"""What a drum run fitted with a shear rate must hold; one without (``/closures`` attr
``needs_gamma_dot``) has p only, and its mu, eta are NaN in the table."""


def _fitted_into(row: dict, g, names) -> None:
    """NAME and NAME_ci95 of each of ``names`` from ``g``'s attrs into ``row`` (NaN when absent),
    and NAME_sys when the output has one (older outputs have none)."""
    for k in names:
        row[k], row[k + "_ci95"] = float(_attr(g, k)), float(_attr(g, k + "_ci95"))
        if k + "_sys" in g.attrs:
            row[k + "_sys"] = float(_attr(g, k + "_sys"))


def _read_run(f, path: Path) -> RunRecord:
    """:func:`read_run` on the open, checked output ``f``: a missing attribute the table needs is
    refused (naming it) rather than read as NaN."""
    where = str(path)
    row = {"path": str(path)}
    f12 = prof = None
    if "slice" in f:
        s = f["slice"]
        require(s, SLICE_NEEDS, where)
        row.update(kind="slice", theta_deg=float(_attr(s, "theta_deg")))
        _fitted_into(row, s, ("R_mm", "gamma_dot_per_s", "lambda_creep_mm"))
        cfg = str(f.attrs.get("config", ""))
        row["omega_rpm"] = _omega_from_config(cfg)
    if "interfaces" in f and "closures" in f:
        c = f["closures"]
        require(c, DRUM_NEEDS if "needs_gamma_dot" in c.attrs else DRUM_NEEDS + DRUM_SHEAR_NEEDS, where)
        require(f["interfaces/curvilinear"], ("x_mm", "X_mm", "H_mm", "theta_deg", "R_mm"), where)
        row.update(kind="drum", omega_rpm=float(_attr(c, "omega_rpm")), best=str(_attr(c, "best", "")))
        _fitted_into(row, c, ("p_a_per_s", "p_b_per_s", "mu", "eta_per_m", "mu_fitted_p", "eta_fitted_p_per_m"))
        row["rms_a_mm"], row["rms_b_mm"] = float(_attr(c, "rms_a_mm")), float(_attr(c, "rms_b_mm"))
        row["gamma_dot_drum_per_s"] = float(_attr(c, "gamma_dot_per_s"))
        if "F1F2" in c:
            g = c["F1F2"]
            f12 = pd.DataFrame({k: g[k][:] for k in ("theta_deg", "F1_mm_per_s", "F1_mm_per_s_ci95",
                                                     "F2_per_mm_per_s", "F2_per_mm_per_s_ci95")})
            f12["omega_rpm"] = row["omega_rpm"]
        cv = f["interfaces/curvilinear"]
        prof = pd.DataFrame({k: cv[k][:] for k in ("x_mm", "X_mm", "H_mm", "theta_deg", "R_mm")})
        prof["omega_rpm"] = row["omega_rpm"]
        row["theta_centre_deg"], row["R_centre_mm"] = drum_centre(prof.X_mm, prof.H_mm, prof.theta_deg,
                                                                  prof.R_mm, row["omega_rpm"])
    return RunRecord(row, f12, prof)


def _omega_from_config(text: str) -> float:
    import tomllib

    try:
        v = tomllib.loads(text).get("drum", {}).get("omega_rpm")
    except tomllib.TOMLDecodeError:
        return math.nan
    return float(v) if v is not None else math.nan




def write_table(f, t: ClosureTable) -> None:
    """``/closures`` attrs (each scalar with _ci95, and _sys when its runs had one), ``/closures/runs``,
    ``F1F2`` and ``profiles`` tables."""
    import h5py

    g = f.create_group("closures")
    for k, e in t.scalars.items():
        write_fitted(g, k, e.value, e.ci95, e.sys)
        g.attrs[k + "_n_runs"] = e.n_runs
    g.attrs["best"] = t.best
    g.attrs["gamma_dot_independent"] = t.gamma_dot_independent
    write_fitted(g, "gamma_dot_vs_R_per_s_per_mm", *t.gamma_dot_vs_R)
    write_fitted(g, "gamma_dot_vs_theta_per_s_per_deg", *t.gamma_dot_vs_theta)
    for name, df in (("runs", t.runs), ("F1F2", t.F1F2), ("profiles", t.profiles)):
        sub = g.create_group(name)
        for c in df.columns:
            data = df[c].to_numpy()
            if data.dtype == object:
                data = np.array([str(v) if v == v else "" for v in data], dtype=h5py.string_dtype())
            write(sub, c, data, units_of(c))


def closure_table(paths: list[str | Path]) -> ClosureTable:
    """Read slice and drum outputs and combine them into the campaign's closure table."""
    return build_table([read_run(p) for p in paths])


def read_closure_attrs(path: str | Path) -> dict:
    """The ``/closures`` attributes of a closure table (or a drum output), as plain values.

    Raises
    ------
    InputError
        The file cannot be read, or has no ``/closures`` group.
    """
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            if "closures" not in f:
                raise InputError(f"{path}: not a closure table (no /closures)")
            return {k: (v.decode() if isinstance(v, bytes) else v) for k, v in f["closures"].attrs.items()}
    except OSError as exc:
        raise InputError(f"{path}: cannot read it ({exc})") from None


def read_table_runs(path: str | Path) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The ``/closures/runs`` and ``/closures/profiles`` tables of a closure table (strings decoded)."""
    import h5py

    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            c = f["closures"]
            runs = pd.DataFrame({k: c["runs"][k][:] for k in c["runs"]})
            prof = pd.DataFrame({k: c["profiles"][k][:] for k in c["profiles"]}) if len(c["profiles"]) else pd.DataFrame()
    except (OSError, KeyError) as exc:
        raise InputError(f"{path}: not a closure table ({exc})") from None
    for col in runs.columns:
        if runs[col].dtype == object:
            runs[col] = runs[col].map(lambda v: v.decode() if isinstance(v, bytes) else v)
    return runs, prof
