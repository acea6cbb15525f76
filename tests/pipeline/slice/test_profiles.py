"""Profiles: strip areas, the free surface definition, volume fraction and velocity statistics."""
import math

import numpy as np
from scipy import stats

from pipeline.slice.profiles import centre_density, free_surface, half_density_height, strip_areas, velocity_profile, volume_fraction


# an independent oracle for strip_areas: clip the polygon to each strip and take its area

def clip_polygon(poly: np.ndarray, z_min: float | None, z_max: float | None) -> np.ndarray:
    """Clip a convex polygon (m, 2) of (x, z) corners to z_min <= z <= z_max (Sutherland-Hodgman)."""

    def cut(pts: np.ndarray, keep_above: bool, level: float) -> np.ndarray:
        out = []
        n = len(pts)
        for i in range(n):
            a, b = pts[i], pts[(i + 1) % n]
            ina = a[1] >= level if keep_above else a[1] <= level
            inb = b[1] >= level if keep_above else b[1] <= level
            if ina:
                out.append(a)
            if ina != inb:
                t = (level - a[1]) / (b[1] - a[1])
                out.append(a + t * (b - a))
        return np.array(out).reshape(-1, 2)

    pts = np.asarray(poly, float)
    if z_min is not None and len(pts):
        pts = cut(pts, True, z_min)
    if z_max is not None and len(pts):
        pts = cut(pts, False, z_max)
    return pts


def polygon_area(pts: np.ndarray) -> float:
    """Shoelace area of a polygon (m, 2)."""
    if len(pts) < 3:
        return 0.0
    x, z = pts[:, 0], pts[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(z, -1)) - np.dot(z, np.roll(x, -1))))


def test_strip_areas_of_a_rotated_rectangle_sum_to_its_area():
    th = math.radians(35)
    rect = np.array([[0, 0], [100, 0], [100, 50], [0, 50]], float)
    rot = rect @ np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
    edges = np.linspace(rot[:, 1].min() - 1, rot[:, 1].max() + 1, 37)
    assert np.isclose(strip_areas(rot, edges).sum(), 5000.0)
    # a strip entirely inside a horizontal band of the unrotated rectangle: width x height
    assert np.isclose(polygon_area(clip_polygon(rect, 10.0, 13.0)), 300.0)


RECT = np.array([[0, -40], [100, -40], [100, 10], [0, 10]], float)


def test_strip_areas_agree_with_clipping_the_polygon():
    rng = np.random.default_rng(3)
    for th in [0.0, math.pi / 2, *rng.uniform(0, 2 * math.pi, 20)]:
        w, h = rng.uniform(10, 100), rng.uniform(5, 50)
        rect = np.array([[0, 0], [w, 0], [w, h], [0, h]], float)
        rot = rect @ np.array([[math.cos(th), math.sin(th)], [-math.sin(th), math.cos(th)]])
        edges = np.sort(rng.uniform(rot[:, 1].min() - 5, rot[:, 1].max() + 5, 30))
        clipped = [polygon_area(clip_polygon(rot, lo, hi)) for lo, hi in zip(edges[:-1], edges[1:])]
        np.testing.assert_allclose(strip_areas(rot, edges), clipped, atol=1e-9 * w * h)


def test_free_surface_is_half_a_bead_above_the_half_density_step():
    rng = np.random.default_rng(0)
    d, n_frames = 3.0, 50
    z = rng.uniform(-40, -1.5, 200 * n_frames)  # centres uniform below -d/2: the surface is at 0
    assert abs(free_surface(z, n_frames, RECT, d)) < 0.05


def test_free_surface_is_not_lifted_by_a_dense_top_sheet():
    # as under any wall, the topmost centres crowd into a sheet just below -d/2 (six times the
    # layer's density over 0.2 mm); smoothing over d/2 alone would read the surface ~0.5 mm high
    rng = np.random.default_rng(1)
    d, n_frames = 3.0, 50
    bulk = rng.uniform(-40, -1.5, 200 * n_frames)
    sheet = rng.uniform(-1.7, -1.5, int(200 * n_frames * 0.2 / 38.5 * 5))
    z = np.concatenate([bulk, sheet])
    assert abs(free_surface(z, n_frames, RECT, d)) < 0.05
    zg, dens = centre_density(z, n_frames, RECT, d)
    z_half, _ = half_density_height(zg, dens, d)
    assert z_half + d / 2 > 0.3  # what the coarse pass alone would say


def test_free_surface_of_rows_under_a_lid_and_of_a_smooth_edge():
    rng = np.random.default_rng(2)
    d, n_frames, a = 3.0, 50, 3.3
    # rows spaced a, the top row's centres at -d/2 with fluctuations reflected there
    rows = -d / 2 - a * np.arange(12)
    z = np.repeat(rows, 40 * n_frames) + rng.normal(0, 0.15, rows.size * 40 * n_frames)
    z = np.where(z > -d / 2, -d - z, z)
    assert abs(free_surface(z, n_frames, RECT, d)) < 0.1
    # a smooth edge: the density ramps down linearly over one d, reaching half its value at -2 mm
    per_mm = 200 / 37.5
    ramp = -2.5 + rng.triangular(0, 0, 1, int(per_mm * 0.5 * n_frames))
    z = np.concatenate([rng.uniform(-40, -2.5, 200 * n_frames), ramp])
    half_point = -2.0
    assert abs(free_surface(z, n_frames, RECT, d) - (half_point + d / 2)) < 0.1


def test_volume_fraction_counts_visible_centres():
    rect = np.array([[0, -30], [40, -30], [40, 0], [0, 0]], float)
    edges = np.array([-30.0, -20.0, -10.0, 0.0])
    # 25 centres per frame in the middle strip (10 x 40 mm), over 4 frames
    z = np.full(100, -15.0)
    rho_view, area = volume_fraction(z, 4, rect, edges, d_mm=3.0, gap_mm=7.0)
    assert np.allclose(area, 400.0)
    assert np.isclose(rho_view[1], 25 * math.pi * 27 / 6 / (400 * 7)) and rho_view[0] == 0


def test_velocity_profile_statistics_and_interval():
    rng = np.random.default_rng(1)
    z = rng.uniform(-6, 0, 3000)
    vx = 100 + rng.normal(0, 10, z.size)
    p = velocity_profile(z, vx, np.zeros_like(z), np.array([-6.0, -3.0, 0.0]))
    n = p["n"]
    assert n.sum() == 3000
    se = p["std"] / np.sqrt(n)
    assert np.allclose(p["ci99"], stats.t.ppf(0.995, n - 1) * se)
    assert np.all(np.abs(p["vx"] - 100) < p["ci99"] * 1.5)
    assert np.allclose(p["vx2"], [np.mean(vx[(z >= a) & (z < b)] ** 2) for a, b in [(-6, -3), (-3, 0)]])


# ---- against a rendered packing: the true volume fractions of synthetic.slice_movie ------------

import pytest  # noqa: E402

from closures.porthole import curve_for, k_of_rho_view  # noqa: E402
from pipeline.config.scene import scene_from_doc  # noqa: E402
from pipeline.slice.slice_stage import analyse_slice, slice_settings  # noqa: E402
from synthetic.slice_movie import SliceMovie, SliceRender, in_frame, view_layers  # noqa: E402

D_MM, GAP_MM, PX_MM = 3.0, 7.0, 0.227


@pytest.fixture(scope="module")
def rendered():
    """A 150-frame movie without hops (every bead out of view is hidden by the porthole rule), its
    truth counted in the analysis' layers (tops at z = 0, -d, ...), and the analysis with the
    "auto" porthole factor."""
    p = SliceRender(n_frames=150, seed=6, hop_per_s=0.0)
    movie = SliceMovie(p, fps=1000.0, pixel_size_mm=PX_MM, diameter_mm=D_MM, gap_mm=GAP_MM)
    edges, area = view_layers(p, PX_MM, D_MM, movie.lid)
    n_all, n_view, frames = np.zeros(len(area)), np.zeros(len(area)), []
    for image, truth in movie:
        frames.append(image)
        inside = in_frame(truth["x_px"], truth["y_px"], image.shape, 0.0)
        n_all += np.histogram(truth["z_mm"][inside], edges)[0]
        n_view += np.histogram(truth["z_mm"][inside & truth["visible"]], edges)[0]
    norm = p.n_frames * np.maximum(area, 1e-9) * GAP_MM / (math.pi * D_MM ** 3 / 6)
    doc = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": PX_MM},
           "beads": {"diameter_mm": D_MM, "porthole_factor": "auto"}, "drum": {"gap_mm": GAP_MM}}
    result = analyse_slice(iter(frames), frames[0].shape, slice_settings(scene_from_doc(doc)))
    truth = {"z_mm": 0.5 * (edges[1:] + edges[:-1]), "rho": n_all / norm, "rho_view": n_view / norm,
             "full": area > 0.3 * area.max()}
    return p, truth, result


def region(z, p, part):
    """The flowing layer a d clear of both ends, or the bed from 2 d below the interface."""
    return (z > -p.R_mm + D_MM) & (z < -D_MM) if part == "layer" else (z < -p.R_mm - 2 * D_MM)


@pytest.mark.parametrize("part", ["layer", "bed"])
def test_measured_visible_fraction_matches_the_rendered_truth(rendered, part):
    # truth: the renderer's visible centres per layer (the porthole rule), in the same layers; the
    # analysis' own z = 0 sits within ~0.2 mm of the truth's, so layers are matched by their centres
    p, truth, result = rendered
    prof = result.profile
    sel_t = truth["full"] & region(truth["z_mm"], p, part)
    sel_m = np.isin(np.round(prof.z_mm, 6), np.round(truth["z_mm"][sel_t], 6))
    assert sel_m.sum() == sel_t.sum() >= 2
    measured, true = prof.rho_view[sel_m].mean(), truth["rho_view"][sel_t].mean()
    # 8 %: beads hidden by a merge of highlights or found twice, and the beads' persistence over
    # 150 frames (few independent configurations per layer)
    assert abs(measured / true - 1) < 0.08, (measured, true)


def test_porthole_factor_of_the_settled_bed_is_the_simulated_one(rendered):
    # truth: the bed is the settled packing of appendix A randomly thinned, exactly how
    # closures.porthole builds k(rho): its true k = rho / rho_view must be the curve's at its rho_view
    p, truth, _ = rendered
    sel = truth["full"] & region(truth["z_mm"], p, "bed")
    k_true = truth["rho"][sel].sum() / truth["rho_view"][sel].sum()
    k_curve = float(k_of_rho_view(np.array([truth["rho_view"][sel].mean()]), curve_for(D_MM, GAP_MM))[0])
    assert 1.3 < k_true < 1.7
    assert abs(k_true / k_curve - 1) < 0.06, (k_true, k_curve)


def test_corrected_fraction_of_the_bed_matches_the_rendered_truth(rendered):
    # truth: the renderer's true (3-D, all centres) volume fraction of the bed layers
    p, truth, result = rendered
    prof = result.profile
    sel_t = truth["full"] & region(truth["z_mm"], p, "bed")
    sel_m = np.isin(np.round(prof.z_mm, 6), np.round(truth["z_mm"][sel_t], 6))
    measured, true = prof.rho[sel_m].mean(), truth["rho"][sel_t].mean()
    assert 0.42 < true < 0.5
    assert abs(measured / true - 1) < 0.1, (measured, true)
