"""Running a scene: the run's parallel locate gives exactly the sequential result, a slice run's
frames are decoded from the start, and the locate kernels release the GIL."""
import numpy as np
import pytest

from pipeline.run.scene_runner import LOCATE_THREADS, early_frames, run_settings
from pipeline.config.scene import scene_from_doc
from pipeline.slice.slice_stage import analyse_slice, slice_settings
from synthetic.slice_movie import SliceMovie, SliceRender

DOC = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227}, "beads": {"diameter_mm": 3.0}}


@pytest.fixture(scope="module")
def frames():
    movie = SliceMovie(SliceRender(n_frames=60, seed=5), fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)
    return [image for image, _ in movie]


def tracking_of(frames, settings, wanted=None):
    stream = (None if wanted is not None and not wanted[k] else f for k, f in enumerate(frames))
    res = analyse_slice(stream, frames[0].shape, settings)
    return res.tracking


@pytest.mark.parametrize("overrides", [{}, {"track": {"stride": 2}, "profile": {"frame_fraction": 0.5}},
                                       {"locate": {"crop": False}}])
def test_threads_locate_exactly_what_one_thread_does(frames, overrides):
    doc = {**DOC, **overrides}
    settings = slice_settings(scene_from_doc(doc))
    wanted = None
    if "track" in overrides:  # frames of the windows not used are not decoded: gaps in the stream
        from pipeline.slice.slice_stage import needed_frames

        wanted = needed_frames(len(frames), settings)
        assert not wanted.all()
    one = tracking_of(frames, settings, wanted)
    threaded = run_settings(settings, LOCATE_THREADS)
    assert threaded.locate_threads == 2 and threaded.link == settings.link
    two = tracking_of(frames, threaded, wanted)
    assert one.n_features == two.n_features and one.n_frames_located == two.n_frames_located
    np.testing.assert_array_equal(one.histogram, two.histogram)
    for key in one.windows:
        np.testing.assert_array_equal(one.windows[key], two.windows[key])


def test_a_run_decodes_from_the_start_but_not_a_drum_of_several_views(tmp_path):
    import cv2

    for i in range(5):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((6, 8), 10 * i, np.uint8))
    scene = scene_from_doc({**DOC, "scene": {**DOC["scene"], "frames": str(tmp_path)}})
    with early_frames(scene) as stream:
        assert len(stream) == 5 and [int(f[0, 0]) for f in stream] == [0, 10, 20, 30, 40]
    drum_doc = {"scene": {"kind": "drum", "frames": str(tmp_path), "fps": 100.0, "pixel_size_mm": 0.2},
                "beads": {"diameter_mm": 3.0}}
    with early_frames(scene_from_doc(drum_doc)) as stream:  # one view: its frames, in order
        assert [int(f[0, 0]) for f in stream] == [0, 10, 20, 30, 40]
    views = [{"frames": str(tmp_path), "name": "left"}, {"frames": str(tmp_path), "name": "right"}]
    assert early_frames(scene_from_doc({**drum_doc, "views": views})) is None  # read view by view


def test_threads_crop_each_window_to_the_window_before_it(frames):
    """Beads vanish from the top half in window 1: window 2 is then located in the bottom half only,
    threaded or not (a crop from an older window would find the top beads again)."""
    from pipeline.run.stages import Clock
    from pipeline.slice.slice_stage import locate_frame, locate_frames

    settings = slice_settings(scene_from_doc(DOC))
    rows = frames[0].shape[0]
    stream = [f.copy() for f in frames[:30]]
    for f in stream[10:20]:
        f[: rows // 2] = np.median(f)
    per_frame = {}
    for s in (settings, run_settings(settings, LOCATE_THREADS)):
        per_frame[s] = [(k, f.x_px, f.y_px) for k, f in locate_frames(iter(stream), stream[0].shape, s, Clock())]
    one, two = per_frame.values()
    assert [k for k, *_ in one] == [k for k, *_ in two] == list(range(30))
    for (_, x1, y1), (_, x2, y2) in zip(one, two):
        np.testing.assert_array_equal(x1, x2)
        np.testing.assert_array_equal(y1, y2)
    full = locate_frame(stream[25], settings)
    assert full.y_px.min() < rows / 4 and one[25][2].min() > rows / 4  # the crop did cut the top


def test_the_locate_kernel_releases_the_gil_while_it_runs():
    """The run locates frames in LOCATE_THREADS threads and decodes in others: while a kernel runs in
    one thread, Python code runs in another."""
    import math
    import threading
    import time

    from pipeline.slice import locate_kernels
    from pipeline.slice.fastlocate import fast_locate

    for name in ("locate", "frame_signal", "signal_level", "add_centres", "gauss_refine", "disc_refine"):
        assert getattr(locate_kernels, name).targetoptions.get("nogil") is True, name
    settings = slice_settings(scene_from_doc(DOC))
    rng = np.random.default_rng(0)
    big = rng.integers(0, 60, (3000, 3000)).astype(np.uint8)
    fast_locate(big[:64, :64], settings.binarise, settings.locate)  # compiled or loaded: not timed

    def spin(until, done):  # this thread's Python loop, until ``until`` or ``done``
        n = 0
        while not done and time.perf_counter() < until:
            n += 1
        return n

    done = []
    worker = threading.Thread(target=lambda: done.append(fast_locate(big, settings.binarise, settings.locate)))
    alone = spin(time.perf_counter() + 0.05, done) / 0.05  # its rate by itself
    t0 = time.perf_counter()
    worker.start()
    n = spin(math.inf, done)
    took = time.perf_counter() - t0
    worker.join()
    assert took > 0.03  # long enough to tell
    # were the GIL held, this loop would stand still while the kernel runs (it runs at ~1 x alone)
    assert n > 0.3 * alone * took
