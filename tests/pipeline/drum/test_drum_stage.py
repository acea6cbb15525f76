"""The drum stage end to end on rendered movies: R(x), p, the scenario, the HDF5 layout, bad input."""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import h5py
import numpy as np
import pytest

from pipeline.config.schema import read_toml
from pipeline.drum.drum_stage import analyse_drum, write_drum
from pipeline.errors import ConfigError, InputError
from pipeline.store.writer import atomic_h5
from pipeline.config.scene import load_scene, scene_from_doc
from synthetic.drum_movie import render

FAST = ["interfaces.bursts=2", "closure.n_boot=200"]


def render_movie(out: Path, n_frames: int = 50, **render_kw) -> Path:
    drum = render_kw.pop("drum", {})
    doc = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468},
           "beads": {"diameter_mm": 3.0},
           "drum": {"diameter_mm": 450.0, "omega_rpm": 3.0, **drum},
           "render": {"n_frames": n_frames, **render_kw}}
    render(doc, out)
    return out


def truth_of(out: Path) -> dict:
    with h5py.File(out / "truth.h5", "r") as f:
        return {k: f["truth"][k][()] for k in f["truth"]}


def R_error(result, truth: dict) -> np.ndarray:
    """Measured minus true R (mm) at the same interface X over the central 80 % of the valid layer."""
    c = result.curv
    ok = c.valid & np.isfinite(c.R_mm)
    a, b = c.X_mm[ok].min(), c.X_mm[ok].max()
    m = ok & (c.X_mm > a + 0.1 * (b - a)) & (c.X_mm < b - 0.1 * (b - a))
    order = np.argsort(truth["X_mm"])
    return c.R_mm[m] - np.interp(c.X_mm[m], truth["X_mm"][order], truth["R_mm"][order])


@pytest.fixture(scope="module")
def straight3(tmp_path_factory):
    out = render_movie(tmp_path_factory.mktemp("straight3"))
    return out, analyse_drum(load_scene(out / "scene.toml", FAST))


@pytest.fixture(scope="module", params=["a", "b"])
def curved6(request, tmp_path_factory):
    out = render_movie(tmp_path_factory.mktemp(f"curved6{request.param}"), drum={"omega_rpm": 6.0},
                       interface="curved", scenario=request.param, half="both")
    return request.param, out, analyse_drum(load_scene(out / "scene.toml", FAST))


def test_straight_chord_thickness_and_p(straight3):
    out, res = straight3
    dR = R_error(res, truth_of(out))
    assert dR.size > 30 and math.sqrt(np.mean(dR ** 2)) < 2.0
    assert res.closures.scenarios.p_a_per_s == pytest.approx(14.0, rel=0.10)
    assert res.curv.x0_kind == "P"  # the right half shows the top point on the wall
    assert set(res.timing) == {"interfaces", "curvilinear", "closures"}


def test_curved_interface_picks_the_scenario(curved6):
    scenario, out, res = curved6
    s = res.closures.scenarios
    assert s.best == scenario
    p = s.p_a_per_s if scenario == "a" else s.p_b_per_s
    assert p == pytest.approx(14.0, rel=0.10)
    dR = R_error(res, truth_of(out))
    assert math.sqrt(np.mean(dR ** 2)) < 2.0
    assert len(res.views) == 2 and res.profiles.X_mm[0] < -200 and res.profiles.X_mm[-1] > 200
    if scenario == "a":  # the interface was drawn with the slope law's mu, eta (the steady state of
        # the dynamic equations, whose fit is eq. 14 with p = gamma_dot / 2: mu, eta_per_m)
        m = res.closures.mu_eta
        assert m.mu == pytest.approx(0.4348, rel=0.10)
        assert m.eta_per_m == pytest.approx(10.0, rel=0.25)


def test_two_halves_x_and_theta_across_the_unseen_centre(curved6):
    """Both halves, nothing seen for ~27 mm about the centre.  Truth: the renderer's x (arc length
    from P) and theta along its interface.  The arc across the gap and theta at its edges must be
    right (a fit reaching across the gap made the arc 63 mm against 41.5 and theta 14 deg off)."""
    _, out, res = curved6
    t, c = truth_of(out), res.curv
    order = np.argsort(t["X_mm"])
    x_true = np.interp(c.X_mm, t["X_mm"][order], t["x_mm"][order])
    th_true = np.interp(c.X_mm, t["X_mm"][order], t["theta_deg"][order])
    Xs = res.profiles.X_mm[np.isfinite(res.profiles.H_mm)]
    k = int(np.argmax(np.diff(Xs)))
    lo, hi = Xs[k], Xs[k + 1]
    assert hi - lo > 15.0  # the unseen centre (15.9 mm for scenario b's interface, 27 mm for a's)
    i_lo, i_hi = np.flatnonzero(c.X_mm <= lo).min(), np.flatnonzero(c.X_mm >= hi).max()  # x grows downhill
    arc, arc_true = c.x_mm[i_lo] - c.x_mm[i_hi], x_true[i_lo] - x_true[i_hi]
    assert abs(arc - arc_true) < 2.5  # mm (measured 2.25 on scenario a's interface at 6 rpm)
    near = (c.X_mm > lo - 15.0) & (c.X_mm < hi + 15.0)
    # deg: H reads 3-5 mm high 5-12 mm inside a view's inner edge on these interfaces (the steady
    # state of the dynamic equations), which tilts theta there by up to 8.8 deg (measured)
    assert np.max(np.abs(c.theta_deg - th_true)[near]) < 10.0
    dx = (c.x_mm - x_true) - (c.x_mm - x_true)[np.isfinite(x_true)][0]  # x0 may be the uppermost point
    assert np.nanmax(np.abs(dx)) < 5.0
    assert not c.valid[(c.X_mm > lo) & (c.X_mm < hi)].any()


@pytest.mark.parametrize("scenario", ["a", "b"])
def test_one_half_of_a_curved_movie_picks_the_scenario(scenario, tmp_path):
    """One left half at 6 rpm sees slopes from ~0 to ~39 deg: enough to tell (a) from (b) alone
    (150 frames, 6 bursts; the harder right half, 44-58 deg, needs the paper's 20: pipeline.cli.bench.drum_bench)."""
    out = render_movie(tmp_path / "movie", n_frames=150, drum={"omega_rpm": 6.0}, interface="curved",
                       scenario=scenario, half="left", seed=7)
    res = analyse_drum(load_scene(out / "scene.toml", ["interfaces.bursts=6", "closure.n_boot=200"]))
    s = res.closures.scenarios
    assert s.best == scenario
    p = s.p_a_per_s if scenario == "a" else s.p_b_per_s
    assert p == pytest.approx(14.0, rel=0.10)
    assert math.sqrt(np.mean(R_error(res, truth_of(out)) ** 2)) < 2.0


def test_write_drum_layout(straight3, tmp_path):
    _, res = straight3
    with atomic_h5(tmp_path / "out.h5") as f:
        groups = write_drum(f, res)
    assert groups == ["interfaces", "interfaces/curvilinear", "closures"]
    with h5py.File(tmp_path / "out.h5", "r") as f:
        lengths = {f["interfaces"][n].shape for n in ("X_mm", "H_mm", "S_mm", "H_std_mm", "S_std_mm")}
        assert len(lengths) == 1
        cur = f["interfaces/curvilinear"]
        assert len({cur[n].shape for n in ("x_mm", "X_mm", "theta_deg", "R_mm", "q_mm2_per_s")}) == 1
        for g in ("interfaces", "interfaces/curvilinear"):
            for name, ds in f[g].items():
                if isinstance(ds, h5py.Dataset):
                    assert "units" in ds.attrs, f"/{g}/{name}"
        assert {"x0_X_mm", "x0_H_mm"} <= set(cur.attrs)
        cl = f["closures"].attrs
        for name in ("p_a_per_s", "p_b_per_s", "mu", "eta_per_m", "mu_fitted_p", "eta_fitted_p_per_m"):
            assert name in cl and name + "_ci95" in cl
        assert cl["best"] in ("a", "b", "undecided") and "rms_a_mm" in cl and "rms_b_mm" in cl
        ia = f["interfaces"].attrs  # the second lag and the zero-lag check of the scenario verdict
        assert (ia["lag_frames"], ia["lag2_frames"]) == (8, 16) and ia["H_lag_bias_rms_mm"] > 0
        assert f["interfaces/H_zero_lag_mm"].shape == f["interfaces/H_mm"].shape
        assert cl["best_single_lag"] in ("a", "b", "undecided") and cl["best_zero_lag"] in ("a", "b", "undecided")
        assert cl["best_zero_lag_no_reach"] in ("a", "b", "undecided")
        assert np.isfinite(cl["rms_a_zero_lag_no_reach_mm"]) and np.isfinite(cl["rms_b_zero_lag_no_reach_mm"])
        assert "p_a_zero_lag_per_s_ci95" in cl and "p_b_zero_lag_per_s_ci95" in cl
        # the lag-bias model behind the zero-lag check: H(k) reads low where the bed crosses the interface
        assert ia["view0_lag_bias_beta"] < 0 and 0 < ia["view0_lag_bias_resid_rms_mm"] < 1.0
        assert math.isfinite(ia["view0_lag_bias_offset_mm"])
        for name in ("theta_deg", "F1_mm_per_s", "F2_per_mm_per_s"):
            assert "units" in f["closures/F1F2"][name].attrs
        q = cur["q_mm2_per_s"][()]
        X, H = cur["X_mm"][()], cur["H_mm"][()]
        assert np.allclose(q, 0.5 * 3 * 2 * math.pi / 60 * (225.0 ** 2 - X ** 2 - H ** 2))


def test_axis_from_the_rim(straight3):
    out, res = straight3
    doc = read_toml(out / "scene.toml")
    given = doc["drum"].pop("centre_px")
    doc["interfaces"] = {"bursts": 1}
    doc["closure"]["n_boot"] = 50
    found = analyse_drum(scene_from_doc(doc, base=out))
    assert found.views[0].axis_from_rim
    assert math.dist(found.views[0].centre_px, given) < 1.5


def test_gamma_dot_from_a_slice_result(straight3, tmp_path):
    out, _ = straight3
    with h5py.File(tmp_path / "slice.h5", "w") as f:
        f.create_group("slice").attrs["gamma_dot_per_s"] = 30.0
    doc = read_toml(out / "scene.toml")
    doc["closure"] = {"slice": str(tmp_path / "slice.h5"), "n_boot": 50}
    doc["interfaces"] = {"bursts": 1}
    res = analyse_drum(scene_from_doc(doc, base=out))
    assert res.gamma_dot_per_s == 30.0 and res.closures.gamma_dot_per_s == 30.0


def test_without_gamma_dot_everything_but_the_force_fits(straight3, tmp_path):
    """No closure.slice nor gamma_dot_per_s: H, S, R, q and p are measured and written, mu, eta and
    F are not, and one attribute says what they need.  Truth: the renderer's straight chord, p = 14 /s,
    and the exact q of eq. 6 on the written H."""
    out, with_g = straight3
    doc = read_toml(out / "scene.toml")
    doc["closure"] = {"n_boot": 200}
    doc["interfaces"] = {"bursts": 2}
    res = analyse_drum(scene_from_doc(doc, base=out))
    assert res.gamma_dot_per_s is None and res.closures.mu_eta is None and res.closures.F1F2 is None
    assert "need the shear rate" in res.summary()
    # the same H, S, R and p as the run given gamma_dot (the shear rate enters only the force fits)
    assert np.array_equal(res.profiles.H_mm, with_g.profiles.H_mm, equal_nan=True)
    assert res.closures.scenarios.p_a_per_s == pytest.approx(with_g.closures.scenarios.p_a_per_s)
    assert abs(res.closures.scenarios.p_a_per_s / 14.0 - 1) < 0.1
    with atomic_h5(tmp_path / "out.h5") as f:
        write_drum(f, res)
    with h5py.File(tmp_path / "out.h5", "r") as f:
        for name in ("X_mm", "H_mm", "S_mm"):
            assert np.isfinite(f["interfaces"][name][()]).sum() > 100
        cur, cl = f["interfaces/curvilinear"], f["closures"].attrs
        R = cur["R_mm"][()]
        assert np.nanmax(R) > 5 and "units" in cur["q_mm2_per_s"].attrs
        X, H = cur["X_mm"][()], cur["H_mm"][()]
        assert np.allclose(cur["q_mm2_per_s"][()], 0.5 * 3 * 2 * math.pi / 60 * (225.0 ** 2 - X ** 2 - H ** 2))
        assert "p_a_per_s_ci95" in cl and "p_b_per_s" in cl and cl["best"] in ("a", "b", "undecided")
        assert not {"mu", "eta_per_m", "gamma_dot_per_s"} & set(cl) and "F1F2" not in f["closures"]
        assert "closure.gamma_dot_per_s" in cl["needs_gamma_dot"]


def test_bad_input(straight3, tmp_path):
    out, _ = straight3
    doc = read_toml(out / "scene.toml")
    bad = {**doc, "drum": {k: v for k, v in doc["drum"].items() if k != "omega_rpm"}}
    with pytest.raises(ConfigError, match="omega_rpm"):
        analyse_drum(scene_from_doc(bad, base=out))
    with pytest.raises(ConfigError, match="omega_rpm = 0"):
        scene_from_doc({**doc, "drum": {**doc["drum"], "omega_rpm": 0.0}}, base=out)
    with pytest.raises(InputError, match="not found"):
        analyse_drum(scene_from_doc({**doc, "closure": {"slice": "missing.h5"}}, base=out))
    with pytest.raises(ConfigError, match="unknown key views\\[0\\].colour"):
        scene_from_doc({**doc, "views": [{"frames": "frames", "colour": 1}]}, base=out)
    with pytest.raises(ConfigError, match="missing required key views\\[0\\].frames"):
        scene_from_doc({**doc, "views": [{"centre_px": [1.0, 2.0]}]}, base=out)
    with pytest.raises(ConfigError, match="drum scenes"):
        scene_from_doc({**doc, "scene": {**doc["scene"], "kind": "slice"}, "views": [{"frames": "frames"}]})
    with pytest.raises(InputError, match="frames not found"):
        analyse_drum(scene_from_doc({**doc, "scene": {**doc["scene"], "frames": "nowhere"}}, base=out))


def test_lag_bias_model_recovers_a_lag_linear_bias():
    """H(L) = H_true + L/k (beta m + c) + b0 + noise, m = |Omega| |w| k / fps (first order in the lag
    L, b0 independent of it): fitted on H(2k) - H(k), the model gives beta and c, and the zero-lag
    profile 2 H(k) - H(2k) is H_true + b0 to the noise of H(k) alone (the measured H(2k), from
    every second burst, is noisier)."""
    from pipeline.drum.interfaces import Profiles, extrapolate_lag, fit_lag_bias

    rng = np.random.default_rng(3)
    X = np.linspace(0.0, 200.0, 400)
    H_true = -0.6 * X
    w = X - 60.0  # feeds to the right of X = 60 mm, takes back to its left
    omega, fps, k = 6 * 2 * math.pi / 60, 250.0, 6
    m = omega * np.abs(w) * k / fps
    beta, c, b0 = -1.6, 0.1, 1.4
    H_k = H_true + beta * m + c + b0 + rng.normal(0, 0.1, X.size)
    H_2k = H_true + 2 * (beta * m + c) + b0 + rng.normal(0, 0.3, X.size)
    H_2k[::7] = np.nan  # columns without the second lag
    nan = np.full(X.size, np.nan)
    prof = Profiles(X_mm=X, H_mm=H_k, S_mm=H_k + 20, H_std_mm=nan, S_std_mm=nan, n_bursts=20, threshold=10.0,
                    centre_px=(0.0, 0.0), lag_frames=k, H_lag2_mm=H_2k, lag2_frames=2 * k)
    modelled, model = fit_lag_bias(prof, w, omega, fps)
    assert model.beta == pytest.approx(beta, abs=0.1) and model.offset_mm == pytest.approx(c, abs=0.1)  # 3 sigma
    assert model.resid_rms_mm == pytest.approx(math.sqrt(0.1 ** 2 + 0.3 ** 2), rel=0.1)
    assert model.n_columns == np.isfinite(H_2k).sum()
    H0 = extrapolate_lag(modelled).H_mm
    assert np.all(np.isfinite(H0))  # also where H(2k) was not measured
    assert np.sqrt(np.mean((H0 - H_true - b0) ** 2)) < 0.12
    pointwise = extrapolate_lag(prof).H_mm
    assert np.sqrt(np.nanmean((pointwise - H_true - b0) ** 2)) > 0.3
    # too few columns, or no second lag: unchanged, no model
    few = dataclasses.replace(prof, H_lag2_mm=np.where(X < 5, H_2k, np.nan))
    same, none = fit_lag_bias(few, w, omega, fps)
    assert same is few and none.n_columns == 0 and math.isnan(none.beta)
    assert fit_lag_bias(dataclasses.replace(prof, H_lag2_mm=None), w, omega, fps)[1].n_columns == 0


def test_warm_up_compiles_the_drum_kernels_which_release_the_gil():
    """``drumflow batch`` warms the kernels in the parent before it starts workers: numba compiles
    (or loads from its cache) the uint8 kernels the stage calls, which run without the GIL."""
    from pipeline.drum.drum_stage import warm_up
    from pipeline.drum.interfaces import kernels

    warm_up()
    k = kernels()
    assert k.__name__ == "pipeline.drum.drum_kernels"
    for name in ("turn_cubic_u8", "flag_turned_u8", "flag_below", "or_changed_either_u8"):
        assert getattr(k, name).targetoptions.get("nogil") is True, name
    assert k.flag_turned_u8.signatures and k.turn_cubic_u8.signatures
