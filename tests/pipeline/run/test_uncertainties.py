"""Intervals and systematics against known truth: the renderers' parameters and an exact drum profile."""
import dataclasses

import numpy as np
import pytest

import pipeline
from pipeline.cli.bench.coverage import INDEP_THICK, coverage_rows, run_independent


def _tracks(seed, g=34.0, R=12.0, vc=3.0, lam=7.6, d=3.0, n_frames=200, window=10):
    """Track windows of a movie with known truth: beads at fixed heights in rows off the centre of
    their layers, each with a velocity offset that persists over ~5 windows (AR(1)), plus noise."""
    rng = np.random.default_rng(seed)
    n_beads, n_win = 500, n_frames // window
    z_b = -rng.uniform(0.3, R + 25.0, n_beads)
    z_b = np.floor(z_b / d) * d + d - rng.uniform(0.05, 0.8, n_beads)  # the top of each layer
    sigma = np.where(z_b > -R, 6.0, 0.05 * np.exp((z_b + R) / lam) + 0.02)
    keep = np.exp(-1 / 5)
    off = np.empty((n_win, n_beads))
    off[0] = rng.normal(0, 1, n_beads)
    for k in range(1, n_win):
        off[k] = keep * off[k - 1] + np.sqrt(1 - keep ** 2) * rng.normal(0, 1, n_beads)
    law = np.where(z_b > -R, g * (z_b + R) + vc, vc * np.exp((z_b + R) / lam))
    v = law[None, :] + sigma[None, :] * (off + 0.5 * rng.normal(0, 1, off.shape))
    t = np.repeat(np.arange(n_win) * window, n_beads)
    return np.tile(z_b, n_win), v.ravel(), t


def test_truth_within_ci95_plus_sys_over_seeds():
    # truth: the law the tracks are drawn from (g 34, R 12, v_c 3, lambda 7.6); windows correlated
    # in time: the block covariance over time widens the layer's intervals to hold the truth
    from pipeline.slice.slice_fit import fit_slice

    truth = {"gamma_dot_per_s": 34.0, "R_mm": 12.0, "lambda_creep_mm": 7.6, "v_creep_mm_per_s": 3.0}
    results, plain = [], 0
    for seed in range(12):
        z, v, t = _tracks(seed)
        fit = fit_slice(z, v, 3.0, t_frame=t)
        results.append(("tracks", seed, {"fit": {k: (getattr(fit, k), getattr(fit, k + "_ci95"),
                                                     getattr(fit, k + "_sys")) for k in truth}, "truth": truth}))
        indep = fit_slice(z, v, 3.0)
        plain += abs(indep.gamma_dot_per_s - 34.0) <= indep.gamma_dot_per_s_ci95
    rows = {r["setting"]: r for r in coverage_rows(results)}
    for name, r in rows.items():
        assert r["coverage_sys"] >= 11 / 12, (name, r["coverage_sys"])
    assert rows["gamma_dot_per_s"]["coverage"] >= 10 / 12
    assert plain < 10  # tracks counted as independent: the intervals are too narrow
    assert abs(rows["lambda_creep_mm"]["bias"]) < 0.05


@pytest.mark.slow  # three independently rendered movies
def test_lambda_on_an_independent_thick_layer():
    # truth: render_independent_slice's parameters (R 20 mm at 38 deg, lambda 7.6 mm, v_c 8 mm/s)
    fits = [run_independent(dict(INDEP_THICK, width_px=320), seed, 50)["fit"] for seed in range(3)]
    lam = np.mean([f["lambda_creep_mm"][0] for f in fits])
    gdot = np.mean([f["gamma_dot_per_s"][0] for f in fits])
    assert abs(lam / INDEP_THICK["lambda_creep_mm"] - 1) < 0.10
    assert abs(gdot / INDEP_THICK["gamma_dot_per_s"] - 1) < 0.01


def test_outputs_hold_the_systematics(tmp_path):
    # a slice run writes NAME_sys beside NAME_ci95, loads and prints it; truth within ci95 + sys
    from synthetic import DEFAULT_SLICE, render_movie

    doc = {k: dict(v) for k, v in DEFAULT_SLICE.items()}
    doc["render"].update(n_frames=80, width_px=240, height_px=200, surface_row_px=40.0)  # a small view: quick
    scene = render_movie(doc, tmp_path / "movie")
    from pipeline.config.scene import load_scene
    from pipeline.run.scene_runner import run_scene

    summary = run_scene(load_scene(scene), tmp_path / "out.h5")
    assert "(stat) +-" in summary and "(sys)" in summary
    s = pipeline.load_results(tmp_path / "out.h5").slice
    sys = s.systematics()
    assert set(sys) >= {"gamma_dot_per_s", "R_mm", "lambda_creep_mm", "v_creep_mm_per_s"}
    for name in ("gamma_dot_per_s", "lambda_creep_mm"):
        value, ci95 = s.fitted()[name]
        assert abs(value - DEFAULT_SLICE["render"][name]) <= ci95 + sys[name], name
    assert "(sys)" in pipeline.load_results(tmp_path / "out.h5").summary()


def test_lag_systematic_of_p_mu_eta_on_an_exact_profile():
    # truth: the forward model's steady drum (p = 14 1/s); a zero-lag profile 5 % thicker moves
    # p by exactly p (1 - 1 / 1.05^2) (q = p R^2 at fixed q), and an identical one by nothing
    from closures import Bonamy, curvilinear, solve_steady_drum
    from closures.fitting import fit_drum

    d = solve_steady_drum(Bonamy(p_per_s=14.0), 4.0, n_points=201)
    curv = curvilinear(d.X_mm, d.H_mm, d.S_mm, radius_mm=225.0)
    same = fit_drum(curv, 4.0, 225.0, 34.0, n_boot=10, curv_zero_lag=curv).systematics()
    assert set(same) >= {"p_a_per_s", "mu_fitted_p", "eta_fitted_p_per_m"}
    assert max(same.values()) < 1e-9
    thick = dataclasses.replace(curv, R_mm=curv.R_mm * 1.05)
    dc = fit_drum(curv, 4.0, 225.0, 34.0, n_boot=10, curv_zero_lag=thick)
    assert dc.systematics()["p_a_per_s"] == pytest.approx(dc.scenarios.p_a_per_s * (1 - 1 / 1.05 ** 2), rel=1e-6)
    assert dc.systematics()["mu_fitted_p"] > 0
