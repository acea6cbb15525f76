"""load_results on outputs made here: a rendered slice run, a drum result, solver runs, bad files.

* slice: a 40-frame rendered movie through ``run_scene``; the loaded numbers are the file's (read
  independently with h5py), the renderer's truth (theta 35 deg, gamma_dot 34 1/s) and their own
  bookkeeping (one track id per track window, every track point in a window, every feature in a
  frame);
* drum: the drum stage's writer (``write_drum``) on an exact straight chord with its semi-ellipse
  (physics.md: q = (|Omega|/2)(l^2 - s^2), R = sqrt(q/p)) with p = 14 1/s, so the loaded p_a must be 14
  and the loaded R(x) the semi-ellipse;
* solver: ``drumflow solve`` on a small periodic plane (mass R + H conserved to round-off in the
  loaded arrays) and on the steady drum (q = p R^2 along the loaded profile).
"""
from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import pandas as pd
import pytest

import pipeline
from pipeline.run.scene_runner import run_scene
from pipeline.cli.main import main as cli
from synthetic import render_movie as render_doc
from pipeline.errors import InputError
from pipeline.store.writer import atomic_h5, write_root_attrs
from pipeline.store.results import Closures, Results, SliceResults, load_results
from pipeline.config.scene import load_scene

DOC = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
       "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0},
       "render": {"seed": 7, "n_frames": 40}}
L = 225.0  # drum radius (mm)


@pytest.fixture(scope="module")
def slice_run(tmp_path_factory) -> tuple[Path, object]:
    root = tmp_path_factory.mktemp("results")
    scene = load_scene(render_doc({k: dict(v) for k, v in DOC.items()}, root / "movie"))
    out = root / "slice.h5"
    run_scene(scene, out)
    return out, scene


def test_slice_run_metadata_and_fits(slice_run):
    out, scene = slice_run
    r = pipeline.load_results(out)
    assert isinstance(r, Results) and isinstance(r.slice, SliceResults)
    assert r.config_hash == scene.hash and r.config == scene.doc and "[scene]" in r.config_text
    assert r.config["scene"]["fps"] == 1000.0
    assert r.products == ("features", "tracks", "slice", "timing", "frames")
    assert r.drumflow_version and r.created.startswith("20") and r.format_version.startswith("1.")
    assert r.closures is None and r.solution is None and r.drum is None and r.interfaces is None
    with h5py.File(out) as f:
        a = dict(f["slice"].attrs)
        stored_z = f["slice/profile/z_mm"][()]
        stored_timing = {k: v for k, v in f["timing"].attrs.items() if k != "units"}
    s = r.slice
    for name in ("theta_deg", "gamma_dot_per_s", "R_mm", "lambda_creep_mm", "v_creep_mm_per_s"):
        assert getattr(s, name) == a[name] and getattr(s, name + "_ci95") == a[name + "_ci95"]
        assert s.fitted()[name] == (a[name], a[name + "_ci95"])
    assert isinstance(s.flow_direction, int) and s.flow_direction == 1 and isinstance(s.steady, bool)
    assert s.n_frames == 40 and s.fps == 1000.0 and s.porthole_factor == 1.61
    assert s.creep_range_mm == tuple(a["creep_range_mm"]) and len(s.layer_fit_range_mm) == 2
    # the renderer's truth (a short movie: loose)
    assert abs(s.theta_deg - 35.0) < 0.5 and abs(s.gamma_dot_per_s - 34.0) < 0.1 * 34.0
    assert r.timing == pytest.approx(stored_timing) and set(r.timing) >= {"locate", "track", "fit"}
    assert r.stages["track"]["action"] == "run"
    assert "gamma_dot" in r.summary() and str(out) in r.summary()


def test_slice_tables_carry_units_and_add_up(slice_run):
    out, _ = slice_run
    r = load_results(out)
    p = r.slice.profile
    assert isinstance(p, pd.DataFrame) and list(p.columns[:2]) == ["z_mm", "vx_mm_per_s"]
    assert {"vx_mm_per_s_ci99", "vx_std_mm_per_s", "vz_mm_per_s", "vx2_mm2_per_s2", "rho", "rho_view", "n"} <= set(p)
    assert p.attrs["units"]["z_mm"] == "mm" and p.attrs["units"]["vx2_mm2_per_s2"] == "mm^2/s^2"
    assert p.attrs["units"]["n"] == "1"
    with h5py.File(out) as f:
        np.testing.assert_array_equal(p["z_mm"], f["slice/profile/z_mm"][()])
        n_features = int(f["slice"].attrs["n_features"])
    w, t, feat = r.slice.windows, r.tracks, r.features
    assert len(w) == r.slice.n_tracks and w.attrs["units"]["vx_px"] == "px/frame"
    assert t["track"].nunique() == r.slice.n_tracks and len(t) == int(w["length"].sum())
    assert t.groupby("track")["frame"].nunique().min() >= 5  # tracks of at least five frames
    assert len(feat) == n_features and feat["frame"].nunique() == 40
    assert feat.attrs["units"] == {"frame": "1", "x_px": "px", "y_px": "px"}
    assert r.slice.centre_histogram.sum() == pytest.approx(n_features)
    # the per-layer count is the number of track windows per layer
    assert int(p["n"].sum()) <= len(w)
    quick = load_results(out, tables=False)
    assert quick.features is None and quick.tracks is None and quick.slice.windows is None
    assert quick.slice.gamma_dot_per_s == r.slice.gamma_dot_per_s


# --------------------------------------------------------------------------------------------
# drum results through the drum stage's writer


def chord_drum(r0_mm=20.0, theta_deg=30.0, omega_rpm=3.0, p=14.0, n=500):
    """An exact straight interface and its semi-ellipse free surface (X, H, S on one grid; NaN outside)."""
    om = omega_rpm * 2 * math.pi / 60
    th = math.radians(theta_deg)
    half = math.sqrt(L ** 2 - r0_mm ** 2)
    Xm, Hm = r0_mm * math.sin(th), -r0_mm * math.cos(th)
    u = np.linspace(-half, half, 200001)  # from the chord's midpoint, uphill positive
    R = np.sqrt(np.clip(om * (half ** 2 - u ** 2) / (2 * p), 0, None))
    Xs = Xm + u * math.cos(th) - R * math.sin(th)
    Hs = Hm + u * math.sin(th) + R * math.cos(th)
    X = np.linspace(Xm - half * math.cos(th), Xm + half * math.cos(th), n)
    H = Hm + (X - Xm) * math.tan(th)
    keep = slice(int(np.argmin(Xs)), None)  # from P down to where the surface folds back: single-valued
    S = np.interp(X, Xs[keep], Hs[keep], left=np.nan, right=np.nan)
    return X, H, S, om, half, Xm, Hm, th


def write_drum_output(path: Path) -> None:
    from closures.fitting import fit_drum, flow_rate_exact
    from closures.geometry import curvilinear
    from pipeline.drum.drum_stage import DrumResult, ViewResult, write_drum
    from pipeline.drum.interfaces import Profiles

    X, H, S, om, *_ = chord_drum()
    prof = Profiles(X, H, S, np.zeros_like(X), np.zeros_like(X), 20, 12.0, (4.0, 313.2))
    curv = curvilinear(X, H, S, radius_mm=L)
    q = flow_rate_exact(curv.X_mm, curv.H_mm, om, L)
    closures = fit_drum(curv, 3.0, L, 34.0, n_boot=50, seed=1)
    view = ViewResult("frames", (4.0, 313.2), False, 500, 12.0, 2.0)
    res = DrumResult(prof, curv, q, closures, [view], 34.0, "closure.gamma_dot_per_s", 3.0, L,
                     {"interfaces": 1.0, "curvilinear": 0.1, "closures": 0.2})
    with atomic_h5(path) as f:
        groups = write_drum(f, res)
        t = f.create_group("timing")
        t.attrs.update(res.timing)
        t.attrs["units"] = "s"
        write_root_attrs(f, config_text='[scene]\nkind = "drum"\n', config_hash="abc", source="frames",
                         products=groups + ["timing"])


def test_drum_groups(tmp_path):
    out = tmp_path / "drum.h5"
    write_drum_output(out)
    r = load_results(out)
    assert r.products == ("interfaces", "interfaces/curvilinear", "closures", "timing") and r.slice is None
    assert r.config == {"scene": {"kind": "drum"}} and r.timing["closures"] == 0.2
    i = r.interfaces
    assert list(i.columns) == ["X_mm", "H_mm", "S_mm", "H_std_mm", "S_std_mm"]
    np.testing.assert_array_equal(i["X_mm"], chord_drum()[0])
    assert i.attrs["units"]["X_mm"] == "mm" and i.attrs["n_bursts"] == 20 and i.attrs["view0_centre_px"] == (4.0, 313.2)
    c = r.curvilinear
    assert c.columns[0] == "x_mm" and c["valid"].dtype == bool and c.attrs["x0_kind"] == "P"
    # the loaded R(x) is the semi-ellipse of the exact chord
    X, H, S, om, half, Xm, Hm, th = chord_drum()
    ok = c["valid"] & np.isfinite(c["R_mm"])
    u = (c["X_mm"][ok] - Xm) / math.cos(th)
    exact = np.sqrt(np.clip(om * (half ** 2 - u ** 2) / (2 * 14.0), 0, None))
    inner = np.abs(u) < 0.9 * half
    np.testing.assert_allclose(c["R_mm"][ok][inner], exact[inner], rtol=2e-3)
    cl = r.closures
    assert isinstance(cl, Closures) and cl.best in ("a", "b", "undecided")
    assert cl.p_a_per_s == pytest.approx(14.0, rel=0.01) and cl.p_a_per_s_ci95 >= 0
    assert cl.gamma_dot_per_s == 34.0 and cl.gamma_dot_source == "closure.gamma_dot_per_s" and cl.omega_rpm == 3.0
    assert {"p_a_per_s", "p_b_per_s", "mu", "eta_per_m", "mu_fitted_p", "eta_fitted_p_per_m"} <= set(cl.fitted())
    assert cl.profile.columns[0] == "x_mm" and cl.profile.attrs["units"]["q_mm2_per_s"] == "mm^2/s"
    np.testing.assert_allclose(cl.profile["q_mm2_per_s"], 0.5 * om * (L ** 2 - c["X_mm"] ** 2 - c["H_mm"] ** 2),
                               rtol=1e-9, atol=1e-9)
    assert set(cl.F1F2) >= {"theta_deg", "F1_mm_per_s", "F2_per_mm_per_s"} and cl.F1F2_fitted_p is not None
    assert "p_a_per_s = 14 +- " in r.summary()


# --------------------------------------------------------------------------------------------
# solver outputs through `drumflow solve`


PLANE = """[solver]
problem = "plane"
length_mm = 500.0
cells = 60
t_end_s = 0.2
cfl = 0.5
save_every_s = 0.05
[bed]
theta_deg = 30.0
[initial]
R_mm = 5.0
bump_mm = 2.0
bump_width_mm = 50.0
[closure]
model = "bonamy"
gamma_dot_per_s = 34.0
mu = 0.435
eta_per_m = 10.0
"""

DRUM = """[solver]
problem = "drum-steady"
[drum]
diameter_mm = 450.0
omega_rpm = 6.0
fill = 0.5
[closure]
model = "bonamy"
gamma_dot_per_s = 34.0
mu = 0.4348
eta_per_m = 10.0
p_per_s = 14.0
"""


def test_solver_outputs(tmp_path):
    (tmp_path / "plane.toml").write_text(PLANE)
    (tmp_path / "drum.toml").write_text(DRUM)
    assert cli(["solve", str(tmp_path / "plane.toml"), "-q"]) == 0
    assert cli(["solve", str(tmp_path / "drum.toml"), "-q"]) == 0
    plane = load_results(tmp_path / "plane.h5")
    s = plane.solution
    assert plane.products == ("solution", "closure") and plane.closure_model["model"] == "bonamy"
    assert s.R_mm.shape == s.H_mm.shape == (len(s.t_s), 60) and s.x_mm.shape == (60,)
    assert s.t_s[0] == 0.0 and s.t_s[-1] == pytest.approx(0.2) and s.order == 2 and s.problem == "plane"
    assert s.units["R_mm"] == "mm" and s.units["t_s"] == "s"
    # the initial state of the config: R = 5 mm + a 2 mm Gaussian bump (sigma 50 mm) at the middle, flat bed
    # (atol: the periodic images of the bump add ~1e-5 mm at the ends)
    np.testing.assert_allclose(s.R_mm[0], 5.0 + 2.0 * np.exp(-0.5 * ((s.x_mm - 250.0) / 50.0) ** 2), atol=1e-4)
    np.testing.assert_allclose(s.H_mm[0], 0.0, atol=1e-12)
    # periodic plane: the integral of R + H over the cells is conserved to round-off
    mass = (s.R_mm + s.H_mm).sum(axis=1)
    assert np.max(np.abs(mass - mass[0])) <= 1e-12 * s.R_mm[0].sum()
    assert s.mass_drift_rel <= 1e-12
    snap = s.snapshot(0.11)
    assert snap.attrs["t_s"] == pytest.approx(0.1) and list(snap.columns[:3]) == ["x_mm", "R_mm", "H_mm"]
    np.testing.assert_array_equal(snap["R_mm"], s.R_mm[2])
    d = load_results(tmp_path / "drum.h5").drum
    prof = d.profile
    assert prof.columns[0] == "X_mm" and prof.attrs["units"]["theta_deg"] == "deg"
    assert abs(d.theta_centre_deg - 46.5) < 1.0 and d.R_centre_mm == pytest.approx(prof["R_mm"].max(), rel=1e-3)
    # q = (|Omega|/2)(L^2 - X^2 - H^2) = p R^2 along the loaded profile
    om = 6.0 * 2 * math.pi / 60
    q = 0.5 * om * (L ** 2 - prof["X_mm"] ** 2 - prof["H_mm"] ** 2)
    np.testing.assert_allclose(14.0 * prof["R_mm"] ** 2, q, rtol=1e-6, atol=1e-6 * q.max())


# --------------------------------------------------------------------------------------------
# not a drumflow output


def test_files_that_are_not_drumflow_outputs(tmp_path, slice_run):
    with pytest.raises(InputError, match="results file not found"):
        load_results(tmp_path / "none.h5")
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    with pytest.raises(InputError, match=r"notes\.h5: not an HDF5 file"):
        load_results(text)
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.create_dataset("x", data=[1, 2, 3])
    with pytest.raises(InputError, match=r"other\.h5: not a drumflow output \(no root attribute 'format_version'\)"):
        load_results(other)
    newer = tmp_path / "newer.h5"
    with h5py.File(slice_run[0]) as src, h5py.File(newer, "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        f.attrs["format_version"] = "2.0"
    with pytest.raises(InputError, match=r"format_version 2\.0 is newer"):
        load_results(newer)
    broken = tmp_path / "broken.h5"
    with h5py.File(slice_run[0]) as src, h5py.File(broken, "w") as f:
        for k, v in src.attrs.items():
            f.attrs[k] = v
        src.copy(src["slice"], f, "slice")
        del f["slice"].attrs["R_mm"]
    with pytest.raises(InputError, match=r"broken\.h5: /slice has no 'R_mm'"):
        load_results(broken)
