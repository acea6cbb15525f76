"""Tests of synthetic/independent.py: the independent slice and half-drum renderers against their truth."""
from __future__ import annotations

import math
from types import SimpleNamespace
import tomllib
from pathlib import Path

import cv2
import h5py
import numpy as np
import pandas as pd
import pytest

from synthetic.movie import RenderError
from synthetic import independent as ind

D, GAP = 3.0, 7.0
LAW = dict(gamma_dot_per_s=34.0, R_mm=12.0, lambda_creep_mm=7.6, v_creep_mm_per_s=3.0)
SMALL_SLICE = dict(width_px=170, height_px=110, n_frames=30, **LAW)
SMALL_DRUM = dict(diameter_mm=110.0, width_px=124, height_px=100, omega_rpm=3.0, p_per_s=13.0)


# ------------------------------------------------------------------------------------------ helpers


def read_truth(path: Path) -> tuple[pd.DataFrame, dict, h5py.File]:
    """The /beads/ table as a DataFrame, the root attrs, and the open file."""
    f = h5py.File(path, "r")
    beads = pd.DataFrame({k: f["beads"][k][:] for k in f["beads"]})
    return beads, dict(f.attrs), f


def frame_pairs(beads: pd.DataFrame) -> pd.DataFrame:
    """Rows of beads seen in two successive frames with the same id: start z and displacements."""
    b = beads.sort_values(["id", "frame"])
    g = b.groupby("id")
    out = b.assign(dframe=g["frame"].diff(), dx_mm=g["x_mm"].diff(), dz_mm=g["z_mm"].diff(),
                   dcol=g["x_px"].diff(), drow=g["y_px"].diff(), z0_mm=g["z_mm"].shift())
    return out[out["dframe"] == 1]


def view_area_per_layer(attrs: dict, edges: np.ndarray) -> np.ndarray:
    """Area (mm^2) of the frame in each z layer, counted from the flow coordinates of pixel centres."""
    th = math.radians(attrs["theta_deg"])
    w, h, px = int(attrs["width_px"]), int(attrs["height_px"]), attrs["pixel_size_mm"]
    rr, cc = np.mgrid[0:h, 0:w].astype(float)
    du = attrs["flow_direction"] * (cc - (w - 1) / 2) * px
    dv = (rr - (h - 1) / 2) * px
    z = attrs["centre_z_mm"] + math.sin(th) * du - math.cos(th) * dv
    return np.histogram(z.ravel(), bins=edges)[0] * px ** 2


def blob_centres(img: np.ndarray, threshold: float) -> np.ndarray:
    """Grey-level centres of mass (col, row) of blobs above threshold with area >= 8 px."""
    n, lab, stats, _ = cv2.connectedComponentsWithStats((img > threshold).astype(np.uint8), connectivity=8)
    rr, cc = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    w = np.where(lab > 0, img.astype(float) - threshold, 0.0)
    lab_flat = lab.ravel()
    mass = np.bincount(lab_flat, w.ravel(), n)
    cx = np.bincount(lab_flat, (w * cc).ravel(), n) / np.maximum(mass, 1e-12)
    cy = np.bincount(lab_flat, (w * rr).ravel(), n) / np.maximum(mass, 1e-12)
    keep = (np.arange(n) > 0) & (stats[:, cv2.CC_STAT_AREA] >= 8)
    return np.column_stack([cx[keep], cy[keep]])


@pytest.fixture(scope="module")
def slice_movie(tmp_path_factory) -> Path:
    return ind.render_independent_slice(tmp_path_factory.mktemp("slice") / "movie", seed=3, **SMALL_SLICE)


@pytest.fixture(scope="module")
def drum_movie(tmp_path_factory) -> Path:
    return ind.render_independent_drum(tmp_path_factory.mktemp("drum") / "movie", seed=2, n_frames=3,
                                       **SMALL_DRUM)


# -------------------------------------------------------------------------------------------- slice


def test_slice_writes_the_contract(slice_movie):
    frames = sorted((slice_movie / "frames").glob("frame_*.png"))
    assert [f.name for f in frames[:2]] == ["frame_00000.png", "frame_00001.png"] and len(frames) == 30
    img = cv2.imread(str(frames[0]), cv2.IMREAD_UNCHANGED)
    assert img.dtype == np.uint8 and img.shape == (110, 170)
    scene = tomllib.loads((slice_movie / "scene.toml").read_text())
    assert scene == {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
                     "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0}}
    beads, attrs, f = read_truth(slice_movie / "truth.h5")
    with f:
        for name in ("frame", "id", "x_px", "y_px", "visible"):
            assert "units" in f["beads"][name].attrs
        for key, value in {"theta_deg": 35.0, "flow_direction": 1, **LAW}.items():
            assert attrs[key] == value
        z, v = f["profile/z_mm"][:], f["profile/vx_mm_per_s"][:]
        assert f["profile/vx_mm_per_s"].attrs["units"] == "mm/s"
    np.testing.assert_allclose(v, ind.slice_velocity_mm_per_s(z, **LAW))
    assert set(np.unique(beads["visible"])) == {0, 1}
    inside = beads["x_px"].between(-0.5, 169.5) & beads["y_px"].between(-0.5, 109.5)
    assert inside.all()


def test_velocity_law_is_eq10_with_exponential_creep():
    z = np.array([0.0, -6.0, -12.0, -12.0 - 7.6, -12.0 - 2 * 7.6])
    v = ind.slice_velocity_mm_per_s(z, **LAW)
    np.testing.assert_allclose(v, [34 * 12 + 3, 34 * 6 + 3, 3.0, 3 / math.e, 3 / math.e ** 2])


def test_slice_is_deterministic_for_a_seed(tmp_path):
    kw = dict(width_px=64, height_px=48, n_frames=3, centre_z_mm=-10.0)
    a = ind.render_independent_slice(tmp_path / "a", seed=5, **kw)
    b = ind.render_independent_slice(tmp_path / "b", seed=5, **kw)
    c = ind.render_independent_slice(tmp_path / "c", seed=6, **kw)
    for k in range(3):
        name = f"frames/frame_{k:05d}.png"
        assert (a / name).read_bytes() == (b / name).read_bytes()
    assert (a / "frames/frame_00000.png").read_bytes() != (c / "frames/frame_00000.png").read_bytes()
    ta, tb = read_truth(a / "truth.h5")[0], read_truth(b / "truth.h5")[0]
    pd.testing.assert_frame_equal(ta, tb)


def test_bead_displacements_follow_the_velocity_law(slice_movie):
    beads, attrs, f = read_truth(slice_movie / "truth.h5")
    f.close()
    pairs = frame_pairs(beads)
    v = pairs["dx_mm"] * attrs["fps"]
    expected = ind.slice_velocity_mm_per_s(pairs["z0_mm"], **LAW)
    resid = v - expected
    # fluctuations are zero-mean: per 3 mm layer the mean residual stays within 4 standard errors
    bins = pd.cut(pairs["z0_mm"], np.arange(-45.0, 0.1, 3.0))
    stats = resid.groupby(bins, observed=True).agg(["mean", "std", "size"])
    stats = stats[stats["size"] > 30]
    assert len(stats) >= 8
    assert (np.abs(stats["mean"]) < 4 * stats["std"] / np.sqrt(stats["size"]) + 0.5).all()
    # a straight-line fit of v(z) inside the layer gives gamma_dot and R back
    layer = (pairs["z0_mm"] > -LAW["R_mm"] + 1) & (pairs["z0_mm"] < -1.5)
    slope, icept = np.polyfit(pairs["z0_mm"][layer], v[layer], 1)
    assert slope == pytest.approx(34.0, rel=0.02)
    assert (icept - 3.0) / slope == pytest.approx(12.0, abs=0.3)
    # the RMS fluctuation is the stated 0.1 gamma_dot d (frame-to-frame, OU velocity)
    assert np.std(resid[layer]) == pytest.approx(0.1 * 34 * 3, rel=0.3)


def test_pixel_positions_follow_the_flow_frame(slice_movie):
    beads, attrs, f = read_truth(slice_movie / "truth.h5")
    f.close()
    pairs = frame_pairs(beads)
    layer = pairs[pairs["z0_mm"] > -10]
    th = math.radians(35.0)
    # image displacement = (cos th, sin th) * dx / px + (sin th, -cos th) * dz / px for flow_direction +1
    px = attrs["pixel_size_mm"]
    np.testing.assert_allclose(layer["dcol"], (math.cos(th) * layer["dx_mm"] + math.sin(th) * layer["dz_mm"]) / px,
                               atol=1e-9)
    np.testing.assert_allclose(layer["drow"], (math.sin(th) * layer["dx_mm"] - math.cos(th) * layer["dz_mm"]) / px,
                               atol=1e-9)
    # the law moves beads along +x only: x displacements alone point down the slope at theta
    along = math.degrees(math.atan2((math.sin(th) * layer["dx_mm"]).sum(), (math.cos(th) * layer["dx_mm"]).sum()))
    assert along == pytest.approx(35.0) and (layer["dx_mm"] > 0).mean() > 0.95
    # the realised direction of the mean displacement (what the pipeline's orient sees) is stored;
    # in a movie this small the layer's breathing tilts it by up to a degree or two
    assert abs(attrs["theta_realised_deg"] - 35.0) < 2.5


@pytest.mark.parametrize("fd", [1, -1])
def test_slice_view_maps_flow_coordinates_to_pixels(fd):
    view = ind.SliceView(28.0, fd, 0.227, 60, 40, 10.0, -5.0)
    x, z = view.pixel_flow_coords()
    col, row = view.to_pixels(x, z)
    rr, cc = np.mgrid[0:40, 0:60]
    np.testing.assert_allclose(col, cc, atol=1e-9)
    np.testing.assert_allclose(row, rr, atol=1e-9)
    c0, r0 = view.to_pixels(10.0, -5.0)
    c1, r1 = view.to_pixels(11.0, -5.0)  # 1 mm downstream
    c2, r2 = view.to_pixels(10.0, -4.0)  # 1 mm out of the pile
    assert (c0, r0) == pytest.approx((29.5, 19.5))
    assert math.degrees(math.atan2(r1 - r0, fd * (c1 - c0))) == pytest.approx(28.0)  # downhill, towards fd
    assert r2 < r0 and np.sign(c2 - c0) == fd  # up, and perpendicular to the flow
    assert (c1 - c0) * (c2 - c0) + (r1 - r0) * (r2 - r0) == pytest.approx(0.0, abs=1e-9)


def test_leftward_flow_at_another_angle(tmp_path):
    out = ind.render_independent_slice(tmp_path / "m", seed=1, width_px=90, height_px=60, n_frames=6,
                                       theta_deg=24.0, flow_direction=-1, centre_z_mm=-8.0, **LAW)
    beads, attrs, f = read_truth(out / "truth.h5")
    f.close()
    assert attrs["flow_direction"] == -1 and attrs["theta_deg"] == 24.0
    layer = frame_pairs(beads).query("z0_mm > -8")
    assert layer["dcol"].mean() < 0 and layer["drow"].mean() > 0  # down and to the left
    th, px = math.radians(24.0), attrs["pixel_size_mm"]
    np.testing.assert_allclose(layer["dcol"], -(math.cos(th) * layer["dx_mm"] + math.sin(th) * layer["dz_mm"]) / px,
                               atol=1e-9)
    np.testing.assert_allclose(layer["drow"], (math.sin(th) * layer["dx_mm"] - math.cos(th) * layer["dz_mm"]) / px,
                               atol=1e-9)


def test_volume_fractions_and_free_surface(slice_movie):
    beads, attrs, f = read_truth(slice_movie / "truth.h5")
    with f:
        rho_file = f["density/rho"][:]
        z_file = f["density/z_mm"][:]
    assert beads["z_mm"].max() <= -D / 2 + 1e-9  # centres stop d/2 below z = 0
    # the centre density falls to half its layer mean at z = -d/2 (the pipeline's z = 0 convention)
    assert attrs["z_half_density_mm"] == pytest.approx(-D / 2, abs=0.15)
    assert attrs["z_half_density_visible_mm"] == pytest.approx(-D / 2, abs=0.15)
    edges = np.arange(-36.0, 0.1, D)
    area = view_area_per_layer(attrs, edges)
    n_all = np.histogram(beads["z_mm"], bins=edges)[0]
    n_vis = np.histogram(beads["z_mm"][beads["visible"] == 1], bins=edges)[0]
    rho = n_all * math.pi * D ** 3 / 6 / (attrs["n_frames"] * area * GAP)
    rho_view = n_vis * math.pi * D ** 3 / 6 / (attrs["n_frames"] * area * GAP)
    centres = 0.5 * (edges[1:] + edges[:-1])
    layer = (centres > -LAW["R_mm"] + D) & (centres < -D)
    bed = (centres < -LAW["R_mm"] - 2 * D) & (area > 0.3 * area.max())  # the bed hardly moves: few samples
    assert np.all((rho[layer] > 0.3) & (rho[layer] < 0.42))
    assert np.all((rho[bed] > 0.45) & (rho[bed] < 0.65))
    assert n_all[bed].sum() * math.pi * D ** 3 / 6 / (attrs["n_frames"] * area[bed].sum() * GAP) == \
        pytest.approx(0.55, abs=0.03)
    # half of the top layer [-d, 0] is empty: the centre density steps to zero at -d/2
    assert rho[-1] == pytest.approx(0.5 * rho[layer].mean(), rel=0.3)
    # the porthole ratio in the dense bed is near the paper's 1.61, lower in the dilute layer
    k_bed = n_all[bed].sum() / n_vis[bed].sum()
    k_layer = n_all[layer].sum() / n_vis[layer].sum()
    assert 1.4 < k_bed < 1.8 and 1.0 < k_layer < k_bed
    # truth.h5 /density/ uses the same definition
    common = np.isin(np.round(z_file, 6), np.round(centres, 6))
    np.testing.assert_allclose(rho_file[common], rho[np.isin(np.round(centres, 6), np.round(z_file, 6))],
                               rtol=1e-6)


def test_beads_do_not_overlap_badly(slice_movie):
    from scipy.spatial import cKDTree

    beads, _, f = read_truth(slice_movie / "truth.h5")
    f.close()
    nearest = []
    for _, fr in beads.groupby("frame"):
        pts = fr[["x_mm", "depth_mm", "z_mm"]].to_numpy()
        dist, _ = cKDTree(pts).query(pts, k=2)
        nearest.append(dist[:, 1])
    nearest = np.concatenate(nearest)
    assert nearest.min() > 0.8 * D
    assert np.percentile(nearest, 1) > 0.85 * D
    assert beads["depth_mm"].between(D / 2, GAP - D / 2).all()


def test_packing_is_disordered_not_rows(slice_movie):
    beads, _, f = read_truth(slice_movie / "truth.h5")
    f.close()
    bed = beads[(beads["frame"] == 0) & (beads["z_mm"] < -18)]
    # rows would pile the heights into a few values; a disordered bed spreads them evenly
    frac = np.mod(bed["z_mm"].to_numpy(), D) / D
    hist = np.histogram(frac, bins=6, range=(0, 1))[0]
    assert hist.min() > 0.5 * hist.mean()
    assert np.histogram(bed["depth_mm"], bins=4)[0].min() > 0.1 * len(bed)


def test_highlights_are_where_the_truth_says(slice_movie):
    beads, attrs, f = read_truth(slice_movie / "truth.h5")
    f.close()
    matched_vis, n_vis, matched_blobs, exact_blobs, n_blobs = 0, 0, 0, 0, 0
    for k in (0, 15, 29):
        img = cv2.imread(str(slice_movie / f"frames/frame_{k:05d}.png"), cv2.IMREAD_UNCHANGED)
        blobs = blob_centres(img, threshold=60)
        fr = beads[beads["frame"] == k]
        clean = (fr["visible"] == 1) & (fr["highlight_fraction"] > 0.99)
        vis = fr[clean & fr["x_px"].between(4, 165) & fr["y_px"].between(4, 105)]
        truth_all = fr[["x_px", "y_px"]].to_numpy()
        d_vis = np.hypot(*(vis[["x_px", "y_px"]].to_numpy()[:, None, :] - blobs[None, :, :]).transpose(2, 0, 1))
        matched_vis += int((d_vis.min(axis=1) < 0.5).sum())
        n_vis += len(vis)
        inner = blobs[(blobs[:, 0] > 4) & (blobs[:, 0] < 165) & (blobs[:, 1] > 4) & (blobs[:, 1] < 105)]
        d_blob = np.hypot(*(inner[:, None, :] - truth_all[None, :, :]).transpose(2, 0, 1)).min(axis=1)
        matched_blobs += int((d_blob < 1.5).sum())
        exact_blobs += int((d_blob < 0.5).sum())
        n_blobs += len(inner)
    assert matched_vis / n_vis > 0.98  # a visible bead with an unclipped highlight shows it on its centre
    # every highlight belongs to a bead; the off-centre ones are crescents of half-hidden beads
    assert matched_blobs / n_blobs > 0.99 and exact_blobs / n_blobs > 0.8


def test_a_drawn_highlight_is_centred_on_the_truth():
    look, cam = ind.BeadLook(), ind.CameraModel()
    rng = np.random.default_rng(0)
    px = 0.227
    yy, xx = np.mgrid[0:31, 0:31]
    areas = []
    for depth in (D / 2, GAP / 2, GAP - D / 2):
        for _ in range(10):
            c, r = 15 + rng.random(), 15 + rng.random()
            hl, amp, body = ind._bead_shading(look, np.array([depth]), np.array([1.0]), D, GAP, px)
            img = ind._render_scene((31, 31), 0.0, [(np.array([c]), np.array([r]), np.array([0]), hl, amp, body)],
                                    look, cam, D / 2 / px, look.edge * D / px)
            assert (img * xx).sum() / img.sum() == pytest.approx(c, abs=0.005)
            assert (img * yy).sum() / img.sum() == pytest.approx(r, abs=0.005)
            areas.append((img > body[0] + amp[0] / 2).sum())
        assert img.max() < amp[0] + body[0] + 1e-3 and img[0, 0] == 0.0
    assert 15 < np.mean(areas) < 30  # the paper's 23 +- 3 px per bead image


def test_visibility_is_the_porthole_rule():
    col = np.array([10.0, 10.0 + 6.0, 10.0 + 7.0, 40.0, 10.0 + 6.6 + 2.5])
    row = np.array([10.0, 10.0, 10.0, 10.0, 10.0])
    depth = np.array([1.5, 5.0, 5.0, 5.0, 5.0])
    disc, hl = 6.6, np.full(5, 2.5)  # d/2 and the highlight radius in pixels
    # the front bead hides a centre 6 px away, not one 7 px away; a lone bead at the back is seen
    visible, frac = ind._occlusion(col, row, depth, disc, hl, ind._DISC_POINTS)
    assert visible.tolist() == [True, False, True, True, True]
    assert frac[0] == frac[3] == frac[4] == 1.0  # nothing in front / the disc edge just touches
    # 7 px away, the front disc (radius 6.6) covers a lens of the 2.5 px highlight
    d, r, R = 7.0, 2.5, 6.6
    lens = (r * r * math.acos((d * d + r * r - R * R) / (2 * d * r))
            + R * R * math.acos((d * d + R * R - r * r) / (2 * d * R))
            - 0.5 * math.sqrt((-d + r + R) * (d + r - R) * (d - r + R) * (d + r + R)))
    assert 1 - frac[2] == pytest.approx(lens / (math.pi * r * r), abs=0.03)


def test_bad_slice_arguments_are_input_errors(tmp_path):
    with pytest.raises(RenderError, match="flow_direction"):
        ind.render_independent_slice(tmp_path / "x", flow_direction=0)
    with pytest.raises(RenderError, match="theta_deg"):
        ind.render_independent_slice(tmp_path / "x", theta_deg=95.0)
    out = ind.render_independent_slice(tmp_path / "y", width_px=40, height_px=30, n_frames=2, centre_z_mm=-8.0)
    with pytest.raises(RenderError, match="already holds"):
        ind.render_independent_slice(out, width_px=40, height_px=30, n_frames=2, centre_z_mm=-8.0)
    ind.render_independent_slice(out, width_px=40, height_px=30, n_frames=2, centre_z_mm=-8.0, force=True)
    assert len(list((out / "frames").glob("*.png"))) == 2


# --------------------------------------------------------------------------------------------- drum


def geometry(**kw) -> ind.DrumChord:
    base = dict(diameter_mm=450.0, bead_diameter_mm=3.0, omega_rpm=3.0, p_per_s=13.0, scenario="a",
                theta_deg=35.0, r0_mm=10.0)
    return ind.drum_chord_geometry(**{**base, **kw})


def assert_returns_after(g, X, Z, period: float, *, atol_once: float, atol_steps: float, steps: int = 500):
    """A centre at (X[0], Z[0]) on a closed circulation is back after one period, taken in one
    step (within atol_once mm) and in ``steps`` steps (within atol_steps mm)."""
    X2, Z2 = ind.advance_drum_beads(g, X, Z, period)
    np.testing.assert_allclose([X2[0], Z2[0]], [X[0], Z[0]], atol=atol_once)
    Xs, Zs = X, Z
    for _ in range(steps):
        Xs, Zs = ind.advance_drum_beads(g, Xs, Zs, period / steps)
    np.testing.assert_allclose([Xs[0], Zs[0]], [X[0], Z[0]], atol=atol_steps)


def test_drum_beads_move_exactly_with_the_bed_and_the_layer():
    g = geometry()
    om = 3 * 2 * math.pi / 60
    # bed: a rigid counter-clockwise rotation at |Omega| (the right side rises)
    X, Z = np.array([50.0, -100.0, 0.0]), np.array([-150.0, -120.0, -200.0])
    X1, Z1 = ind.advance_drum_beads(g, X, Z, 0.01)
    np.testing.assert_allclose(np.hypot(X1, Z1), np.hypot(X, Z), rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(Z1, X1) - np.arctan2(Z, X), om * 0.01, rtol=1e-9)
    assert X1[2] > X[2]  # the bottom moves to the right
    # layer: downhill along the chord at 2 p zeta, into/out of the bed at |Omega| s
    s, zeta = np.array([0.0, 100.0, -100.0]), np.array([10.0, 5.0, 5.0])
    X, Z = g.to_xz(s, zeta)
    h = 1e-6
    s1, zeta1 = g.to_chord(*ind.advance_drum_beads(g, X, Z, h))
    np.testing.assert_allclose((s1 - s) / h, -2 * 13.0 * zeta, rtol=1e-5)
    np.testing.assert_allclose((zeta1 - zeta) / h, om * s, atol=1e-3)
    # a closed circulation: bed arc below the chord then half an ellipse in the layer
    r = 200.0
    s_in = math.sqrt(r * r - g.r0_mm ** 2)
    Xi, Zi = g.to_xz(np.array([s_in]), np.array([0.0]))
    Xo, Zo = g.to_xz(np.array([-s_in]), np.array([0.0]))
    arc = (math.atan2(Zi[0], Xi[0]) - math.atan2(Zo[0], Xo[0])) % (2 * math.pi)
    period = arc / om + math.pi / math.sqrt(2 * 13.0 * om)
    assert_returns_after(g, Xi, Zi, period, atol_once=1e-9, atol_steps=1e-8)


def test_drum_motion_preserves_area():
    # the flow is divergence-free: a small triangle of centres keeps its area through bed and layer
    g = geometry()
    X, Z = g.to_xz(np.array([150.0, 150.3, 150.0]), np.array([-0.5, -0.5, -0.2]))
    def area(x, z):
        return 0.5 * abs((x[1] - x[0]) * (z[2] - z[0]) - (x[2] - x[0]) * (z[1] - z[0]))
    a0 = area(X, Z)
    for dt in (0.5, 1.0, 2.0, 4.0):
        X1, Z1 = ind.advance_drum_beads(g, X, Z, dt)
        assert area(X1, Z1) == pytest.approx(a0, rel=0.05)


def test_drum_truth_is_consistent_with_eq6_and_appendix_c():
    g = geometry(r0_mm=12.0)
    X = np.linspace(-230, 230, 921)
    t = ind.drum_truth_profiles(g, X, 3.0)
    ok = np.isfinite(t["R_mm"])
    om = 3 * 2 * math.pi / 60
    # mass balance of a straight chord: q = p R^2 = (|Omega|/2)(l^2 - s^2)
    np.testing.assert_allclose(13.0 * t["R_mm"][ok] ** 2, t["q_mm2_per_s"][ok], rtol=1e-9)
    assert float(g.R_mm(0.0)) == pytest.approx(g.l_mm * math.sqrt(om / 26.0))
    np.testing.assert_allclose(t["x_mm"][ok], g.l_mm - t["s_mm"][ok])
    # H is the chord at distance r0 below the axis
    th = math.radians(35.0)
    np.testing.assert_allclose(-X[ok] * math.sin(th) + t["H_mm"][ok] * math.cos(th), -12.0, atol=1e-9)
    # appendix C: from (X, H(X)) find the surface point along the normal; its distance is R
    okS = np.isfinite(t["S_mm"])
    inner = ok & (np.abs(t["s_mm"]) < 0.9 * g.l_mm)
    from scipy.optimize import brentq

    def surface(xs: float) -> float:
        return float(np.interp(xs, X[okS], t["S_mm"][okS]))

    for i in np.flatnonzero(inner)[::40]:
        def miss(xs: float) -> float:
            return (X[i] - xs) * math.cos(th) + (t["H_mm"][i] - surface(xs)) * math.sin(th)
        xs = brentq(miss, X[i] - 60, X[i] + 1e-6)
        dist = math.hypot(X[i] - xs, t["H_mm"][i] - surface(xs))
        assert dist == pytest.approx(t["R_mm"][i], rel=2e-3)
    # S_top lies d/2 above S along the normal: vertically (d/2) / cos(theta) in the straight middle
    mid = inner & np.isfinite(t["S_top_mm"]) & (np.abs(t["s_mm"]) < 0.3 * g.l_mm)
    np.testing.assert_allclose((t["S_top_mm"] - t["S_mm"])[mid], 1.5 / math.cos(th), rtol=0.05)
    # scenario (b) thins the layer by sin(theta)^(1/4)
    gb = geometry(r0_mm=12.0, scenario="b")
    assert float(gb.R_mm(0.0)) == pytest.approx(float(g.R_mm(0.0)) / math.sin(th) ** 0.25)


def test_default_r0_fills_half_the_drum():
    g = ind.drum_chord_geometry(diameter_mm=450.0, bead_diameter_mm=3.0, omega_rpm=3.0, p_per_s=13.0,
                                scenario="a", theta_deg=35.0, r0_mm=None)
    L = 225.0
    seg = L ** 2 * math.acos(g.r0_mm / L) - g.r0_mm * math.sqrt(L ** 2 - g.r0_mm ** 2)
    layer = 0.5 * math.pi * g.l_mm * float(g.R_mm(0.0))
    assert (seg + layer) / (math.pi * L ** 2) == pytest.approx(0.5, abs=1e-6)
    assert 0 < g.r0_mm < 30


def test_drum_movie_contract_and_motion(drum_movie):
    scene = tomllib.loads((drum_movie / "scene.toml").read_text())
    assert scene["scene"] == {"kind": "drum", "frames": "frames", "fps": 250.0, "pixel_size_mm": 0.468}
    assert scene["drum"]["diameter_mm"] == 110.0 and scene["drum"]["gap_mm"] == 7.0
    assert scene["drum"]["omega_rpm"] == 3.0
    col_c, row_c = scene["drum"]["centre_px"]
    with h5py.File(drum_movie / "truth.h5", "r") as f:
        t = {k: f["truth"][k][:] for k in f["truth"]}
        units = {k: f["truth"][k].attrs["units"] for k in f["truth"]}
        attrs = dict(f.attrs)
    assert units["X_mm"] == units["H_mm"] == units["S_mm"] == units["R_mm"] == "mm"
    assert units["theta_deg"] == "deg"
    assert attrs["scenario"] == "a" and attrs["half"] == "left" and attrs["p_per_s"] == 13.0
    frames = [cv2.imread(str(drum_movie / f"frames/frame_{k:05d}.png"), cv2.IMREAD_UNCHANGED).astype(float)
              for k in range(3)]
    h, w = frames[0].shape
    assert (h, w) == (100, 124)
    rr, cc = np.mgrid[0:h, 0:w].astype(float)
    X = (cc - col_c) * 0.468
    Z = (row_c - rr) * 0.468
    r = np.hypot(X, Z)
    # dark outside the drum, beads below the interface
    H = np.interp(X, t["X_mm"], t["H_mm"], left=np.nan, right=np.nan)
    S = np.interp(X, t["X_mm"], t["S_mm"], left=np.nan, right=np.nan)
    outside = r > 57.0
    bed = (Z < H - 6) & (r < 50)
    assert frames[0][outside].mean() < 10 < frames[0][bed].mean()
    # frame differences: the layer streams, the bed turns slowly
    diff = np.abs(frames[1] - frames[0])
    layer = (Z > H + 1) & (Z < S - 1) & (r < 50)
    deep = (Z < H - 15) & (r < 30)
    assert layer.sum() > 50 and deep.sum() > 50
    assert diff[layer].mean() > 3 * diff[deep].mean()


def test_drum_is_deterministic_and_mirrors_for_negative_omega(tmp_path, drum_movie):
    again = ind.render_independent_drum(tmp_path / "again", seed=2, n_frames=3, **SMALL_DRUM)
    assert (again / "frames/frame_00002.png").read_bytes() == (drum_movie / "frames/frame_00002.png").read_bytes()
    mirror = ind.render_independent_drum(tmp_path / "mirror", seed=2, n_frames=3,
                                         **{**SMALL_DRUM, "omega_rpm": -3.0}, half="right")
    with h5py.File(drum_movie / "truth.h5", "r") as f, h5py.File(mirror / "truth.h5", "r") as m:
        np.testing.assert_allclose(m["truth/X_mm"][:], -f["truth/X_mm"][:][::-1], atol=1e-9)
        np.testing.assert_allclose(m["truth/H_mm"][:], f["truth/H_mm"][:][::-1], equal_nan=True)
        np.testing.assert_allclose(m["truth/theta_deg"][:], -f["truth/theta_deg"][:][::-1], equal_nan=True)
        col, row = f.attrs["centre_px"]
        mcol, mrow = m.attrs["centre_px"]
    assert (mcol, mrow) == pytest.approx((123 - col, row))
    a = cv2.imread(str(drum_movie / "frames/frame_00001.png"), cv2.IMREAD_UNCHANGED).astype(float)
    b = cv2.imread(str(mirror / "frames/frame_00001.png"), cv2.IMREAD_UNCHANGED).astype(float)
    assert np.corrcoef(a.ravel(), b[:, ::-1].ravel())[0, 1] > 0.9  # same beads, lighting and noise aside


def test_bad_drum_arguments_are_input_errors(tmp_path):
    with pytest.raises(RenderError, match="omega_rpm"):
        ind.render_independent_drum(tmp_path / "x", omega_rpm=0.0)
    with pytest.raises(RenderError, match="scenario"):
        ind.render_independent_drum(tmp_path / "x", scenario="c")
    with pytest.raises(RenderError, match="half"):
        ind.render_independent_drum(tmp_path / "x", half="top")


# ---------------------------------------------------------------------------- drum: curved interface


def arc_geometry(**kw) -> ind.DrumArc:
    base = dict(diameter_mm=450.0, bead_diameter_mm=3.0, omega_rpm=6.0, p_per_s=13.0, scenario="b",
                theta_deg=35.0, arc_radius_mm=600.0, r0_mm=None)
    return ind.drum_arc_geometry(**{**base, **kw})


def arc_streamline_zeta(g: ind.DrumArc, phi: np.ndarray, phi_rho: float) -> np.ndarray:
    """Height above the arc on the layer streamline fed by the bed circle that meets it at +-phi_rho."""
    q = g.omega_per_s * g.arc_radius_mm * g.c_mm * (np.cos(phi) - math.cos(phi_rho))
    return np.sqrt(np.maximum(q, 0.0) / g.p_eff_per_s(phi))


def arc_layer_time(g: ind.DrumArc, phi_rho: float) -> float:
    """Time down a layer streamline, int (Ra - zeta) / (2 p_eff zeta) dphi, by QUADPACK's
    algebraic-weight rule (the 1/sqrt ends as the weight): independent of the renderer's quadrature."""
    from scipy.integrate import quad

    def smooth(phi: float) -> float:  # the integrand times sqrt(phi_rho^2 - phi^2), finite at the ends
        zeta = float(arc_streamline_zeta(g, np.array(phi), phi_rho))
        pe = float(g.p_eff_per_s(np.array(phi)))
        u, v = 0.5 * (phi_rho + phi), 0.5 * (phi_rho - phi)
        # (cos phi - cos phi_rho) / (phi_rho^2 - phi^2) = sinc(u) sinc(v) / 2
        ratio = 0.5 * np.sinc(u / math.pi) * np.sinc(v / math.pi)
        w_over_zeta = math.sqrt(pe / (g.omega_per_s * g.arc_radius_mm * g.c_mm * ratio))
        return (g.arc_radius_mm - zeta) / (2 * pe) * w_over_zeta

    val, _ = quad(smooth, -phi_rho, phi_rho, weight="alg", wvar=(-0.5, -0.5), epsabs=0, epsrel=1e-12, limit=200)
    return val


def test_arc_beads_move_with_the_bed_and_the_layer():
    g = arc_geometry()
    om = 6 * 2 * math.pi / 60
    Ra, (Cx, Cz) = g.arc_radius_mm, g.centre_mm
    psi_m = math.radians(35.0) - math.pi / 2
    # bed: a rigid counter-clockwise rotation at |Omega|
    X, Z = np.array([50.0, -100.0, 0.0]), np.array([-150.0, -120.0, -200.0])
    X1, Z1 = ind.advance_drum_beads(g, X, Z, 0.01)
    np.testing.assert_allclose(np.hypot(X1, Z1), np.hypot(X, Z), rtol=1e-12)
    np.testing.assert_allclose(np.arctan2(Z1, X1) - np.arctan2(Z, X), om * 0.01, rtol=1e-9)
    # layer: u_psi = -2 p_eff zeta (downhill), u_r from continuity, p_eff varying (scenario b)
    s = np.array([0.0, 120.0, -120.0, -180.0])
    zeta = 0.5 * g.R_mm(s)
    X, Z = g.to_xz(s, zeta)
    h = 1e-6
    X1, Z1 = ind.advance_drum_beads(g, X, Z, h)
    psi = psi_m + s / Ra
    r = Ra - zeta
    er, ep = np.array([np.cos(psi), np.sin(psi)]), np.array([-np.sin(psi), np.cos(psi)])
    vel = np.array([X1 - X, Z1 - Z]) / h
    theta = math.radians(35.0) + s / Ra
    dp_dpsi = 13.0 * np.cos(theta) / (2 * np.sqrt(np.sin(theta)))
    u_psi = -2 * g.p_eff_per_s(s / Ra) * zeta
    u_r = (om * Ra * (Cx * np.sin(psi) - Cz * np.cos(psi)) - dp_dpsi * zeta ** 2) / r
    np.testing.assert_allclose((vel * ep).sum(axis=0), u_psi, rtol=1e-5)
    np.testing.assert_allclose((vel * er).sum(axis=0), u_r, atol=1e-2)
    # a closed circulation: bed circle rho, entered at +phi_rho, left at -phi_rho
    rho = 150.0
    phi_rho = 2 * math.asin(math.sqrt((rho ** 2 - g.r0_mm ** 2) / (4 * Ra * g.c_mm)))
    Xi, Zi = g.to_xz(np.array([Ra * phi_rho]), np.array([0.0]))
    Xo, Zo = g.to_xz(np.array([-Ra * phi_rho]), np.array([0.0]))
    assert math.hypot(Xi[0], Zi[0]) == pytest.approx(rho, rel=1e-12)
    t_layer = arc_layer_time(g, phi_rho)
    Xe, Ze = ind.advance_drum_beads(g, Xi, Zi, t_layer)
    np.testing.assert_allclose([Xe[0], Ze[0]], [Xo[0], Zo[0]], atol=1e-8)
    arc = (math.atan2(Zi[0], Xi[0]) - math.atan2(Zo[0], Xo[0])) % (2 * math.pi)
    period = arc / om + t_layer
    assert_returns_after(g, Xi, Zi, period, atol_once=1e-8, atol_steps=1e-8)
    # the free surface is a streamline: a bead on it stays on it
    Xf, Zf = g.to_xz(np.array([100.0]), g.R_mm(np.array([100.0])))
    for dt in (0.1, 0.3):  # the surface bead reaches the lower end after ~0.5 s
        sf, zf = g.to_layer(*ind.advance_drum_beads(g, Xf, Zf, dt))
        assert zf[0] == pytest.approx(float(g.R_mm(sf)[0]), abs=1e-9)


@pytest.mark.parametrize("scenario", ["a", "b"])
def test_arc_motion_preserves_area_and_beads(scenario):
    g = arc_geometry(scenario=scenario)
    # the flow map's Jacobian determinant is 1 (divergence-free), through bed, layer and exchanges
    s0 = np.array([50.0, -100.0, 180.0, 0.0])
    zeta0 = np.array([0.5, 0.9, 0.3, -0.4]) * np.nan_to_num(g.R_mm(s0))
    zeta0[3] = -60.0  # deep in the bed
    X0, Z0 = g.to_xz(s0, zeta0)
    e = 1e-4
    for dt in (0.3, 2.0):
        Xp, Zp = ind.advance_drum_beads(g, np.r_[X0 + e, X0 - e, X0, X0], np.r_[Z0, Z0, Z0 + e, Z0 - e], dt)
        n = len(X0)
        dXdx, dZdx = (Xp[:n] - Xp[n:2 * n]) / (2 * e), (Zp[:n] - Zp[n:2 * n]) / (2 * e)
        dXdz, dZdz = (Xp[2 * n:3 * n] - Xp[3 * n:]) / (2 * e), (Zp[2 * n:3 * n] - Zp[3 * n:]) / (2 * e)
        np.testing.assert_allclose(dXdx * dZdz - dXdz * dZdx, 1.0, atol=1e-6)
    # no bead is created or lost: a uniform cloud stays in the domain, and as many in the layer
    rng = np.random.default_rng(4)
    pts = rng.uniform(-225, 225, (40000, 2))
    pts = pts[ind._in_drum_domain(g, pts[:, 0], pts[:, 1])]
    X1, Z1 = ind.advance_drum_beads(g, pts[:, 0], pts[:, 1], 1.3)
    assert ind._in_drum_domain(g, X1, Z1).all()
    frac = g.layer_area_mm2() / g.domain_area_mm2()
    sigma = math.sqrt(frac * (1 - frac) / len(pts))
    for X, Z in ((pts[:, 0], pts[:, 1]), (X1, Z1)):
        assert (g.to_layer(X, Z)[1] > 0).mean() == pytest.approx(frac, abs=4 * sigma)
    # and beads cross between bed and layer both ways
    before, after = g.to_layer(pts[:, 0], pts[:, 1])[1] > 0, g.to_layer(X1, Z1)[1] > 0
    assert (before & ~after).sum() > 100 and (~before & after).sum() > 100


@pytest.mark.parametrize("scenario", ["a", "b"])
def test_arc_truth_is_consistent_with_eq6_and_appendix_c(scenario):
    g = arc_geometry(scenario=scenario)
    X = np.linspace(-230, 230, 9201)
    t = ind.drum_truth_profiles(g, X, 3.0)
    ok = np.isfinite(t["R_mm"])
    om = 6 * 2 * math.pi / 60
    Lc = 223.5
    # eq. 6 integrated: q = (|Omega|/2)(L_c^2 - X^2 - H^2) = p_eff(theta) R^2, q = 0 at both ends
    np.testing.assert_allclose(t["q_mm2_per_s"][ok], 0.5 * om * (Lc ** 2 - X[ok] ** 2 - t["H_mm"][ok] ** 2), rtol=1e-12)
    p_eff = 13.0 * (np.sqrt(np.sin(np.radians(t["theta_deg"][ok]))) if scenario == "b" else 1.0)
    np.testing.assert_allclose(p_eff * t["R_mm"][ok] ** 2, t["q_mm2_per_s"][ok], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(t["p_eff_per_s"][ok], p_eff, rtol=1e-12)
    ends = np.hypot(X[ok][[0, -1]], t["H_mm"][ok][[0, -1]])
    assert np.all(ends < Lc + 1e-9) and np.all(ends > Lc - 0.5)
    # theta = atan(dH/dX), steeper towards P (right), varying by ~44 deg; x = arc length from P
    dH = np.gradient(t["H_mm"][ok], X[ok])
    inner = slice(2, -2)
    np.testing.assert_allclose(np.degrees(np.arctan(dH))[inner], t["theta_deg"][ok][inner], atol=1e-3)
    assert np.all(np.diff(t["theta_deg"][ok]) > 0)
    assert 40 < t["theta_deg"][ok].max() - t["theta_deg"][ok].min() < 45
    arclen = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(X[ok]), np.diff(t["H_mm"][ok])))])
    np.testing.assert_allclose(t["x_mm"][ok][-1] + arclen[-1] - arclen, t["x_mm"][ok], atol=1e-3)
    assert 0 <= t["x_mm"][ok][-1] < 0.1
    # appendix C: from (X, H) along the normal (-sin th, cos th) to the surface S; the distance is R
    from scipy.optimize import brentq

    okS = np.isfinite(t["S_mm"])
    sel = np.flatnonzero(ok & (np.abs(t["s_mm"]) < 0.9 * g.l_mm))[::300]
    assert len(sel) > 8
    for i in sel:
        th = math.radians(t["theta_deg"][i])

        def miss(d: float) -> float:
            return float(np.interp(X[i] - d * math.sin(th), X[okS], t["S_mm"][okS])) - (t["H_mm"][i] + d * math.cos(th))
        assert brentq(miss, 0.0, 80.0) == pytest.approx(t["R_mm"][i], rel=2e-3)


def test_arc_fills_half_the_drum_and_tends_to_the_chord():
    g = arc_geometry(omega_rpm=3.0, scenario="a")
    # the disc below the arc, counted on a grid, and the layer: half the drum
    L, n = 225.0, 2000
    c = (np.arange(n) + 0.5) / n * 2 * L - L
    XX, ZZ = np.meshgrid(c, c)
    inside = np.hypot(XX, ZZ) < L
    below = inside & (g.to_layer(XX, ZZ)[1] < 0)
    cell = (2 * L / n) ** 2
    assert below.sum() * cell == pytest.approx(g.bed_area_mm2(L), rel=2e-4)
    assert (g.bed_area_mm2(L) + g.layer_area_mm2()) / (math.pi * L ** 2) == pytest.approx(0.5, abs=1e-9)
    in_layer = inside & (g.to_layer(XX, ZZ)[1] > 0) & ind._in_drum_domain(g, XX, ZZ)
    assert in_layer.sum() * cell == pytest.approx(g.layer_area_mm2(), rel=3e-3)
    # a nearly flat arc is the chord
    chord = geometry(r0_mm=None)
    flat = arc_geometry(omega_rpm=3.0, scenario="a", arc_radius_mm=1e7)
    assert flat.r0_mm == pytest.approx(chord.r0_mm, abs=2e-3)
    assert flat.l_mm == pytest.approx(chord.l_mm, rel=1e-5)
    s = np.linspace(-200, 200, 9)
    np.testing.assert_allclose(flat.R_mm(s), chord.R_mm(s), rtol=1e-4)


@pytest.fixture(scope="module")
def arc_movie(tmp_path_factory) -> Path:
    return ind.render_independent_drum(tmp_path_factory.mktemp("arc") / "movie", seed=5, n_frames=3,
                                       interface="arc", arc_radius_mm=150.0, scenario="b", **SMALL_DRUM)


def test_arc_movie_contract_and_motion(arc_movie):
    scene = tomllib.loads((arc_movie / "scene.toml").read_text())
    col_c, row_c = scene["drum"]["centre_px"]
    with h5py.File(arc_movie / "truth.h5", "r") as f:
        t = {k: f["truth"][k][:] for k in f["truth"]}
        units = {k: f["truth"][k].attrs["units"] for k in f["truth"]}
        attrs = dict(f.attrs)
    assert attrs["interface"] == "arc" and attrs["arc_radius_mm"] == 150.0 and attrs["scenario"] == "b"
    assert units["p_eff_per_s"] == "1/s" and units["q_mm2_per_s"] == "mm^2/s"
    Cx, Cz = attrs["arc_centre_mm"]
    assert attrs["arc_centre_px"] == pytest.approx([col_c + Cx / 0.468, row_c - Cz / 0.468])
    assert attrs["theta_P_deg"] - attrs["theta_Q_deg"] == pytest.approx(2 * attrs["arc_phi_max_deg"])
    ok = np.isfinite(t["H_mm"])
    np.testing.assert_allclose(np.hypot(t["X_mm"][ok] - Cx, t["H_mm"][ok] - Cz), 150.0, rtol=1e-12)
    assert np.nanmin(t["theta_deg"]) < 20 and np.nanmax(t["theta_deg"]) > 30  # the left half: Q to near M
    frames = [cv2.imread(str(arc_movie / f"frames/frame_{k:05d}.png"), cv2.IMREAD_UNCHANGED).astype(float)
              for k in range(3)]
    h, w = frames[0].shape
    rr, cc = np.mgrid[0:h, 0:w].astype(float)
    X, Z = (cc - col_c) * 0.468, (row_c - rr) * 0.468
    r = np.hypot(X, Z)
    H = np.interp(X, t["X_mm"], t["H_mm"], left=np.nan, right=np.nan)
    S = np.interp(X, t["X_mm"], t["S_mm"], left=np.nan, right=np.nan)
    assert frames[0][r > 57.0].mean() < 10 < frames[0][(Z < H - 6) & (r < 50)].mean()
    diff = np.abs(frames[1] - frames[0])
    layer = (Z > H + 1) & (Z < S - 1) & (r < 50)
    deep = (Z < H - 15) & (r < 30)
    assert layer.sum() > 50 and deep.sum() > 50
    assert diff[layer].mean() > 3 * diff[deep].mean()


def test_bad_arc_arguments_are_input_errors(tmp_path):
    with pytest.raises(RenderError, match="interface"):
        ind.render_independent_drum(tmp_path / "x", interface="bent")
    with pytest.raises(RenderError, match="arc_radius_mm"):
        ind.render_independent_drum(tmp_path / "x", interface="arc", arc_radius_mm=100.0)
    with pytest.raises(RenderError, match="arc_radius_mm"):
        ind.render_independent_drum(tmp_path / "x", interface="arc", arc_radius_mm=230.0, theta_deg=20.0)
    assert not (tmp_path / "x").exists()


# ------------------------------------------------------------------------------------------ scoring


def test_slice_score_of_a_perfect_run_with_known_noise(slice_movie, tmp_path):
    beads, attrs, f = read_truth(slice_movie / "truth.h5")
    f.close()
    rng = np.random.default_rng(0)
    seen = beads[beads["visible"] == 1]
    noise = 0.02 / math.sqrt(2)  # per axis: 0.02 px RMS in distance
    z = np.arange(-40.5, 0, 3.0)
    # a run as pipeline.load_results reads it: features, the slice's attributes and profile
    features = pd.DataFrame({name: seen[name].to_numpy() + noise * rng.standard_normal(len(seen))
                             for name in ("x_px", "y_px")}).assign(frame=seen["frame"].to_numpy())
    fit = dict(theta_deg=35.1, flow_direction=1, gamma_dot_per_s=34.34, R_mm=12.5, lambda_creep_mm=7.6 * 1.2)
    profile = pd.DataFrame({"z_mm": z, "vx_mm_per_s": ind.slice_velocity_mm_per_s(z, **LAW) + 5.0})
    run = SimpleNamespace(features=features, slice=SimpleNamespace(attrs=fit, profile=profile))
    score = ind.score_slice_run(run, slice_movie / "truth.h5")
    assert score["found"] == 1.0 and score["found_clean"] == 1.0 and score["features_on_hidden"] == 0.0
    assert score["centroid_rms_px"] == pytest.approx(0.02, rel=0.1)
    assert score["theta_error_deg"] == pytest.approx(0.1)
    assert score["theta_error_vs_realised_deg"] == pytest.approx(35.1 - attrs["theta_realised_deg"])
    assert score["gamma_dot_rel_error"] == pytest.approx(0.01)
    assert score["R_error_mm"] == pytest.approx(0.5)
    assert score["lambda_rel_error"] == pytest.approx(0.2)
    assert score["vx_rms_layer_mm_per_s"] == pytest.approx(5.0)


def test_drum_score_measures_offsets(drum_movie, tmp_path):
    with h5py.File(drum_movie / "truth.h5", "r") as f:
        t = {k: f["truth"][k][:] for k in f["truth"]}
        p_eff = f.attrs["p_eff_per_s"]
    run = SimpleNamespace(
        interfaces=pd.DataFrame({"X_mm": t["X_mm"], "H_mm": t["H_mm"] + 0.5, "S_mm": t["S_mm"] - 0.25}),
        curvilinear=pd.DataFrame({"X_mm": t["X_mm"][::4], "R_mm": t["R_mm"][::4] * 1.1}),
        closures=SimpleNamespace(attrs=dict(p_a_per_s=1.05 * p_eff, best="undecided")))
    score = ind.score_drum_run(run, drum_movie / "truth.h5")
    assert score["H_offset_mm"] == pytest.approx(0.5) and score["H_rms_mm"] == pytest.approx(0.5)
    assert score["S_offset_mm"] == pytest.approx(-0.25)
    assert score["R_offset_mm"] > 0 and score["H_points"] > 20
    assert score["p_a_rel_error"] == pytest.approx(0.05) and score["best"] == "undecided"


def test_drum_score_of_an_arc_expects_the_rendered_scenario(arc_movie, tmp_path):
    with h5py.File(arc_movie / "truth.h5", "r") as f:
        t = {k: f["truth"][k][:] for k in f["truth"]}
    run = SimpleNamespace(
        interfaces=pd.DataFrame({"X_mm": t["X_mm"], "H_mm": t["H_mm"], "S_mm": t["S_mm"]}),
        curvilinear=pd.DataFrame({"X_mm": t["X_mm"], "R_mm": t["R_mm"] - 0.3}),
        closures=SimpleNamespace(attrs=dict(p_a_per_s=9.0, p_b_per_s=13.0 * 0.97, best="undecided")))
    score = ind.score_drum_run(run, arc_movie / "truth.h5")
    assert score["H_rms_mm"] == pytest.approx(0.0, abs=1e-12) and score["R_offset_mm"] == pytest.approx(-0.3)
    assert score["p_b_rel_error"] == pytest.approx(-0.03) and score["p_rel_error"] == pytest.approx(-0.03)
    assert math.isnan(score["p_a_rel_error"])  # no single p_a is true for a varying slope
    assert score["best_expected"] == "b" and score["best_ok"] is False
