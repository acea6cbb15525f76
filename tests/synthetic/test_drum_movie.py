"""The half-drum renderer: its model profiles against closed forms, its bead kinematics, its files."""
from __future__ import annotations

import math
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from synthetic.movie import RenderError
from pipeline.config.scene import load_scene, scene_views
from synthetic.drum_movie import RPM, DrumBeads, DrumRender, LayerFlow, bead_looks, bed_lattice, interface_height_fn, model_truth, render


def drum_doc(**render_kw) -> dict:
    """A drum scene document (the paper's camera) with a [render] table."""
    drum = render_kw.pop("drum", {})
    doc = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468},
           "beads": {"diameter_mm": 3.0},
           "drum": {"diameter_mm": 450.0, "gap_mm": 7.0, "omega_rpm": 3.0, **drum},
           "render": render_kw}
    return doc


def read_truth(path: Path) -> dict:
    with h5py.File(path, "r") as f:
        return {k: f["truth"][k][()] for k in f["truth"]}


def test_straight_chord_gives_the_semi_ellipse():
    """q = (|Omega|/2)(l^2 - s^2) and q = p R^2: R = sqrt(|Omega| (l^2 - s^2) / (2 p)) exactly."""
    r = DrumRender(theta_deg=30.0, r0_mm=12.0, p_per_s=14.0)
    t = model_truth(r, 3.0, 450.0)
    L, r0, omega = 225.0, 12.0, 3.0 * RPM
    half = math.sqrt(L ** 2 - r0 ** 2)
    s = half - t.x_mm
    assert np.allclose(t.R_mm, np.sqrt(omega * np.maximum(half ** 2 - s ** 2, 0) / (2 * 14.0)), rtol=0, atol=1e-6)
    assert np.allclose(t.theta_deg, 30.0, atol=1e-9)
    assert np.allclose(np.hypot(t.X_mm[[0, -1]], t.H_mm[[0, -1]]), L)  # P and Q on the wall
    assert t.X_mm[0] > 0 and t.X_mm[-1] < 0  # P on the right for omega > 0
    assert t.R_mm.max() == pytest.approx(half * math.sqrt(omega / (2 * 14.0)), rel=1e-6)


def test_scenario_b_thickness_follows_its_law():
    r = DrumRender(theta_deg=35.0, r0_mm=5.0, p_per_s=14.0, scenario="b")
    t = model_truth(r, 6.0, 450.0)
    q = 14.0 * t.R_mm ** 2 * math.sqrt(math.sin(math.radians(35.0)))
    assert np.allclose(q, t.q_mm2_per_s, rtol=1e-12, atol=1e-9)


def test_free_surface_lies_one_thickness_along_the_normal():
    r = DrumRender(theta_deg=30.0, r0_mm=0.0)
    t = model_truth(r, 3.0, 450.0)
    th = math.radians(30.0)
    mid = len(t.X_mm) // 2  # the chord's midpoint: the surface point above it is at X - R sin(theta)
    Xs, Zs = t.X_mm[mid] - t.R_mm[mid] * math.sin(th), t.H_mm[mid] + t.R_mm[mid] * math.cos(th)
    S_at = np.interp(Xs, t.X_mm[::-1], t.S_mm[::-1])
    assert S_at == pytest.approx(Zs, abs=0.02)


def test_mirrored_drum_puts_P_on_the_left():
    t = model_truth(DrumRender(), -3.0, 450.0)
    assert t.X_mm[0] < 0 < t.X_mm[-1]
    assert np.all(t.theta_deg > 0)


@pytest.mark.parametrize("scenario", ["a", "b"])
def test_free_surface_is_a_streamline(scenario):
    """v_h(R) = v_x(R) dR/dx: no bead crosses the free surface (curved interface, theta varies)."""
    t = model_truth(DrumRender(interface="curved", scenario=scenario), 6.0, 450.0)
    flow = LayerFlow(t.X_mm, t.H_mm, t.x_mm, t.R_mm, np.radians(t.theta_deg), 14.0, scenario, 6 * RPM)
    inner = slice(100, -100)
    x = t.x_mm[inner]
    vx, vh = flow.velocity(x, t.R_mm[inner])
    dR = np.gradient(t.R_mm, t.x_mm)[inner]
    scale = 6 * RPM * np.abs(flow.w).max()
    assert np.max(np.abs(vh - vx * dR)) < 2e-3 * scale


def test_beads_are_exchanged_not_created():
    """Bed and layer trade beads at the interface: the total is conserved exactly, and the layer's
    count and density stay those of a uniform packing (the kinematics are divergence-free)."""
    r = DrumRender()
    t = model_truth(r, 3.0, 450.0)
    flow = LayerFlow(t.X_mm, t.H_mm, t.x_mm, t.R_mm, np.radians(t.theta_deg), 14.0, "a", 3 * RPM)
    rng = np.random.default_rng(1)
    area = 3.0 * 3.0 * math.sqrt(3) / 2
    beads = DrumBeads(flow, interface_height_fn(t), 225.0, bed_lattice(225.0, 3.0, rng),
                      lambda n: bead_looks(n, r, rng), area, rng)
    total = beads.bX0.size + beads.lx.size
    n_layer = beads.lx.size
    for i in range(150):
        beads.advance(3 * RPM * (i + 1) * 0.004, 0.004, 4)
    assert beads.bX0.size + beads.lx.size == total
    assert beads.lx.size == pytest.approx(n_layer, rel=0.06)
    bX, bZ = beads.bed_at(3 * RPM * 150 * 0.004)
    assert np.all(bZ < interface_height_fn(t)(bX))  # no bed bead above the interface
    edges = np.linspace(0, flow.x_grid[-1], 5)
    along, _ = np.histogram(beads.lx, edges)
    expected = np.diff(np.interp(edges, flow.x_grid, flow.area_cdf)) / area
    assert np.all(np.abs(along / expected - 1) < 0.15)


def test_render_writes_frames_scene_and_truth(tmp_path):
    render(drum_doc(n_frames=3, width_px=160, height_px=120), tmp_path)
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert [p.name for p in frames] == ["frame_00000.png", "frame_00001.png", "frame_00002.png"]
    img = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    assert img.shape == (120, 160) and img.dtype == np.uint8
    scene = load_scene(tmp_path / "scene.toml")
    assert scene.scene.kind == "drum" and scene.frames_path == tmp_path / "frames"
    assert scene.drum.centre_px is not None and scene.closure.gamma_dot_per_s == 34.0
    with h5py.File(tmp_path / "truth.h5", "r") as f:
        g = f["truth"]
        for name in ("X_mm", "H_mm", "S_mm", "x_mm", "R_mm", "theta_deg"):
            assert g[name].attrs["units"] in ("mm", "deg")
            assert g[name].shape == g["X_mm"].shape
        assert g.attrs["p_per_s"] == 14.0 and g.attrs["omega_rpm"] == 3.0


def test_render_is_deterministic(tmp_path):
    for name, seed in (("a", 3), ("b", 3), ("c", 4)):
        render(drum_doc(n_frames=2, width_px=160, height_px=120, seed=seed), tmp_path / name)
    read = lambda n: cv2.imread(str(tmp_path / n / "frames" / "frame_00001.png"), 0)  # noqa: E731
    assert np.array_equal(read("a"), read("b"))
    assert not np.array_equal(read("a"), read("c"))


def test_bed_turns_rigidly_with_the_drum(tmp_path):
    """Frame 0 turned by Omega 2 dt about the axis matches frame 2 in the bed; not turned, or turned the
    other way, it does not."""
    render(drum_doc(n_frames=3, drum={"omega_rpm": 6.0}), tmp_path)
    scene = load_scene(tmp_path / "scene.toml")
    cx, cy = scene.drum.centre_px
    f0, f2 = (cv2.imread(str(tmp_path / "frames" / f"frame_0000{i}.png"), 0) for i in (0, 2))
    t = read_truth(tmp_path / "truth.h5")
    rows, cols = np.mgrid[0:f0.shape[0], 0:f0.shape[1]]
    X, Z = (cols - cx) * 0.468, (cy - rows) * 0.468
    order = np.argsort(t["X_mm"])
    below = Z < np.interp(X, t["X_mm"][order], t["H_mm"][order]) - 10
    bed = below & (np.hypot(X, Z) < 215) & (cols > 10) & (rows < f0.shape[0] - 10) & (np.hypot(X, Z) > 100)
    angle = math.degrees(6 * RPM * 2 / 250.0)

    def residual(a):
        M = cv2.getRotationMatrix2D((cx, cy), a, 1.0)
        w = cv2.warpAffine(f0, M, f0.shape[::-1], flags=cv2.INTER_CUBIC)
        return np.mean(np.abs(w.astype(float) - f2)[bed])

    assert residual(angle) < 0.3 * residual(0.0)
    assert residual(angle) < 0.3 * residual(-angle)


def test_both_halves_write_two_views(tmp_path):
    render(drum_doc(n_frames=2, width_px=160, height_px=120, half="both"), tmp_path)
    scene = load_scene(tmp_path / "scene.toml")
    views = scene_views(scene)
    assert [v.frames for v in views] == ["left/frames", "right/frames"]
    assert all(v.centre_px is not None for v in views)
    assert len(list((tmp_path / "left" / "frames").glob("*.png"))) == 2


def test_render_refuses_bad_input(tmp_path):
    doc = drum_doc(n_frames=2)
    del doc["drum"]["omega_rpm"]
    with pytest.raises(RenderError, match="omega_rpm"):
        render(doc, tmp_path / "a")
    with pytest.raises(RenderError, match="render.scenario"):
        render(drum_doc(scenario="c"), tmp_path / "b")
    render(drum_doc(n_frames=2, width_px=64, height_px=48), tmp_path / "c")
    with pytest.raises(RenderError, match="frames exist"):
        render(drum_doc(n_frames=2, width_px=64, height_px=48), tmp_path / "c")
    render(drum_doc(n_frames=2, width_px=64, height_px=48), tmp_path / "c", force=True)
