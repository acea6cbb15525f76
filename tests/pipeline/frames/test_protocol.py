"""The frame protocol every source shares: len, indexing (negative too), lazy slices, iteration,
frame_shape, dtype, frame_rate and timestamps, the same for a directory, a TIFF, a .cine, a .mraw,
an AVI and an MP4, a numpy stack and a pims sequence."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

from pipeline.errors import InputError
from pipeline.frames import FrameReader, FrameSubset, open_frames
from pipeline.frames.array import ArrayFrames, SequenceFrames
from pipeline.frames.video import VideoFile

HERE = Path(__file__).parent


def sibling(name: str):
    """A helper module of this folder's tests (the cine and mraw writers)."""
    spec = importlib.util.spec_from_file_location(f"_frames_{name}", HERE / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def movie(n=7, rows=24, cols=32, seed=4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, 256, (n, rows, cols), dtype=np.uint8)


def write_video(path: Path, frames: np.ndarray, fps: float, codec: str) -> Path:
    n, rows, cols = frames.shape
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), fps, (cols, rows), isColor=False)
    assert w.isOpened(), f"OpenCV cannot write {codec} into {path.suffix}"
    for f in frames:
        w.write(f)
    w.release()
    return path


def sources(tmp_path: Path, frames: np.ndarray) -> dict:
    """Every kind of source holding ``frames`` (lossy ones approximately); value: (source, exact, fps)."""
    d = tmp_path / "frames"
    d.mkdir()
    for k, f in enumerate(frames):
        cv2.imwrite(str(d / f"f{k}.png"), f)
    tifffile.imwrite(tmp_path / "m.tif", frames)
    mr = sibling("test_mraw")
    (tmp_path / "m.mraw").write_bytes(mr.mraw_bytes(frames, 8))
    (tmp_path / "m.cih").write_text(mr.cih_text(len(frames), *frames.shape[1:], 8, 2000))
    sibling("test_cine").write_cine(tmp_path / "m.cine", frames, fps=4000)
    import pims

    return {
        "directory": (open_frames(d), True, None),
        "tiff": (open_frames(tmp_path / "m.tif"), True, None),
        "mraw": (open_frames(tmp_path / "m.mraw"), True, 2000.0),
        "cine": (open_frames(tmp_path / "m.cine"), True, 4000.0),
        "avi": (open_frames(write_video(tmp_path / "m.avi", frames, 250.0, "FFV1")), True, 250.0),
        "mp4": (open_frames(write_video(tmp_path / "m.mp4", frames, 250.0, "mp4v")), False, 250.0),
        "array": (open_frames(frames), True, None),
        "pims": (open_frames(pims.ImageSequence(str(d / "*.png"))), True, None),
    }


def test_every_source_has_the_same_protocol(tmp_path):
    frames = movie()
    n = len(frames)
    for kind, (src, exact, fps) in sources(tmp_path, frames).items():
        assert len(src) == n, kind
        assert src.frame_shape == src.shape == frames.shape[1:], kind
        assert src.dtype == np.uint8, kind
        assert src.frame_rate == src.fps == fps, kind
        stamps = src.timestamps
        assert (stamps is None) == (fps is None), kind
        if stamps is not None:
            assert stamps.shape == (n,) and np.allclose(np.diff(stamps), 1 / fps, rtol=0.01), kind  # the cine writer jitters
        close = (lambda a, b: np.array_equal(a, b)) if exact else \
            (lambda a, b: np.sqrt(np.mean((a.astype(float) - b) ** 2)) < 40)  # mp4v is lossy on noise
        # reading backwards, forwards and by negative index give the same frames
        for i in (3, 0, -1, -n, 5):
            assert src[i].shape == frames.shape[1:] and close(src[i], frames[i]), (kind, i)
        assert all(close(a, b) for a, b in zip(src, frames)), kind
        with pytest.raises(IndexError):
            src[n]
        with pytest.raises(IndexError):
            src[-n - 1]
        sub = src[1:6:2]
        assert isinstance(sub, FrameSubset) and len(sub) == 3 and sub.frame_numbers == [1, 3, 5], kind
        assert sub.frame_shape == src.frame_shape and sub.frame_rate == fps, kind
        assert close(sub[-1], frames[5]) and close(sub[0], frames[1]), kind
        assert [f.shape for f in sub] == [frames.shape[1:]] * 3, kind
        if stamps is not None:
            assert np.array_equal(sub.timestamps, stamps[1:6:2]), kind
        assert sub[1:].frame_numbers == [3, 5] and src[[4, -1]].frame_numbers == [4, n - 1], kind
        assert close(src[::-1][0], frames[-1]), kind
        assert kind in repr(src).lower() or type(src).__name__ in repr(src)


def test_video_containers_go_to_the_video_reader(tmp_path):
    frames = movie(n=12, rows=32, cols=48)
    for suffix, codec in ((".mp4", "mp4v"), (".avi", "MJPG"), (".mkv", "FFV1"), (".mov", "mp4v")):
        path = write_video(tmp_path / f"m{suffix}", frames, 120.0, codec)
        src = open_frames(path)
        assert isinstance(src, VideoFile) and len(src) == 12 and src.frame_rate == 120.0, suffix
        assert src.frame_shape == (32, 48) and np.allclose(src.timestamps, np.arange(12) / 120.0), suffix


def test_unreadable_video_is_named(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(bytes(64))
    with pytest.raises(InputError, match=r"junk\.mp4: not a readable video"):
        open_frames(junk)
    with pytest.raises(InputError, match=r"movie\.xyz: unsupported frame source .*\.mp4"):
        (tmp_path / "movie.xyz").write_bytes(b"x")
        open_frames(tmp_path / "movie.xyz")


def test_array_stacks_grey_and_rgb():
    frames = movie()
    grey = open_frames(frames)
    assert isinstance(grey, ArrayFrames) and grey[2] is not None and np.shares_memory(grey[2], frames)
    rgb = np.repeat(frames[..., None], 3, axis=3)
    src = open_frames(rgb)
    assert src.frame_shape == frames.shape[1:] and np.array_equal(src[4], frames[4])
    one = open_frames(frames[0])
    assert len(one) == 1 and np.array_equal(one[0], frames[0])
    stamped = ArrayFrames(frames, fps=100.0, timestamps=np.arange(7) / 100.0)
    assert stamped.frame_rate == 100.0 and np.array_equal(stamped[2:4].timestamps, [0.02, 0.03])
    for bad in (np.zeros((3, 4, 5, 6)), np.zeros(5), np.zeros((0, 4, 4))):
        with pytest.raises(InputError):
            open_frames(bad)
    with pytest.raises(InputError, match="timestamps"):
        ArrayFrames(frames, timestamps=[0.0, 1.0])


def test_pims_and_plain_sequences(tmp_path):
    import pims

    frames = movie(n=4)
    for k, f in enumerate(frames):
        cv2.imwrite(str(tmp_path / f"a{k}.png"), cv2.cvtColor(f, cv2.COLOR_GRAY2BGR))
    seq = pims.ImageSequence(str(tmp_path / "*.png"))
    src = open_frames(seq)
    assert isinstance(src, SequenceFrames) and len(src) == 4 and src.frame_shape == frames.shape[1:]
    assert all(np.array_equal(a, b) for a, b in zip(src, frames))
    assert np.array_equal(open_frames(list(frames))[-1], frames[-1])
    with pytest.raises(InputError, match="differs"):
        list(open_frames([frames[0], frames[1][:10]]))
    with pytest.raises(InputError, match="no frames"):
        open_frames([])
    with pytest.raises(InputError, match="not a frame source"):
        open_frames(3.5)


def test_a_reader_is_returned_as_is_and_every_reader_is_a_frame_reader(tmp_path):
    src = open_frames(movie())
    assert open_frames(src) is src and isinstance(src, FrameReader)
    with pytest.raises(TypeError):
        src[1.5]
    with src:
        pass
