"""The slice renderer: deterministic, and its truth follows the model it states."""
import h5py
import numpy as np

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
    top = pk.z_mm.max()
    assert np.isclose(top, -3.0 / 2)  # the free surface is the top of the topmost beads
    assert np.all(pk.bed == (pk.z_mm < -p.R_mm))
    assert np.all(pk.u_mm_per_s[pk.bed] <= p.v_creep_mm_per_s + 1e-12)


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
