"""The ``drumflow solve`` output: ``/solution`` (plane, heap) or ``/drum`` (drum-steady), ``/closure``,
``/comparison``.

* ``/solution/x_mm`` (cells), ``t_s`` (saved times), ``R_mm``, ``H_mm``, ``theta_deg`` (saved times x
  cells), ``inflow_mm2``, ``outflow_mm2``; attrs ``scheme``, ``order``, ``steps``, ``dt_min_s``,
  ``mass_drift_rel``, ``rejected_steps``, ``problem``, ``theta0_deg``, ``cfl``, ``limiter``, ``cells``,
  ``length_mm``, ``t_end_s``, ``q_in_mm2_per_s``, ``model``, ``wall_time_s``;
* ``/drum/X_mm``, ``H_mm``, ``S_mm``, ``x_mm``, ``R_mm``, ``theta_deg``, ``q_mm2_per_s``, ``w_mm``;
  attrs ``theta_centre_deg``, ``R_centre_mm``, ``X_centre_mm``, ``H_centre_mm``, ``x_centre_mm``,
  ``r_centre_mm``, ``X_P_mm``, ``H_P_mm``, ``omega_rpm``, ``fill``, ``diameter_mm``, ``coupling``,
  ``model``, ``wall_time_s``;
* ``/closure`` attrs: the model's name and parameters;
* ``/comparison``: one column per quantity of the prediction against each measured drum.
"""
from __future__ import annotations

import h5py
import numpy as np

from closures.solver import Grid, Problem, local_slope_deg
from closures.table import units_of

from pipeline.store.writer import write


def write_closure_attrs(g, attrs: dict) -> None:
    """``/closure`` attrs: the closure model's name and parameters."""
    for key, value in attrs.items():
        g.attrs[key] = value


def write_solution(g, sol, cfg, seconds: float) -> None:
    """``/solution`` of a plane or heap solve: the saved states and the run's scheme and statistics."""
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
    """``/drum`` of a drum-steady solve: the steady profiles from P to Q and the centre."""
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


def write_comparison(g, df) -> None:
    """``/comparison``: the drum predicted with a closure table against the drums it was fitted on."""
    g.attrs["what"] = "steady drum predicted with the closure table against the drums it was fitted on"
    for c in df.columns:
        data = df[c].to_numpy()
        if data.dtype == object:
            data = np.array([str(v) for v in data], dtype=h5py.string_dtype())
        write(g, c, data, units_of(c))
