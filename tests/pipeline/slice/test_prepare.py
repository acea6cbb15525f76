"""Frame preparation (pipeline.slice.prepare), each step against a synthetic truth: spots drawn at
known positions (synthetic.spots), a known static background, known gains, known dead pixels."""
import numpy as np
import pytest
from scipy.io import savemat

from pipeline.errors import InputError
from pipeline.slice import prepare as pp
from synthetic.spots import draw_spots, illumination_field

SHAPE = (120, 160)


def spot_movie(n=12, seed=0, n_spots=60, speed=3.0):
    """Frames of moving spots (amplitude 100, sigma 1.2 px) and their true positions per frame."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(8, SHAPE[1] - 8, n_spots)
    y0 = rng.uniform(8, SHAPE[0] - 8, n_spots)
    frames, truth = [], []
    for k in range(n):
        x = (x0 + speed * k - 8) % (SHAPE[1] - 16) + 8
        frames.append(draw_spots(SHAPE, x, y0, np.full(n_spots, 100.0), np.full(n_spots, 1.2)))
        truth.append(np.stack([x, y0], 1))
    return np.array(frames), truth


def static_background():
    yy, xx = np.mgrid[:SHAPE[0], :SHAPE[1]]
    return 40 + 0.3 * xx + 20 * np.sin(yy / 9.0)


def test_median_background_recovers_the_static_background():
    # truth: the background added to every frame; spots move 3 px/frame so each pixel is mostly bare
    spots, _ = spot_movie(n=15)
    bg = static_background()
    rng = np.random.default_rng(1)
    stack = np.clip(np.rint(spots + bg + rng.normal(0, 1.0, spots.shape)), 0, 255).astype(np.uint8)
    est = pp.median_background(pp.sample_frames(stack, 15))
    assert est.dtype == np.float32 and est.shape == SHAPE
    assert np.percentile(np.abs(est - bg), 99) < 2.5


def test_frame_gain_follows_a_known_flicker():
    # truth: frame k is the reference scene times g_k
    spots, _ = spot_movie(n=8)
    g = np.array([1.0, 1.1, 0.9, 1.25, 0.8, 1.05, 0.95, 1.15])
    frames = (spots + 50.0) * g[:, None, None]
    ref = float(np.median(frames[0]))
    est = np.array([pp.frame_gain(f, ref) for f in frames])
    np.testing.assert_allclose(est, g, rtol=0.02)
    # the prepared frames have a steady level again
    prep = pp.Preparation(gain_reference=ref)
    levels = [np.median(pp.prepare_frame(f, prep)) for f in frames]
    np.testing.assert_allclose(levels, ref, rtol=0.02)


def test_dead_pixels_are_found_and_replaced_by_their_neighbours_median():
    # truth: two hot (255) and one cold (0) pixel stuck in every frame of a noisy movie
    spots, _ = spot_movie(n=10)
    rng = np.random.default_rng(2)
    stack = np.clip(np.rint(spots + 30 + rng.normal(0, 2, spots.shape)), 0, 255).astype(np.uint8)
    dead_xy = [(10, 20), (100, 60), (150, 5)]
    for (x, y), v in zip(dead_xy, (255, 255, 0)):
        stack[:, y, x] = v
    found = pp.find_dead_pixels(stack)
    assert sorted(zip(*np.nonzero(found)[::-1])) == sorted(dead_xy)
    fixed = pp.fix_dead_pixels(stack[0], found)
    for x, y in dead_xy:
        neigh = [stack[0, y + dy, x + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)
                 if (dy or dx) and 0 <= y + dy < SHAPE[0] and 0 <= x + dx < SHAPE[1]]
        assert abs(float(fixed[y, x]) - np.median(neigh)) <= 6  # an edge pixel's reflected neighbours differ a little
    assert (fixed[~found] == stack[0][~found]).all()
    np.testing.assert_array_equal(pp.prepare_frame(stack[0], pp.Preparation(dead=found)), fixed)
    assert pp.dead_pixel_mask(SHAPE, dead_xy).sum() == 3
    # a flat noiseless region is not dead
    assert not pp.find_dead_pixels(np.zeros((4, 8, 8), np.uint8)).any()


def test_roi_polygon_circle_and_mask_files(tmp_path):
    # truth: pixel centres inside analytic shapes
    yy, xx = np.mgrid[:SHAPE[0], :SHAPE[1]]
    circ = pp.roi_mask({"circle_px": [80, 60, 30]}, SHAPE)
    assert (circ == ((xx - 80) ** 2 + (yy - 60) ** 2 <= 900)).all()
    rect = pp.roi_mask({"polygon_px": [[10.0, 20.0], [90.0, 20.0], [90.0, 70.0], [10.0, 70.0]]}, SHAPE)
    inner = (xx > 10) & (xx < 90) & (yy > 20) & (yy < 70)
    assert rect[inner].all() and not rect[(xx < 9.5) | (xx > 90.5) | (yy < 19.5) | (yy > 70.5)].any()
    import cv2

    cv2.imwrite(str(tmp_path / "roi.png"), circ.astype(np.uint8) * 255)
    savemat(tmp_path / "roi.mat", {"im_roi": circ.astype(np.uint8)})
    assert (pp.roi_mask("roi.png", SHAPE, base=tmp_path) == circ).all()
    assert (pp.roi_mask(tmp_path / "roi.mat", SHAPE) == circ).all()
    with pytest.raises(InputError, match="frames"):
        pp.roi_mask(tmp_path / "roi.png", (100, 100))
    with pytest.raises(InputError, match="not found"):
        pp.roi_mask("nothing.png", SHAPE, base=tmp_path)
    with pytest.raises(InputError, match="circle_px"):
        pp.roi_mask({"circle_px": [1, 2]}, SHAPE)
    np.testing.assert_array_equal(pp.inside(circ, [80.4, 5.0, -3.0], [60.0, 5.0, 60.0]), [True, False, False])


def test_flat_field_evens_out_uneven_illumination():
    # truth: every spot has amplitude 100 under a known illumination field of +-40 %
    import pipeline

    gx, gy = np.meshgrid(np.arange(10.3, SHAPE[1] - 8, 14), np.arange(10.6, SHAPE[0] - 8, 14))
    spots = draw_spots(SHAPE, gx.ravel(), gy.ravel(), np.full(gx.size, 100.0), np.full(gx.size, 1.2))
    illum = illumination_field(SHAPE, 0.4)
    frame = (spots + 20.0) * illum
    flat = pp.flat_field(20.0 * illum, sigma_px=3.0)
    np.testing.assert_allclose(flat, illum / illum.mean(), rtol=0.02)
    raw = pipeline.locate(frame, 5)
    fixed = pipeline.locate(pp.prepare_frame(frame, pp.Preparation(flat=flat)), 5)
    spread = lambda f: float(f["mass"].std() / f["mass"].mean())
    assert len(fixed) == gx.size and spread(raw) > 0.15 and spread(fixed) < 0.03


def test_whole_preparation_restores_the_beads_of_a_flickering_masked_movie():
    # truth: the spots' drawn positions; the movie adds a static bright background, a flicker, two
    # hot pixels and bright clutter outside a circular ROI that must not be found
    import pipeline

    spots, truth = spot_movie(n=12)
    rng = np.random.default_rng(3)
    g = 1 + 0.15 * np.sin(np.arange(12))
    clutter = np.zeros(SHAPE)
    clutter[:, :12] = 200.0  # a bright rim outside the ROI
    bg = static_background() + clutter
    movie = np.clip(np.rint((spots + bg) * g[:, None, None] + rng.normal(0, 1, spots.shape)), 0, 4095).astype(np.uint16)
    movie[:, 50, 70] = 4095
    movie[:, 90, 30] = 4095
    roi = {"circle_px": [80, 60, 55]}
    prep = pp.build_preparation(movie, roi=roi, background="median", background_frames=12, gain="per_frame",
                                dead_pixels="auto")
    assert prep.active and prep.dead is not None and prep.dead.sum() == 2
    mask = pp.roi_mask(roi, SHAPE)
    core = pp.roi_mask({"circle_px": [80, 60, 50]}, SHAPE)  # scored away from the ROI's edge

    def scores(f, k):
        t = truth[k][pp.inside(core, truth[k][:, 0], truth[k][:, 1])]
        f = f[pp.inside(core, f["x"], f["y"])]
        if not len(f):
            return 0.0, 1.0
        d = np.hypot(f["x"].to_numpy()[:, None] - t[:, 0], f["y"].to_numpy()[:, None] - t[:, 1])
        return (d.min(0) < 0.5).mean(), (d.min(1) > 1.0).mean()

    for k in (0, 11):
        f = pipeline.locate(pp.prepare_frame(movie[k], prep), 5)
        assert pp.inside(mask, f["x"], f["y"]).all()
        recall, wrong = scores(f, k)
        # the best achievable: the clean spots alone (touching spots merge in both)
        clean = pipeline.locate(spots[k], 5)
        clean_recall, clean_wrong = scores(clean, k)
        assert recall >= clean_recall - 0.03 and wrong <= clean_wrong + 0.03
        raw_recall, raw_wrong = scores(pipeline.locate(movie[k], 5), k)
        assert raw_wrong > clean_wrong + 0.1 or raw_recall < clean_recall - 0.1  # without preparation it goes wrong
    assert pp.effective_bit_depth(movie) == 12
    assert not pp.Preparation().active


def test_timestamps_files(tmp_path):
    # truth: the times written
    t = np.array([0.0, 0.001, 0.0025, 0.004])
    (tmp_path / "one.txt").write_text("# time_s\n" + "\n".join(map(str, t)))
    (tmp_path / "two.csv").write_text("frame,time\n" + "\n".join(f"{i},{v}" for i, v in reversed(list(enumerate(t)))))
    np.testing.assert_array_equal(pp.read_timestamps(tmp_path / "one.txt", 4), t)
    np.testing.assert_array_equal(pp.read_timestamps(tmp_path / "two.csv"), t)
    (tmp_path / "bad.txt").write_text("0\n0.002\n0.001\n")
    with pytest.raises(InputError, match="increase"):
        pp.read_timestamps(tmp_path / "bad.txt")
    with pytest.raises(InputError, match="4 frame times for 3 frames"):
        pp.read_timestamps(tmp_path / "one.txt", 3)


def test_scene_prepare_table_crops_to_the_roi_and_timestamps_set_the_velocities(tmp_path):
    # truth: (1) every feature the track stage sees lies in the ROI polygon; (2) a timestamp file
    # claiming 2 ms between frames at a nominal 1000 fps halves every track velocity exactly;
    # (3) an all-off [prepare] table changes nothing
    from pipeline.config.scene import scene_from_doc
    from pipeline.run.stages import Clock
    from pipeline.slice.slice_stage import slice_settings, slice_stages
    from synthetic.slice_movie import SliceMovie, SliceRender

    p = SliceRender(n_frames=40, seed=4)
    frames = [im for im, _ in SliceMovie(p, fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)]
    rows, cols = frames[0].shape
    (tmp_path / "t.txt").write_text("\n".join(str(0.002 * k) for k in range(len(frames))))
    poly = [[40.0, 0.0], [cols - 60.0, 0.0], [cols - 60.0, rows - 1.0], [40.0, rows - 1.0]]
    base = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227}, "beads": {"diameter_mm": 3.0}}
    kept = []

    def tracking(prepare):  # on ``frames`` as they are when called
        doc = dict(base, **({"prepare": prepare} if prepare is not None else {}))
        settings = slice_settings(scene_from_doc(doc, base=tmp_path))
        sink = lambda frame, x_px, y_px: kept.append(x_px.copy())
        track = slice_stages(settings, feature_sink=sink)[0]
        return track.run(frames=frames, shape=(rows, cols), clock=Clock())["tracking"]

    plain = tracking(None)
    kept.clear()
    cut = tracking({"roi": {"polygon_px": poly}})
    xs = np.concatenate(kept)
    assert xs.min() >= 39.5 and xs.max() <= cols - 59.5
    assert cut.windows["x_px"].min() >= 39.5 and len(cut.windows["x_px"]) < len(plain.windows["x_px"])
    slow = tracking({"timestamps": "t.txt"})
    np.testing.assert_allclose(slow.windows["vx_px"], plain.windows["vx_px"] / 2, rtol=1e-9)
    from pipeline.frames import ArrayFrames

    frames = ArrayFrames(np.stack(frames), fps=1000.0, timestamps=0.002 * np.arange(len(frames)))
    camera = tracking({"timestamps": "camera"})  # the frame source's own times
    np.testing.assert_allclose(camera.windows["vx_px"], plain.windows["vx_px"] / 2, rtol=1e-9)
    np.testing.assert_array_equal(tracking({"background": "none"}).windows["vx_px"], plain.windows["vx_px"])
    assert 0 <= plain.ambiguous_fraction < 0.05 and plain.link_predict == "previous"


def test_uneven_frame_times_give_the_true_velocity():
    # truth: beads moving 3 px per nominal frame, sampled at uneven times (in nominal frames)
    from pipeline.slice.link import LinkSettings, link_window

    t = np.array([0.0, 1.0, 2.2, 3.1, 4.0, 5.3, 6.1, 7.0])
    y = np.arange(10.0, 200.0, 12.0)
    frames = [np.stack([20 + 3.0 * tk + 0 * y, y], 1) for tk in t]
    wt = link_window(frames, LinkSettings(window=8, min_length=5, search_px=6.0, tolerance_px=2.0), 0, None, t)
    assert len(wt.members) == len(y)
    np.testing.assert_allclose(wt.summary["vx_px"], 3.0, rtol=1e-9)
    np.testing.assert_allclose(wt.summary["t_frame"], t.mean(), rtol=1e-9)


def test_dark_beads_on_a_bright_background_come_out_bright():
    # truth: dark spots (a bright lamp minus the drawn spots) at known positions; the median
    # background subtracted the other way round makes them bright, and the slice stage's locate
    # (with binarise.invert = true) finds them where they were drawn
    from pipeline.config.scene import scene_from_doc
    from pipeline.slice.slice_stage import prepared_locate, slice_settings

    spots, truth = spot_movie(n=12)
    movie = np.clip(np.rint(220 - spots * 1.5 - 0.2 * static_background()), 0, 255).astype(np.uint8)
    prep = pp.build_preparation(movie, background="median", background_frames=12, invert=True)
    assert prep.inverts
    settings = slice_settings(scene_from_doc({"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.1},
                                              "beads": {"diameter_mm": 0.5}, "binarise": {"invert": True}}))
    f = prepared_locate(settings, prep)(movie[4], settings)
    d = np.hypot(f.x_px[:, None] - truth[4][:, 0], f.y_px[:, None] - truth[4][:, 1])
    assert len(f) > 0.8 * len(truth[4]) and np.median(d.min(1)) < 0.2
