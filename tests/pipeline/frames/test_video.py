"""AVI reader: movies written here with cv2.VideoWriter (lossless FFV1: exact pixels; MJPG: close)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from pipeline.run.scene_runner import frame_stream
from pipeline.frames.video import AviFile
from pipeline.errors import InputError
from pipeline.frames import open_frames


def write_avi(path: Path, frames: list[np.ndarray], fps: float, codec: str = "FFV1") -> Path:
    rows, cols = frames[0].shape[:2]
    colour = frames[0].ndim == 3
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, (cols, rows), isColor=colour)
    assert w.isOpened(), f"OpenCV cannot write {codec}"
    for f in frames:
        w.write(f)
    w.release()
    return path


def grey_movie(n=30, rows=24, cols=32, seed=5) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (rows, cols), dtype=np.uint8) for _ in range(n)]


def test_lossless_pixels_count_rate_times_and_access_order(tmp_path):
    frames = grey_movie()
    src = open_frames(write_avi(tmp_path / "m.avi", frames, fps=250.0))
    assert isinstance(src, AviFile)
    assert len(src) == 30 and src.shape == (24, 32) and src.dtype == np.uint8
    assert src.fps == 250.0
    np.testing.assert_allclose(src.timestamps_s, np.arange(30) / 250.0, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(np.stack(list(src)), np.stack(frames))
    # forward jumps decode through, backward steps re-open: every frame is the right one
    for i in (7, 3, 3, 29, 0, 5, 4):
        np.testing.assert_array_equal(src.get_frame(i), frames[i], err_msg=f"frame {i}")
    # the pipeline's prefetching stream (a decoding thread from 24 frames on) sees the same movie
    np.testing.assert_array_equal(np.stack(list(frame_stream(src, False, "t"))), np.stack(frames))
    with pytest.raises(IndexError):
        src.get_frame(30)
    src.close()


def test_colour_and_lossy_movies_are_read_as_grey(tmp_path):
    grey = grey_movie(n=4, rows=32, cols=48)
    bgr = [cv2.merge([g, (g // 2).astype(np.uint8), (255 - g).astype(np.uint8)]) for g in grey]
    src = open_frames(write_avi(tmp_path / "c.avi", bgr, fps=30.0))
    for i, f in enumerate(bgr):
        np.testing.assert_array_equal(src.get_frame(i), cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    # a smooth image through MJPG: within a few grey levels
    yy, xx = np.mgrid[0:48, 0:64]
    smooth = [(127 + 100 * np.sin(xx / 9.0 + k) * np.cos(yy / 7.0)).astype(np.uint8) for k in range(3)]
    lossy = open_frames(write_avi(tmp_path / "j.avi", smooth, fps=1000.0, codec="MJPG"))
    assert len(lossy) == 3 and lossy.fps == 1000.0
    for i, f in enumerate(smooth):
        err = lossy.get_frame(i).astype(float) - f
        assert np.sqrt(np.mean(err ** 2)) < 3.0


def test_bad_files_name_the_file(tmp_path):
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"RIFF" + bytes(200))
    with pytest.raises(InputError, match=r"junk\.avi: not a readable AVI"):
        open_frames(junk)
    with pytest.raises(InputError, match=r"missing\.avi: frames not found"):
        open_frames(tmp_path / "missing.avi")
    good = write_avi(tmp_path / "good.avi", grey_movie(n=8), fps=100.0)
    cut = tmp_path / "cut.avi"
    cut.write_bytes(good.read_bytes()[: good.stat().st_size * 3 // 4])
    # the header still says 8 frames: the first missing one is named (at open if it is frame 0)
    with pytest.raises(InputError, match=r"cut\.avi\[frame \d\]: unreadable frame .*truncated"):
        list(open_frames(cut))


def test_other_suffixes_are_refused_by_name(tmp_path):
    other = tmp_path / "movie.xyz"
    other.write_bytes(bytes(64))
    with pytest.raises(InputError, match=r"movie\.xyz: unsupported frame source .*\.cine.*\.mraw.*\.avi.*\.mp4"):
        open_frames(other)
