"""Benchmarks of the Saint-Venant solver and the steady drum.

``bench_solver(quick)`` returns rows ``{"stage", "setting", "seconds", "error_name", "error",
"default"}``:

* the observed accuracy on the manufactured smooth solution (L1 error of R + H) for both orders
  and several grids,
* the speed goal: 1000 cells x 10^4 steps of the default scheme (and of order 1), with the mass
  drift as the error,
* the steady drum (bonamy, p = 14, 6 rpm, 2001 points) against the notes' centre angle,
* where each scheme breaks: the smooth error relative to cfl = 0.25 beyond the accepted CFL.

``python -m pipeline.cli.bench.solver_bench [--quick]`` prints the table, then the full break table
(:func:`cfl_break_table`: smooth error growth, front overshoot, total-variation growth of a step,
positivity) that docs/solver.md quotes.  Timings exclude numba compilation (a warm-up runs first).
"""
from __future__ import annotations

import argparse
import math
import time

import numpy as np

from pipeline.config.closure import make_model
from closures.solver import (CFL_LIMIT, LIMITERS, Grid, Manufactured, Problem, Scheme, Solver,
                             SolverError, State, advance_kernel, gaussian_bump, new_stats, run)
from closures.steady_drum import solve_steady_drum

MMS = Manufactured(R0_mm=8.0, R1_mm=2.0, H1_mm=1.0, cR_mm_per_s=100.0, cH_mm_per_s=-50.0, phase_rad=0.3)
DEFAULT = Scheme()


NOT_TRADEOFFS = ("order", "mass drift (relative)", "smooth error / error at cfl 0.25")


def _row(setting, seconds, error_name, error, default=False) -> dict:
    """A table row; verification figures (observed order, round-off drift, CFL breaks) are not
    time-for-accuracy settings and stay off the Pareto front."""
    return {"stage": "solver", "setting": setting, "seconds": float(seconds), "error_name": error_name,
            "error": float(error), "default": bool(default),
            "tradeoff": not any(error_name.startswith(n) for n in NOT_TRADEOFFS)}


def manufactured_error(order: int, cells: int, limiter: str = "minmod",
                       cfl: float | None = None) -> tuple[float, float]:
    """(L1 error of R plus L1 error of H at t = 0.2 s, seconds) on the manufactured solution."""
    model = make_model("bonamy", {})
    g = Grid(100.0, cells)
    scheme = Scheme(order=order, limiter=limiter, cfl=cfl or (0.9 if order == 1 else 0.45))
    t0 = time.perf_counter()
    sol = run(model, g, Problem("plane", 32.0), MMS.exact(g, 0.0), 0.2, save_every_s=0.2, scheme=scheme,
              manufactured=MMS)
    seconds = time.perf_counter() - t0
    ex = MMS.exact(g, 0.2)
    return float(np.mean(np.abs(sol.R_mm[-1] - ex.R_mm)) + np.mean(np.abs(sol.H_mm[-1] - ex.H_mm))), seconds


def time_steps(order: int, cells: int = 1000, steps: int = 10_000, cfl: float | None = None,
               model_name: str = "bonamy") -> tuple[float, float]:
    """(seconds, mass drift) for ``steps`` steps on ``cells`` cells of a bumpy layer at 30 deg."""
    model = make_model(model_name, {})
    g = Grid(float(cells), cells)
    problem = Problem("plane", 30.0)
    scheme = Scheme(order=order, cfl=cfl or (0.9 if order == 1 else 0.45))
    solver = Solver(model, g, problem, scheme)
    R0 = 5.0 + gaussian_bump(g, 2.0, 50.0, 0.5 * cells, True)
    warm = State(R0.copy(), np.zeros(cells))
    solver.advance(warm, 1e-3, 5, new_stats())
    state = State(R0.copy(), np.zeros(cells))
    stats = new_stats()
    m0 = state.mass_mm2(g)
    t0 = time.perf_counter()
    try:
        solver.advance(state, 1e9, steps, stats)
    except SolverError:
        pass  # out of steps: expected, the run is cut by the step count
    seconds = time.perf_counter() - t0
    assert int(stats[0]) == steps
    return seconds, abs(state.mass_mm2(g) - m0) / (math.fsum(R0) * g.dx_mm)


def time_drum(n_points: int = 2001, repeats: int = 3) -> tuple[float, float]:
    """(best seconds of a steady drum solve, its theta_c - 46.5 deg) for bonamy, p = 14, 6 rpm."""
    model = make_model("bonamy", {"p_per_s": 14.0, "mu": math.tan(math.radians(23.5))})
    solve_steady_drum(model, 6.0, n_points=101)
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        d = solve_steady_drum(model, 6.0, n_points=n_points)
        best = min(best, time.perf_counter() - t0)
    return best, d.theta_centre_deg - 46.5


def _raw_run(order, limiter, cfl, R, H, th0, t_end, periodic=True, q_in=0.0, R_in=0.0, mms=None, length=None):
    """Run the stepping kernel directly, without the CFL guard (for the break table): returns status."""
    model = make_model("bonamy", {})
    n = R.size
    dx = (length or n) / n
    x = (np.arange(n) + 0.5) * dx
    stats = new_stats()
    advance_kernel(model.kind)(R, H, 0.0, t_end, 5_000_000, x, dx, math.radians(th0), periodic, q_in, R_in,
                               0.0 if periodic else float(H[-1]), order, LIMITERS[limiter], cfl, 1e9,
                               model.kernel_params(), mms is not None, np.zeros(7) if mms is None else mms, stats)
    return int(stats[4])


STATUS = {0: "ok", 1: "out of steps", 2: "non-finite", 3: "R < 0", 4: "dt -> 0"}


def cfl_break_table(quick: bool = False) -> list[dict]:
    """Where each scheme breaks, cfl by cfl, with the guard off.

    Columns: smooth (manufactured solution, 200 cells, t = 0.2 s: L1 error / the error at cfl 0.25),
    front (a layer of the selected thickness onto a dry metastable bed: max overshoot of R over k,
    relative), step (a 12 mm / 2 mm step on a 24 deg plane: total variation after 0.2 s / before;
    <= 1 is TVD), status (the worst kernel status over the three).
    """
    model = make_model("bonamy", {})
    cfls = (0.25, 0.5, 0.6, 1.0, 1.1) if quick else (0.25, 0.45, 0.5, 0.55, 0.6, 0.75, 0.9, 1.0, 1.1, 1.25, 1.5, 2.0)
    schemes = ((1, "minmod"), (2, "minmod")) if quick else ((1, "minmod"), (2, "minmod"), (2, "vanleer"), (2, "mc"))
    g = Grid(100.0, 200)
    k = float(model.selected_thickness(math.radians(26.0)))
    rows = []
    for order, limiter in schemes:
        base = None
        for cfl in cfls:
            st = MMS.exact(g, 0.0)
            R, H = st.R_mm.copy(), st.H_mm.copy()
            s1 = _raw_run(order, limiter, cfl, R, H, 32.0, 0.2, mms=MMS.params(g), length=100.0)
            ex = MMS.exact(g, 0.2)
            err = np.mean(np.abs(R - ex.R_mm)) + np.mean(np.abs(H - ex.H_mm)) if s1 == 0 else np.inf
            base = err if base is None else base
            R, H = np.zeros(400), np.zeros(400)
            s2 = _raw_run(order, limiter, cfl, R, H, 26.0, 1.0, periodic=False, q_in=model.p * k * k, R_in=k)
            overshoot = (R.max() - k) / k if s2 == 0 else np.nan
            i = np.arange(300)
            R, H = np.where((i > 50) & (i < 150), 12.0, 2.0), np.zeros(300)
            tv0 = np.abs(np.diff(R)).sum()
            s3 = _raw_run(order, limiter, cfl, R, H, 24.0, 0.2)
            tv = np.abs(np.diff(R)).sum() / tv0 if s3 == 0 else np.nan
            rows.append({"order": order, "limiter": limiter, "cfl": cfl, "accepted": cfl <= CFL_LIMIT[order],
                         "smooth_error_ratio": err / base, "front_overshoot": overshoot, "step_tv_ratio": tv,
                         "status": STATUS[max(s1, s2, s3)]})
    return rows


def bench_solver(quick: bool = False) -> list[dict]:
    """The solver's benchmark rows (see the module docstring)."""
    rows = []
    cells = (50, 100, 200) if quick else (50, 100, 200, 400, 800)
    for order in (1, 2):
        manufactured_error(order, 16)  # warm-up: load the compiled kernels
        errors = []
        for n in cells:
            e, s = manufactured_error(order, n)
            errors.append(e)
            rows.append(_row(f"manufactured solution, order {order}, {n} cells", s, "L1 error R+H (mm)", e,
                             default=order == DEFAULT.order))
        observed = math.log2(errors[-2] / errors[-1])
        rows.append(_row(f"observed order {order}, {cells[-2]}->{cells[-1]} cells", 0.0, "order", observed,
                         default=order == DEFAULT.order))
    steps = 2_000 if quick else 10_000
    for order in (2, 1):
        s, drift = time_steps(order, 1000, steps)
        rows.append(_row(f"1000 cells x {steps} steps, order {order}", s, "mass drift (relative)", drift,
                         default=order == DEFAULT.order))
    if not quick:
        s, drift = time_steps(2, 1000, steps, model_name="taberlet")
        rows.append(_row(f"1000 cells x {steps} steps, order 2, taberlet (run-time dispatch)", s,
                         "mass drift (relative)", drift))
    s, dtheta = time_drum()
    rows.append(_row("steady drum, bonamy p=14, 6 rpm, 2001 points", s, "theta_c - 46.5 deg (notes)", dtheta,
                     default=True))
    for r in cfl_break_table(quick=True):
        if r["cfl"] in (0.5, 0.6, 1.0, 1.1):
            rows.append(_row(f"break: order {r['order']} {r['limiter']} cfl {r['cfl']}"
                             f"{'' if r['accepted'] else ' (refused)'}", 0.0, "smooth error / error at cfl 0.25",
                             r["smooth_error_ratio"]))
    return rows


def _print_rows(rows: list[dict]) -> None:
    width = max(len(r["setting"]) for r in rows)
    print(f"{'setting':<{width}}  {'seconds':>8}  {'error':>11}  error name")
    for r in rows:
        flag = " *" if r["default"] else ""
        print(f"{r['setting']:<{width}}  {r['seconds']:8.3f}  {r['error']:11.4g}  {r['error_name']}{flag}")


def _print_breaks(rows: list[dict]) -> None:
    print("\nwhere each scheme breaks (guard off):")
    print(f"{'scheme':<16} {'cfl':>5} {'accepted':>8} {'smooth err x':>12} {'front over':>10} {'step TV x':>9}  status")
    for r in rows:
        print(f"order {r['order']} {r['limiter']:<8} {r['cfl']:5.2f} {str(r['accepted']):>8} "
              f"{r['smooth_error_ratio']:12.3g} {r['front_overshoot']:10.2g} {r['step_tv_ratio']:9.3f}  {r['status']}")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="benchmark the Saint-Venant solver and the steady drum")
    parser.add_argument("--quick", action="store_true", help="small grids and fewer steps")
    args = parser.parse_args(argv)
    _print_rows(bench_solver(args.quick))
    _print_breaks(cfl_break_table(args.quick))
    print("\n* default setting; seconds are wall-clock, after numba compilation")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
