"""Running a scene: the run's parallel locate gives exactly the sequential result, and a slice run's
frames are decoded from the start."""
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


def python(code: str) -> str:
    """What a fresh interpreter prints running ``code`` (the start-up is per process)."""
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()


def test_a_run_starts_with_the_collector_off_and_other_commands_do_not():
    code = ("import gc, sys; import pipeline.cli.main as cli; seen = []; "
            "cli.run_command = lambda argv: seen.append(gc.isenabled()) or 0; "
            "cli.exit_now = lambda status: None; sys.argv = ['drumflow', '{}', 'x']; cli.main(); print(seen)")
    assert python(code.format("run")) == "[False]"
    assert python(code.format("render")) == "[True]"


def test_settling_the_start_up_loads_the_kernels_and_turns_the_collector_on():
    """Only the scene's own kernels and modules: a drum run never imports the slice's (scipy.special),
    and with its kernels compiled ahead of time neither numba nor scipy."""
    from pipeline.aot import load

    if not load("pipeline.drum.drum_kernels").__name__.endswith("_aot"):  # built here first if need be
        pytest.skip("no ahead-of-time build on this machine")
    out = python("import gc, sys; gc.disable(); from pipeline.run.scene_runner import settle_start_up; "
                 "settle_start_up('drum'); from pipeline.drum.interfaces import kernels; "
                 "print(gc.isenabled(), gc.get_freeze_count() > 1000, kernels().__name__, "
                 "'pipeline.slice.slice_stage' in sys.modules, 'numba' in sys.modules, "
                 "any(m.startswith('scipy') for m in sys.modules))")
    assert out == "True True drum_kernels_aot False False False"
    for module in ("pipeline.slice.locate_kernels", "pipeline.slice.link_kernels"):
        load(module)
    out = python("import gc, sys; gc.disable(); from pipeline.run.scene_runner import settle_start_up; "
                 "settle_start_up('slice'); from pipeline.slice import fastlocate, link; "
                 "print(fastlocate.kernels().__name__, link.kernels().__name__, 'numba' in sys.modules)")
    assert out == "locate_kernels_aot link_kernels_aot False"  # a slice run: no numba either
    assert python("import gc; from pipeline.run.scene_runner import settle_start_up; settle_start_up('drum'); "
                  "print(gc.get_freeze_count())") == "0"  # the collector was on: nothing to settle
    out = python("import gc, sys; gc.disable(); from pipeline.run.scene_runner import settle_start_up; "
                 "settle_start_up(None); print(gc.isenabled(), 'pipeline.slice.slice_stage' in sys.modules, "
                 "'pipeline.drum.interfaces' in sys.modules)")
    assert out == "True False False"  # a run reading no frames (an --update of the fits) loads no kernel


def test_a_run_beside_a_forked_decoder_locates_in_one_thread(tmp_path):
    """The child decodes on the other core: a second locating thread would only add CPU."""
    import cv2

    from pipeline.run.scene_runner import locate_threads_for
    from pipeline.frames.readahead import ForkedDecoder, Prefetcher
    from pipeline.frames import open_frames

    for i in range(3):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((6, 8), i, np.uint8))
    with ForkedDecoder(open_frames(tmp_path), ahead=3) as forked:
        assert locate_threads_for(forked) == 1
    with Prefetcher(open_frames(tmp_path)) as threads:
        assert locate_threads_for(threads) == LOCATE_THREADS == 2
    assert locate_threads_for(None) == 2
