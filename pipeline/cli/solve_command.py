"""``drumflow solve CONFIG.toml [--out OUT.h5] [--force] [--set KEY=VALUE ...]``.

Solves the closed Saint-Venant equations on an incline ("plane", "heap") or predicts the steady
drum ("drum-steady") for the closure in ``[closure]`` (see :mod:`pipeline.config.solve`), and writes
one HDF5 file (default: beside the config, named after it):

* plane / heap: ``/solution/x_mm`` (cells), ``/solution/t_s`` (saved times, first 0, last t_end),
  ``/solution/R_mm``, ``/solution/H_mm``, ``/solution/theta_deg`` (saved times x cells),
  ``/solution/inflow_mm2``, ``/solution/outflow_mm2`` (boundary fluxes integrated to each saved
  time); ``/solution`` attrs ``scheme``, ``order``, ``steps``, ``dt_min_s``, ``mass_drift_rel`` ...
* drum-steady: ``/drum/X_mm``, ``H_mm``, ``S_mm``, ``x_mm``, ``R_mm``, ``theta_deg``,
  ``q_mm2_per_s``, ``w_mm``; ``/drum`` attrs ``theta_centre_deg``, ``R_centre_mm`` ...
* ``/closure`` attrs: the model and its parameters; the root attributes of every drumflow output.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np

from pipeline.store.writer import atomic_h5, check_target, write, write_root_attrs

log = logging.getLogger("drumflow")


def register(sub, common) -> None:
    p = sub.add_parser(
        "solve", parents=[common], help="solve the Saint-Venant equations (plane, heap) or the steady drum",
        description="Solve the closed depth-averaged equations d_t R + d_x q = Gamma, d_t H = -Gamma on an "
                    "incline (problem = plane or heap), or predict the steady drum (problem = drum-steady), "
                    "for the closure model of the config's [closure] table; write one HDF5 file.")
    p.add_argument("config", metavar="CONFIG.toml",
                   help="the solve config ([solver], [bed], [initial], [closure], [drum])")
    p.add_argument("--out", metavar="OUT.h5", help="output file (default: CONFIG.h5 beside the config)")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set solver.cells=800 (repeatable)")
    p.set_defaults(func=main)


def default_output(config: str | Path) -> Path:
    """CONFIG.h5 beside CONFIG.toml."""
    return Path(config).with_suffix(".h5")


def main(args) -> int:
    from pipeline.config.solve import closure_attrs, load_solve_config, run_config

    cfg = load_solve_config(args.config, args.overrides)
    out = Path(args.out) if args.out else default_output(args.config)
    check_target(out, args.force)  # refuse before computing
    started = time.perf_counter()
    result = run_config(cfg)
    seconds = time.perf_counter() - started
    drum = cfg.solver.problem == "drum-steady"
    with atomic_h5(out, args.force) as f:
        write_root_attrs(f, config_text=cfg.text, config_hash=cfg.hash, source=str(args.config),
                         products=["drum" if drum else "solution", "closure"])
        g = f.create_group("closure")
        for key, value in closure_attrs(cfg.closure).items():
            g.attrs[key] = value
        if drum:
            write_drum(f.create_group("drum"), result, seconds)
            table = (cfg.doc.get("closure") or {}).get("from")
            if table:
                comparison = compare_with_measurements(cfg, Path(table) if Path(table).is_absolute() else cfg.base / table)
                write_comparison(f.create_group("comparison"), comparison)
                for line in format_comparison(comparison):
                    print(line)
        else:
            write_solution(f.create_group("solution"), result, cfg, seconds)
    for line in (summary_drum(result) if drum else summary_solution(result, cfg)):
        print(line)
    print(f"wrote {out} ({seconds:.2f} s)")
    return 0


def compare_with_measurements(cfg, table_path: Path):
    """Predict the steady drum at each Omega the closure table measured; compare centre and R(x).

    Returns a DataFrame: omega_rpm, theta_centre_measured_deg, theta_centre_predicted_deg,
    R_centre_measured_mm, R_centre_predicted_mm, R_rms_mm (predicted against measured R(x) where
    both exist, matched by the curvilinear coordinate x from P).
    """
    import h5py
    import pandas as pd

    from closures.steady_drum import CataractingError, solve_steady_drum

    with h5py.File(table_path, "r") as f:
        c = f["closures"]
        runs = pd.DataFrame({k: c["runs"][k][:] for k in c["runs"]})
        prof = pd.DataFrame({k: c["profiles"][k][:] for k in c["profiles"]}) if len(c["profiles"]) else pd.DataFrame()
    for col in ("kind",):
        runs[col] = runs[col].map(lambda v: v.decode() if isinstance(v, bytes) else v)
    drum_runs = runs[runs.kind == "drum"] if "kind" in runs else runs.iloc[:0]
    rows = []
    for omega in sorted(set(drum_runs.omega_rpm)):
        r = drum_runs[drum_runs.omega_rpm == omega]
        try:
            pred = solve_steady_drum(cfg.closure, float(omega), cfg.drum.diameter_mm, cfg.drum.fill, cfg.drum.n_points)
        except CataractingError as exc:
            rows.append({"omega_rpm": omega, "note": str(exc)})
            continue
        rms = np.nan
        if len(prof):
            m = prof[prof.omega_rpm == omega]
            ok = np.isfinite(m.R_mm.to_numpy()) & (m.x_mm.to_numpy() <= pred.x_mm.max())
            if ok.any():
                rp = np.interp(m.x_mm.to_numpy()[ok], pred.x_mm, pred.R_mm)
                rms = float(np.sqrt(np.mean((rp - m.R_mm.to_numpy()[ok]) ** 2)))
        seen = lambda col: float(np.mean(col[np.isfinite(col)])) if np.isfinite(col).any() else float("nan")
        rows.append({"omega_rpm": float(omega), "theta_centre_measured_deg": seen(r.theta_centre_deg.to_numpy(float)),
                     "theta_centre_predicted_deg": float(pred.theta_centre_deg),
                     "R_centre_measured_mm": seen(r.R_centre_mm.to_numpy(float)),
                     "R_centre_predicted_mm": float(pred.R_centre_mm), "R_rms_mm": rms, "note": ""})
    return pd.DataFrame(rows)


def write_comparison(g, df) -> None:
    from closures.table import units_of

    g.attrs["what"] = "steady drum predicted with the closure table against the drums it was fitted on"
    for c in df.columns:
        data = df[c].to_numpy()
        if data.dtype == object:
            import h5py

            data = np.array([str(v) for v in data], dtype=h5py.string_dtype())
        write(g, c, data, units_of(c))


def format_comparison(df) -> list[str]:
    lines = ["Omega (rpm)  theta_c measured / predicted (deg)  R_c measured / predicted (mm)  R(x) rms (mm)",
             "(nan: the centre was not in the measured view)"]
    for _, r in df.iterrows():
        if r.get("note"):
            lines.append(f"{r.omega_rpm:>10g}  {r.note}")
            continue
        lines.append(f"{r.omega_rpm:>10g}  {r.theta_centre_measured_deg:>14.2f} / {r.theta_centre_predicted_deg:<14.2f}"
                     f"  {r.R_centre_measured_mm:>12.2f} / {r.R_centre_predicted_mm:<12.2f}  {r.R_rms_mm:>10.2f}")
    return lines


def write_solution(g, sol, cfg, seconds: float) -> None:
    from closures.solver import Grid, Problem, local_slope_deg

    s = cfg.solver
    grid = Grid(s.length_mm, s.cells)
    H_foot = float(sol.H_mm[0, -1]) if s.problem == "heap" else 0.0
    problem = Problem(s.problem, cfg.bed.theta_deg, cfg.initial.q_in_mm2_per_s or 0.0, H_foot)
    theta = np.array([local_slope_deg(H, grid, problem, sol.order) for H in sol.H_mm])
    write(g, "x_mm", sol.x_mm, "mm", doc="cell centres along the incline")
    write(g, "t_s", sol.t_s, "s", doc="saved times")
    write(g, "R_mm", sol.R_mm, "mm", doc="layer thickness normal to the bed (saved times x cells)")
    write(g, "H_mm", sol.H_mm, "mm", doc="bed height normal to the mean incline (saved times x cells)")
    write(g, "theta_deg", theta, "deg", doc="local bed slope theta0 + atan(-dH/dx) (saved times x cells)")
    write(g, "inflow_mm2", sol.inflow_mm2, "mm^2", doc="boundary inflow integrated up to each saved time")
    write(g, "outflow_mm2", sol.outflow_mm2, "mm^2", doc="boundary outflow integrated up to each saved time")
    g.attrs.update({
        "scheme": sol.scheme, "order": int(sol.order), "steps": int(sol.steps), "dt_min_s": float(sol.dt_min_s),
        "mass_drift_rel": float(sol.mass_drift_rel), "rejected_steps": int(sol.rejected_steps),
        "problem": s.problem, "theta0_deg": float(cfg.bed.theta_deg),
        "cfl": float(s.cfl), "limiter": s.limiter, "cells": int(s.cells), "length_mm": float(s.length_mm),
        "t_end_s": float(s.t_end_s), "q_in_mm2_per_s": float(cfg.initial.q_in_mm2_per_s or 0.0),
        "model": cfg.closure.name, "wall_time_s": float(seconds)})


def write_drum(g, d, seconds: float) -> None:
    for name, data, units, doc in (
            ("X_mm", d.X_mm, "mm", "interface abscissa, gravity frame, from P to Q"),
            ("H_mm", d.H_mm, "mm", "interface height above the axis"),
            ("S_mm", d.S_mm, "mm", "free-surface height above each X"),
            ("x_mm", d.x_mm, "mm", "arc length along the interface from P"),
            ("R_mm", d.R_mm, "mm", "layer thickness normal to the interface"),
            ("theta_deg", d.theta_deg, "deg", "interface slope atan(dH/dX)"),
            ("q_mm2_per_s", d.q_mm2_per_s, "mm^2/s", "flow rate per unit width"),
            ("w_mm", d.w_mm, "mm", "X cos(theta) + H sin(theta)")):
        write(g, name, data, units, doc=doc)
    for key in ("theta_centre_deg", "R_centre_mm", "X_centre_mm", "H_centre_mm", "x_centre_mm", "r_centre_mm",
                "X_P_mm", "H_P_mm", "omega_rpm", "fill", "diameter_mm"):
        g.attrs[key] = float(getattr(d, key))
    g.attrs["coupling"] = d.coupling
    g.attrs["model"] = d.model
    g.attrs["wall_time_s"] = float(seconds)


def summary_solution(sol, cfg) -> list[str]:
    s = cfg.solver
    R = sol.R_mm[-1]
    return [
        f"{s.problem}: {cfg.closure.name}, {s.cells} cells over {s.length_mm:g} mm, "
        f"theta0 = {cfg.bed.theta_deg:g} deg, t_end = {s.t_end_s:g} s",
        f"scheme: {sol.scheme} (order {sol.order}, cfl {s.cfl:g})",
        f"{sol.steps} steps, dt_min = {sol.dt_min_s:.3g} s, mass drift {sol.mass_drift_rel:.2e} (relative)",
        f"final R: min {R.min():.4g}, mean {R.mean():.4g}, max {R.max():.4g} mm; "
        f"H: {sol.H_mm[-1].min():.4g} .. {sol.H_mm[-1].max():.4g} mm"]


def summary_drum(d) -> list[str]:
    return [
        f"drum-steady: {d.model}, {d.omega_rpm:g} rpm, D0 = {d.diameter_mm:g} mm, fill {d.fill:.4f} "
        f"(coupling {d.coupling})",
        f"centre: theta_c = {d.theta_centre_deg:.2f} deg, R_c = {d.R_centre_mm:.2f} mm at "
        f"(X, H) = ({d.X_centre_mm:.1f}, {d.H_centre_mm:.1f}) mm",
        f"P = ({d.X_P_mm:.1f}, {d.H_P_mm:.1f}) mm; theta from {d.theta_deg[0]:.1f} (P) "
        f"to {d.theta_deg[-1]:.1f} deg (Q); R max {np.max(d.R_mm):.2f} mm; interface length {d.x_mm[-1]:.1f} mm"]

