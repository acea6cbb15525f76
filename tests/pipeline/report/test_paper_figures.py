"""Figs. 3, 6 and 7 (``pipeline.report.paper_figures``) on outputs made here, checked against the renders' truth.

The runs (module fixture): two rendered slices at 6 rpm, 20 frames each, off the drum's centre
(``[render] dR_dx`` = +-0.05, ``off_centre_mm`` = -+50), through ``run_scene``; a
rendered half drum (3 rpm, 50 frames, a 240 x 200 px view) through the drum stage.

Checks: fig. 3's arrows sit on true beads of that frame and move with the rendered profile; fig. 6
takes the two slices in their order along the layer, draws each profile translated by its own R,
and the shear rates and thicknesses measured are those of the rendered off-centre field where the
slice's windows sample it;
fig. 7's H is the stage's H, the burst's own lower edge lies one highlight reach below it, and the
binarised comparison is part of the burst; a run whose frames are gone gets no fig. 3 or 7 and one
log line.
"""
from __future__ import annotations

import io
import logging
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest
from matplotlib.quiver import Quiver

from pipeline.config.scene import load_scene
from pipeline.report.paper_figures import (frame_processing, off_centre_slices, paper_figure_specs, processing_figure,
                                           velocity_field, velocity_field_figure)
from pipeline.report.report_inputs import load_runs
from pipeline.run.scene_runner import run_scene
from synthetic import render_movie
from synthetic.slice_movie import (SliceRender, flow_axes, frame_centre_x_mm, frame_origin_mm, local_thickness_mm,
                                   local_velocity)

PX = 0.227
SLICE_RENDER = {"n_frames": 20, "R_mm": 10.0,
                "theta_deg": 35.0}
PLACES = {"up": (-50.0, 0.05, 4), "down": (50.0, -0.05, 5)}  # place along the layer (mm), dR/dx, seed


def slice_doc(place_mm: float, dR_dx: float, seed: int) -> dict:
    return {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": PX},
            "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0, "omega_rpm": 6.0},
            "render": {**SLICE_RENDER, "seed": seed, "dR_dx": dR_dx, "off_centre_mm": place_mm}}


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("paper_figures")
    files = {}
    for name, (place, slope, seed) in PLACES.items():
        scene = render_movie(slice_doc(place, slope, seed), root / f"movie_{name}")
        files[name] = root / f"{name}.h5"
        run_scene(load_scene(scene), files[name])
    drum = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468}, "beads": {"diameter_mm": 3.0},
            "drum": {"diameter_mm": 450.0, "omega_rpm": 3.0},
            "render": {"n_frames": 50, "p_per_s": 14.0, "width_px": 240, "height_px": 200}}
    scene = render_movie(drum, root / "movie_drum")
    files["drum"] = root / "drum.h5"
    run_scene(load_scene(scene, ["interfaces.bursts=2", "closure.n_boot=200"]), files["drum"])
    return files


@pytest.fixture(scope="module")
def runs(outputs):
    return {r.label: r for r in load_runs(list(outputs.values()))}


def png_bytes(fig) -> int:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=30)
    return len(buf.getvalue())


def test_specs_name_the_three_figures(runs):
    names = [s.name for s in paper_figure_specs(list(runs.values()))]
    assert names == ["fig3_velocity_field_up", "fig3_velocity_field_down", "fig6_off_centre",
                     "fig7_processing_drum"]


def test_fig3_arrows_are_true_beads_moving_with_the_rendered_profile(runs, outputs):
    run = runs["down"]
    v = velocity_field(run)
    movie = outputs["down"].parent / "movie_down"
    with h5py.File(movie / "truth.h5") as f:
        b = f["beads"]
        at = b["frame"][()] == v.frame
        seen = b["visible"][()][at].astype(bool)
        tx, ty, tz = (b[k][()][at][seen] for k in ("x_px", "y_px", "z_mm"))
        place, slope, seed = PLACES["down"]
        p = SliceRender(**{**SLICE_RENDER, "seed": seed, "dR_dx": slope})
        ex, _ = flow_axes(p.theta_deg, p.flow_direction)
        lab = np.stack([tx * PX, -ty * PX], 1) - frame_origin_mm(p, PX)
        tx_mm = lab @ ex - frame_centre_x_mm(p, PX)  # along the flow from the frame's centre
    # every arrow starts on a bead the frame shows (its track's fitted line, within a pixel)
    d = np.hypot(v.x_px[:, None] - tx[None, :], v.y_px[:, None] - ty[None, :])
    near, j = d.min(axis=1), d.argmin(axis=1)
    assert v.x_px.size > 50 and np.median(near) < 0.3 and np.mean(near < 1.0) > 0.97
    # heights from the measured free surface, within its known offset of the true one
    assert abs(np.median(v.z_mm - tz[j])) < 0.5
    # in the flow frame: along the flow, with the rendered v_x at each bead's true place
    # (fluctuations 20 mm/s rms at the surface, averaged over a track's frames)
    layer = (tz[j] < -1.5) & (tz[j] > -local_thickness_mm(tx_mm[j], p) + 1.5)
    resid = v.vx_mm_per_s[layer] - local_velocity(tx_mm[j][layer], tz[j][layer], p)
    assert layer.sum() > 30 and abs(np.mean(resid)) < 4.0 and np.std(resid) < 15.0
    assert abs(np.mean(v.vz_mm_per_s[layer])) < 4.0
    fig = velocity_field_figure(run, v.frame)
    left, right = (next(c for c in ax.collections if isinstance(c, Quiver)) for ax in fig.axes[:2])
    assert np.allclose(left.U, v.vx_px) and np.allclose(left.V, v.vy_px)
    assert np.allclose(right.U, v.vx_mm_per_s) and np.allclose(right.XY[:, 1], v.z_mm)
    assert png_bytes(fig) > 2_000


def truth_at_windows(run, p: SliceRender) -> tuple[float, float]:
    """(gamma_dot, R) that the rendered field gives at the run's own track windows: the slope and the
    interface of a line fitted to v_x(x, z) of the render's local thickness at each window's place,
    over the run's layer fit range (the analysis fits one line to windows spread along the frame)."""
    from pipeline.slice.orient import Orientation, to_flow
    from pipeline.store.results import load_results

    s = load_results(run.path).slice
    w = s.windows
    ex, _ = flow_axes(p.theta_deg, p.flow_direction)
    x, _ = to_flow(w.x_px.to_numpy(float), w.y_px.to_numpy(float), Orientation(p.theta_deg, 0.0, p.flow_direction), PX)
    x = x - frame_origin_mm(p, PX) @ ex - frame_centre_x_mm(p, PX)  # the render's x, from the frame's centre
    z = w.z_mm.to_numpy(float)
    lo, hi = s.layer_fit_range_mm
    m = (z > lo) & (z < hi)
    slope, icpt = np.polyfit(z[m], local_velocity(x[m], z[m], p), 1)
    return float(slope), float((icpt - p.v_creep_mm_per_s) / slope)


def test_fig6_translates_the_profiles_and_shows_the_shear_rates_of_the_truth(runs):
    chosen = off_centre_slices(list(runs.values()))
    assert [r.label for r in chosen] == ["up", "down"]  # by place along the layer
    spec = next(s for s in paper_figure_specs(list(runs.values())) if s.name == "fig6_off_centre")
    fig = spec.draw()
    a, b = fig.axes[:2]
    for run, bars in zip(chosen, a.containers):
        line = bars.lines[0]
        p = run.results.slice.profile
        z = np.where(np.isfinite(p.z_mean_mm), p.z_mean_mm, p.z_mm)
        ok = np.isfinite(p.vx_mm_per_s.to_numpy(float))
        assert np.allclose(line.get_ydata(), z[ok] + run.results.slice.R_mm)  # interface at 0
    gd = b.containers[0].lines[0].get_ydata()
    assert np.allclose(gd, [r.results.slice.gamma_dot_per_s for r in chosen])
    # one line through windows spread along the frame: off the centre the chords of the frame at
    # different heights lie at different x, so the analysis measures the gradient and interface of
    # the rendered field sampled there (up to 12 % off 34 1/s here), not gamma_dot and R_mm
    for run, (place, slope, seed) in zip(chosen, (PLACES["up"], PLACES["down"])):
        p = SliceRender(**{**SLICE_RENDER, "seed": seed, "dR_dx": slope})
        gamma_dot, R = truth_at_windows(run, p)
        s = run.results.slice
        assert s.gamma_dot_per_s == pytest.approx(gamma_dot, rel=0.03)
        assert s.R_mm == pytest.approx(R, abs=0.5)
    assert chosen[0].results.slice.gamma_dot_per_s > 36 > 32 > chosen[1].results.slice.gamma_dot_per_s
    assert png_bytes(fig) > 2_000


def test_fig7_draws_the_stage_profile_on_its_burst(runs):
    run = runs["drum"]
    fp = frame_processing(run)
    it = run.results.interfaces
    H = it.H_mm.to_numpy(float)
    assert fp.burst == 1 and fp.lag_frames == int(it.attrs["lag_frames"]) and fp.burst_frames == 25
    # the binarised comparison shown is one of the burst's: every flag is flagged in the burst
    assert fp.flags.sum() > 500 and np.all(fp.burst_fraction[fp.flags > 0] > 0)
    # the burst's region edge lies one highlight reach (along the normal) below the flagged-region
    # H (the stage's H then moves to the velocity profile's zero)
    assert it.attrs["H_method"] == "velocity zero"
    H_flags = it.H_flags_mm.to_numpy(float)
    reach_mm = float(it.attrs["view0_highlight_radius_px"]) * 0.468
    ok = np.isfinite(H_flags) & np.isfinite(fp.H_burst_mm)
    slope = np.gradient(np.where(ok, H_flags, np.nan), fp.X_mm)
    shift = H_flags[ok] - fp.H_burst_mm[ok]
    assert ok.sum() > 100 and np.nanmedian(shift - reach_mm * np.sqrt(1 + slope[ok] ** 2)) == pytest.approx(0, abs=0.4)
    fig = processing_figure(run)
    line = next(ln for ln in fig.axes[3].lines if ln.get_label() == "H(X), the stage's")
    Xs = it.X_mm.to_numpy(float)
    inside = (Xs >= fp.X_mm.min()) & (Xs <= fp.X_mm.max())
    assert np.allclose(line.get_xdata(), Xs[inside]) and np.allclose(line.get_ydata(), H[inside], equal_nan=True)
    assert png_bytes(fig) > 2_000


def test_runs_whose_frames_are_gone_get_no_frame_figures_and_a_log_line(outputs, tmp_path, caplog):
    moved = {}
    for name in ("up", "drum"):
        moved[name] = tmp_path / f"{name}_moved.h5"
        shutil.copy(outputs[name], moved[name])
    with h5py.File(moved["up"], "a") as f:
        f.attrs["source"] = str(tmp_path / "gone" / "frames")
    with h5py.File(moved["drum"], "a") as f:
        f["interfaces"].attrs["view0_frames"] = str(tmp_path / "gone" / "frames")
    with caplog.at_level(logging.WARNING, logger="drumflow"):
        specs = paper_figure_specs(load_runs([moved["up"], moved["drum"]]))
    assert specs == []
    lines = [r.getMessage() for r in caplog.records]
    assert any(m.startswith("fig. 3: up_moved.h5") and "not there" in m for m in lines)
    assert any(m.startswith("fig. 7: drum_moved.h5") and "not there" in m for m in lines)
