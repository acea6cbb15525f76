"""Frame sources: natural sort, bit depths, colour, multipage TIFF, and bad input."""

import cv2
import numpy as np
import pytest
import tifffile

from pipeline.errors import InputError
from pipeline.frames.directory import ImageDirectory
from pipeline.frames.tiff import MultipageTiff
from pipeline.frames.reader import natural_key
from pipeline.frames import open_frames


def test_natural_sort_orders_numbers_by_value(tmp_path):
    for i in (10, 2, 1):
        cv2.imwrite(str(tmp_path / f"f{i}.png"), np.full((4, 5), i, np.uint8))
    src = open_frames(tmp_path)
    assert [p.name for p in src.files] == ["f1.png", "f2.png", "f10.png"]
    assert [int(f[0, 0]) for f in src] == [1, 2, 10]
    assert natural_key("a10b") > natural_key("a9b")


@pytest.mark.parametrize("suffix", [".png", ".tif", ".bmp"])
def test_8_bit_and_colour_become_grey(tmp_path, suffix):
    img = np.zeros((6, 7, 3), np.uint8)
    img[..., 1] = 200  # pure green
    cv2.imwrite(str(tmp_path / f"a{suffix}"), img)
    src = open_frames(tmp_path)
    frame = src.get_frame(0)
    assert frame.shape == (6, 7) and frame.dtype == np.uint8
    assert abs(int(frame[0, 0]) - round(0.587 * 200)) <= 1


def test_16_bit_is_kept(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.full((5, 5), 40000, np.uint16))
    frame = open_frames(tmp_path).get_frame(0)
    assert frame.dtype == np.uint16 and frame[0, 0] == 40000


def test_multipage_tiff_pages_and_stacks(tmp_path):
    stack = np.arange(3 * 4 * 5, dtype=np.uint16).reshape(3, 4, 5)
    with tifffile.TiffWriter(tmp_path / "pages.tif") as tw:
        for page in stack:
            tw.write(page, photometric="minisblack")
    tifffile.imwrite(tmp_path / "stack.tif", stack, photometric="minisblack",
                     planarconfig="separate")  # one page holding the stack
    for name in ("pages.tif", "stack.tif"):
        src = open_frames(tmp_path / name)
        assert isinstance(src, MultipageTiff) and len(src) == 3 and src.shape == (4, 5)
        assert np.array_equal(src.get_frame(2), stack[2])
        assert np.array_equal(np.stack(list(src)), stack)


def test_missing_empty_corrupt_and_mismatched(tmp_path):
    with pytest.raises(InputError, match="not found"):
        open_frames(tmp_path / "nope")
    with pytest.raises(InputError, match="no image files"):
        ImageDirectory(tmp_path)
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((5, 5), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((6, 5), np.uint8))
    (tmp_path / "c.png").write_bytes(b"not a png")
    src = open_frames(tmp_path)
    with pytest.raises(InputError, match="b.png.*differs"):
        src.get_frame(1)
    with pytest.raises(InputError, match="c.png.*not a readable image"):
        src.get_frame(2)


def test_read_ahead_serves_the_same_frames_in_any_order(tmp_path):
    from pipeline.frames.readahead import ReadAhead

    for i in range(12):
        cv2.imwrite(str(tmp_path / f"f{i:02d}.png"), np.full((4, 5), 10 * i, np.uint8))
    src = open_frames(tmp_path)
    with ReadAhead(src, ahead=3, workers=2) as ra:
        assert len(ra) == 12 and ra.shape == (4, 5)
        order = list(range(5)) + [0, 1] + list(range(5, 12)) + [3]  # in order, back, on again, back
        assert [int(ra.get_frame(i)[0, 0]) for i in order] == [10 * i for i in order]


def test_read_ahead_replays_the_frames_it_keeps_without_decoding_them_again():
    from pipeline.frames.readahead import ReadAhead

    src = CountingSource(10)
    ra = ReadAhead(src, ahead=2, workers=1, stream=iter([src.get_frame(i) for i in range(10)]), replay=4)
    src.decoded.clear()  # the stream above stands for frames decoded elsewhere (started early)
    assert [int(ra.get_frame(i)[0, 0]) for i in range(6)] == list(range(6))
    assert [int(ra.get_frame(i)[0, 0]) for i in (2, 3, 4, 5)] == [2, 3, 4, 5]  # the last 4: kept
    assert src.decoded == []
    assert int(ra.get_frame(1)[0, 0]) == 1 and src.decoded == [1]  # older than that: decoded again
    assert [int(ra.get_frame(i)[0, 0]) for i in (6, 7)] == [6, 7]  # the stream goes on


class CountingSource:
    """An in-memory source that records which frames were decoded (get_frame called)."""

    def __init__(self, n, shape=(4, 5), bad=()):
        self.n, self.shape, self.dtype, self.bad = n, shape, np.dtype(np.uint8), set(bad)
        self.decoded = []

    def __len__(self):
        return self.n

    def get_frame(self, i):
        self.decoded.append(i)
        if i in self.bad:
            raise InputError(f"frame {i}: not a readable image")
        return np.full(self.shape, i % 256, np.uint8)


def test_prefetcher_yields_every_frame_in_order_and_none_for_frames_not_wanted():
    from pipeline.frames.readahead import Prefetcher

    src = CountingSource(30)
    wanted = np.arange(30) % 3 != 1
    with Prefetcher(src, ahead=4, workers=2, wanted=wanted) as frames:
        got = list(frames)
    assert [None if f is None else int(f[0, 0]) for f in got] == [i if wanted[i] else None for i in range(30)]
    assert sorted(src.decoded) == list(np.flatnonzero(wanted))  # frames not wanted are never decoded


def test_prefetcher_decodes_before_it_is_read_but_never_more_than_ahead():
    import time

    from pipeline.frames.readahead import Prefetcher

    src = CountingSource(50)
    with Prefetcher(src, ahead=6, workers=2) as frames:
        time.sleep(0.2)  # nothing read yet: the first `ahead` frames are decoded meanwhile, no more
        assert sorted(src.decoded) == list(range(6))
        first = [int(next(frames)[0, 0]) for _ in range(10)]
        time.sleep(0.2)
        assert first == list(range(10)) and max(src.decoded) < 10 + 6


def test_prefetcher_set_wanted_later_drops_frames_already_decoded():
    import time

    from pipeline.frames.readahead import Prefetcher

    src = CountingSource(20)
    with Prefetcher(src, ahead=20, workers=1) as frames:
        time.sleep(0.2)  # all 20 decoded
        frames.set_wanted(np.arange(20) >= 10)
        got = list(frames)
    assert got[:10] == [None] * 10 and [int(f[0, 0]) for f in got[10:]] == list(range(10, 20))


def test_prefetcher_raises_a_frame_error_at_that_frame_and_close_stops_decoding():
    from pipeline.frames.readahead import Prefetcher

    src = CountingSource(40, bad={5})
    frames = Prefetcher(src, ahead=3, workers=1)
    assert [int(next(frames)[0, 0]) for _ in range(5)] == list(range(5))
    with pytest.raises(InputError, match="frame 5"):
        next(frames)
    frames.close()
    n = len(src.decoded)
    assert n <= 5 + 1 + 3 and len(src.decoded) == n and list(frames) == []


def test_frames_ahead_holds_the_budget_and_at_most_the_movie():
    from pipeline.frames.readahead import frames_ahead

    src = CountingSource(5000, shape=(1024, 1024))  # 1 MiB frames
    assert frames_ahead(src, budget_mb=64) == 64
    assert frames_ahead(src, budget_mb=0.5) == 8  # at least a few frames whatever the budget
    assert frames_ahead(CountingSource(12), budget_mb=64) == 12


def png_directory(folder, n, shape=(6, 7)):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        cv2.imwrite(str(folder / f"f{i:03d}.png"), np.full(shape, 3 * i, np.uint8))
    return open_frames(folder)


def test_prefetcher_serves_image_files_in_order_and_raises_a_bad_file_at_its_frame(tmp_path):
    from pipeline.frames.readahead import Prefetcher

    src = png_directory(tmp_path, 8)
    cv2.imwrite(str(tmp_path / "f003.png"), np.full((6, 7), 40000, np.uint16))  # another dtype: read as it is
    (tmp_path / "f005.png").write_bytes(b"\x89PNG garbage")
    with Prefetcher(src, ahead=3, workers=2) as frames:
        first = [next(frames) for _ in range(5)]
        assert [int(f[0, 0]) for f in first] == [0, 3, 6, 40000, 12] and first[3].dtype == np.uint16
        with pytest.raises(InputError, match="f005.png.*not a readable image"):
            next(frames)


def test_prefetcher_holds_at_most_ahead_frames_however_long_the_movie():
    import threading
    import time

    from pipeline.frames.readahead import Prefetcher

    src = CountingSource(400)
    ahead, read, most = 5, 0, 0
    with Prefetcher(src, ahead=ahead, workers=2) as frames:
        for k, frame in enumerate(frames):
            assert int(frame[0, 0]) == k % 256
            read += 1
            if k % 50 == 0:
                time.sleep(0.02)  # a slow consumer: the decoders get ahead as far as they may
            most = max(most, len(src.decoded) - read)
    assert read == 400 and most <= ahead
    assert threading.active_count() < 10  # the decoding threads are not multiplied per frame
