"""The slice renderer: deterministic, and its truth follows the model it states."""
import h5py
import numpy as np
from scipy.spatial import cKDTree

from synthetic.slice_movie import SliceMovie, SliceRender, build_packing, model_velocity, render


def movie(**kw):
    return SliceMovie(SliceRender(**kw), fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)


def test_same_seed_same_movie():
    a = [im for im, _ in movie(n_frames=3, seed=4)]
    b = [im for im, _ in movie(n_frames=3, seed=4)]
    c = [im for im, _ in movie(n_frames=3, seed=5)]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c[0])


def test_truth_moves_with_the_model_velocity():
    p = SliceRender(n_frames=40, seed=2, fluct_mm_per_s=0.0, hop_per_s=0.0)
    m = SliceMovie(p, fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)
    truths = [t for _, t in m]
    first, last = truths[0], truths[-1]
    same = first["id"] == last["id"]  # beads that did not wrap round the periodic domain
    dx = (last["x_px"] - first["x_px"])[same] * 0.227
    dy = -(last["y_px"] - first["y_px"])[same] * 0.227
    speed = np.hypot(dx, dy) / (39 / 1000.0)
    expected = model_velocity(first["z_mm"][same], p)
    assert np.allclose(speed, expected, rtol=1e-9, atol=1e-6)
    # the motion is along the flow: theta below the horizontal, towards +x
    moving = expected > 50
    assert np.allclose(np.degrees(np.arctan2(-dy[moving], dx[moving])), p.theta_deg)


def test_packing_has_the_layer_and_the_bed():
    p = SliceRender()
    rng = np.random.default_rng(0)
    pk = build_packing(p, 3.0, 0.227, rng)
    assert np.isclose(pk.z_mm.max(), -3.0 / 2, atol=1e-9) or pk.z_mm.max() < -3.0 / 2  # sharp top by default
    assert np.all(pk.bed == (pk.z_mm < -p.R_mm))
    assert np.all(pk.u_mm_per_s[pk.bed] <= p.v_creep_mm_per_s + 1e-12)
    assert np.all((pk.depth_mm >= 1.5 - 1e-9) & (pk.depth_mm <= 7.0 - 1.5 + 1e-9))


def test_shear_keeps_the_packing_free_of_overlaps_and_its_profile():
    # truth: geometry (mean centres at least 0.95 d apart, the renderer's stated rule, for all but
    # the few beads left without room) and the heights, which no bead ever changes
    m = movie(n_frames=40, seed=3)
    z0 = m.pack.z_mm.copy()
    edges = np.arange(-60.0, 1.0, 3.0)
    rho0 = m.true_fraction(edges)
    crowded, drawn = [], []
    for k, (_, truth) in enumerate(m):
        c = m.mean_centres_mm(k / 1000.0)
        c[:, 0] -= m.pack.x_range[0]
        tree = cKDTree(np.column_stack([c[:, 0], c[:, 1], c[:, 2] + 100]),
                       boxsize=[np.ptp(m.pack.x_range), 1e3, 1e3])
        dist, _ = tree.query(tree.data, k=2)
        crowded.append(np.mean(dist[:, 1] < 0.9 * 3.0))
        drawn.append(np.mean(dist[truth["visible"], 1] < 0.9 * 3.0))
    # what is drawn is (nearly) free of overlaps: ~0.3 % of the beads at a time are left crowded
    assert np.mean(crowded) < 0.005 and np.mean(drawn) < 0.005 and np.max(drawn) < 0.01
    assert np.array_equal(m.pack.z_mm, z0)
    assert np.array_equal(m.true_fraction(edges), rho0)
    assert m.n_slipped + m.n_reseated > 0  # the shear did bring beads into contact


def test_rendered_truth_gives_physical_volume_fractions(tmp_path):
    # truth: the densest sphere packing (0.74) bounds every layer; the visible fraction is below
    # the real one (the porthole), and the bed is denser than the layer
    doc = {"scene": {"kind": "slice", "frames": "x", "fps": 1000.0, "pixel_size_mm": 0.227},
           "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0}, "render": {"n_frames": 4, "seed": 2}}
    render(doc, tmp_path)
    with h5py.File(tmp_path / "truth.h5") as f:
        g = f["density"]
        z, rho, rho_view, rho_pack = g["z_mm"][()], g["rho"][()], g["rho_view"][()], g["rho_packing"][()]
        assert g["rho"].attrs["units"] == "1" and g["z_mm"].attrs["units"] == "mm"
        assert f.attrs["gap_mm"] == 7.0
    assert np.nanmax(rho_pack) < 0.74 and np.nanmax(rho) < 0.74
    assert np.all(rho_view <= rho + 1e-12)
    assert rho_pack[z < -12 - 6].mean() > rho_pack[(z > -12) & (z < -2)].mean() + 0.1
    assert np.all(np.abs(np.diff(z)) == 3.0)  # layers one d wide, as the analysis bins them


def test_render_writes_frames_scene_and_truth(tmp_path):
    doc = {"scene": {"kind": "slice", "frames": "x", "fps": 1000.0, "pixel_size_mm": 0.227},
           "beads": {"diameter_mm": 3.0}, "render": {"n_frames": 3, "width_px": 120, "height_px": 80,
                                                      "surface_row_px": 20.0}}
    scene = render(doc, tmp_path)
    assert len(list((tmp_path / "frames").glob("*.png"))) == 3
    assert 'frames = "frames"' in scene.read_text()
    with h5py.File(tmp_path / "truth.h5") as f:
        assert set(f["beads"]) >= {"frame", "id", "x_px", "y_px", "visible"}
        assert f.attrs["theta_deg"] == 35.0 and f["beads/x_px"].attrs["units"] == "px"
