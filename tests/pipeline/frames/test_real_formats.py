"""What real camera frames carry: .mp4 through OpenCV's FFmpeg (a real movie, tests/data/colloids),
12-bit data in 16-bit containers, 16-bit TIFF stacks, RGBA frames, and frame-time files."""
from pathlib import Path

import cv2
import numpy as np
import pytest
import tifffile

import pipeline
from pipeline.frames import open_frames
from pipeline.slice.prepare import effective_bit_depth
from synthetic.spots import draw_spots

COLLOIDS = Path(__file__).resolve().parents[2] / "data" / "colloids" / "colloids.mp4"


def test_real_mp4_reads_every_frame_in_any_order():
    # truth: OpenCV's own decoding of the same file, turned grey with its BGR weights
    src = open_frames(COLLOIDS)
    assert len(src) == 51 and src.frame_shape == (302, 324) and src.dtype == np.uint8
    assert src.frame_rate == pytest.approx(50.0)
    np.testing.assert_allclose(src.timestamps, np.arange(51) / 50.0)
    cap = cv2.VideoCapture(str(COLLOIDS), cv2.CAP_FFMPEG)
    ref = []
    while True:
        ok, img = cap.read()
        if not ok:
            break
        ref.append(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    cap.release()
    assert len(ref) == 51
    for i in (0, 30, 10, 50, 49):  # backwards steps re-open the file
        assert np.array_equal(src[i], ref[i])
    assert sum(1 for _ in src[::10]) == 6
    src.close()


def spots_frame(scale: float, dtype) -> np.ndarray:
    x = np.array([12.3, 30.7, 47.1])
    y = np.array([10.6, 25.2, 18.9])
    img = 10 + draw_spots((36, 60), x, y, np.full(3, 200.0), np.full(3, 1.3))
    return np.rint(img * scale).astype(dtype)


def test_12_bit_frames_in_16_bit_containers_keep_their_levels_and_locate_as_8_bit(tmp_path):
    # truth: the same spots drawn at 8 bits and at 12 bits (x 16): the same centres; no 8-bit
    # threshold is assumed
    f8, f12 = spots_frame(1.0, np.uint8), spots_frame(16.0, np.uint16)
    for k in range(3):
        cv2.imwrite(str(tmp_path / f"f{k}.png"), f12)
    src = open_frames(tmp_path)
    assert src.dtype == np.uint16 and int(src[0].max()) == int(f12.max()) and f12.max() > 255
    assert effective_bit_depth(np.stack(list(src))) == 12
    a, b = pipeline.locate(f8, 5), pipeline.locate(src[0], 5)
    assert len(a) == len(b) == 3
    np.testing.assert_allclose(b[["x", "y"]].to_numpy(), a[["x", "y"]].to_numpy(), atol=0.02)
    # a multipage 16-bit TIFF of the same frames
    tifffile.imwrite(tmp_path / "stack.tif", np.stack([f12] * 4), photometric="minisblack")
    t = open_frames(tmp_path / "stack.tif")
    assert len(t) == 4 and t.dtype == np.uint16 and np.array_equal(t[3], f12)


def test_rgba_frames_become_grey_once_with_itu_601_weights(tmp_path):
    # truth: grey = 0.299 R + 0.587 G + 0.114 B (alpha ignored), for PNG files and numpy stacks
    rgb = np.zeros((5, 6, 4), np.uint8)
    rgb[..., 0], rgb[..., 1], rgb[..., 2], rgb[..., 3] = 100, 50, 200, 255
    expect = round(0.299 * 100 + 0.587 * 50 + 0.114 * 200)
    cv2.imwrite(str(tmp_path / "a.png"), cv2.cvtColor(rgb, cv2.COLOR_RGBA2BGRA))
    for src in (open_frames(tmp_path), open_frames(np.stack([rgb, rgb])), open_frames([rgb[..., :3]])):
        frame = src[0]
        assert frame.shape == (5, 6) and frame.dtype == np.uint8 and abs(int(frame[0, 0]) - expect) <= 1


def test_prepare_takes_frame_times_from_a_file_or_the_source(tmp_path):
    # truth: the times written
    stack = np.zeros((4, 8, 8), np.uint8)
    (tmp_path / "t.csv").write_text("frame,time_s\n0,0.0\n1,0.001\n2,0.0035\n3,0.004\n")
    ready = pipeline.prepare(stack, timestamps=tmp_path / "t.csv")
    np.testing.assert_array_equal(ready.timestamps, [0.0, 0.001, 0.0035, 0.004])
    assert ready.roi is None and np.array_equal(ready[2], stack[2])  # nothing asked for: frames untouched
    own = pipeline.prepare(pipeline.frames.ArrayFrames(stack, fps=100.0, timestamps=[0, 0.01, 0.02, 0.05]))
    np.testing.assert_array_equal(own.timestamps, [0, 0.01, 0.02, 0.05])
    with pytest.raises(pipeline.errors.InputError, match="4 frame times for 3 frames"):
        pipeline.prepare(stack[:3], timestamps=tmp_path / "t.csv")


@pytest.mark.parametrize("suffix, codec", [(".mov", "FFV1"), (".mkv", "FFV1"), (".mp4", "mp4v")])
def test_other_containers_open_through_ffmpeg(tmp_path, suffix, codec):
    # truth: the frames written (exactly with the lossless FFV1; within a few grey levels with MPEG-4)
    yy, xx = np.mgrid[0:48, 0:64]
    frames = [(127 + 100 * np.sin(xx / 9.0 + k) * np.cos(yy / 7.0)).astype(np.uint8) for k in range(5)]
    path = tmp_path / f"m{suffix}"
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*codec), 100.0, (64, 48), isColor=False)
    if not w.isOpened():
        pytest.skip(f"this OpenCV build cannot write {codec} into {suffix}")
    for f in frames:
        w.write(f)
    w.release()
    src = open_frames(path)
    assert len(src) == 5 and src.frame_shape == (48, 64) and src.frame_rate == pytest.approx(100.0)
    for i in (4, 0, 2):
        err = src[i].astype(float) - frames[i]
        assert np.sqrt(np.mean(err ** 2)) < (0.01 if codec == "FFV1" else 4.0)
    src.close()
