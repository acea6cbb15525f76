"""Phantom .cine reader: a minimal valid cine written here, with known pixels, rate and time stamps.

The writer follows the documented layout of a cine file (little-endian, packed structures):
CINEFILEHEADER (44 bytes), BITMAPINFOHEADER (40 bytes), the SETUP block (the offsets of the
fields we set are those of Vision Research's SETUP structure of software version 702, 7240 bytes),
tagged blocks (1002: TIME64 time stamps, 1003: exposures), the array of image offsets, and per
image an annotation (its size, then the image size) followed by the pixels, bottom row first.
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest

from pipeline.frames.cine import CineFile
from pipeline.errors import InputError
from pipeline.frames import open_frames

SETUP_LENGTH = 7240
SETUP_OFFSETS = {"mark": (140, "2s"), "length": (142, "H"), "im_width": (737, "H"), "im_height": (739, "H"),
                 "frame_rate": (768, "I"), "software_version": (800, "I"), "cfa": (808, "I"),
                 "real_bpp": (896, "I")}
TRIGGER_S = 1_700_000_000  # whole seconds of the trigger (Unix time)
TRIGGER_FRAC = 0.25


def time64(t_s: float) -> int:
    """TIME64 of TRIGGER_S + t_s (t_s small: no Unix time in a double): whole seconds in the high
    32 bits, the fraction in units of 2^-32 s in the low ones."""
    whole = int(np.floor(t_s))
    return ((TRIGGER_S + whole) << 32) | int(round((t_s - whole) * 2 ** 32))


def write_cine(path: Path, frames: np.ndarray, fps: int, first_image_no: int = -3, compression: int = 0,
               tagged: bool = True) -> np.ndarray:
    """Write ``frames`` (n, rows, cols; uint8 or uint16) as a cine file; return the frame times to the trigger."""
    n, rows, cols = frames.shape
    bits = 8 * frames.dtype.itemsize
    image_size = rows * cols * frames.dtype.itemsize
    times = (first_image_no + np.arange(n)) / fps + 1e-6 * np.arange(n) ** 2 / n  # a little jitter: not i/fps
    setup = bytearray(SETUP_LENGTH)
    for name, value in {"mark": b"ST", "length": SETUP_LENGTH, "im_width": cols, "im_height": rows,
                        "frame_rate": fps, "software_version": 702, "cfa": 0, "real_bpp": bits}.items():
        off, fmt = SETUP_OFFSETS[name]
        struct.pack_into("<" + fmt, setup, off, value)
    blocks = b""
    if tagged:
        stamps = [time64(TRIGGER_FRAC + t) for t in times]
        blocks += struct.pack("<IHH", 8 + 8 * n, 1002, 1) + struct.pack(f"<{n}Q", *stamps)
        blocks += struct.pack("<IHH", 8 + 4 * n, 1003, 0) + struct.pack(f"<{n}I", *[2 ** 22] * n)
    off_setup = 44 + 40
    off_offsets = off_setup + SETUP_LENGTH + len(blocks)
    first_image = off_offsets + 8 * n
    locations = [first_image + i * (8 + image_size) for i in range(n)]
    header = struct.pack("<2sHHHiIiIIIIQ", b"CI", 44, compression, 1, first_image_no, n, first_image_no, n,
                         44, off_setup, off_offsets, time64(TRIGGER_FRAC))
    bitmap = struct.pack("<IiiHHIIiiII", 40, cols, rows, 1, bits, 0, image_size, 0, 0, 0, 0)
    with open(path, "wb") as fh:
        fh.write(header + bitmap + bytes(setup) + blocks + struct.pack(f"<{n}q", *locations))
        for img in frames:
            fh.write(struct.pack("<II", 8, image_size))
            fh.write(np.ascontiguousarray(img[::-1]).astype(img.dtype.newbyteorder("<")).tobytes())
    return times


def movie(dtype, n=6, rows=5, cols=7, seed=1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(0, np.iinfo(dtype).max, (n, rows, cols), endpoint=True).astype(dtype)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16])
def test_pixels_count_rate_and_time_stamps(tmp_path, dtype):
    frames = movie(dtype)
    path = tmp_path / "m.cine"
    times = write_cine(path, frames, fps=2000)
    src = open_frames(path)
    assert isinstance(src, CineFile)
    assert len(src) == 6 and src.shape == (5, 7) and src.dtype == dtype
    assert src.fps == 2000.0 and src.first_image_no == -3
    for i in (0, 3, 5, 1):  # random access
        np.testing.assert_array_equal(src.get_frame(i), frames[i])
    np.testing.assert_array_equal(np.stack(list(src)), frames)
    # 2^-32 s quantisation of the stamps, not the 2e-7 s of a Unix time in a double
    np.testing.assert_allclose(src.timestamps_s, times, rtol=0, atol=1e-9)
    assert "m.cine[frame 2]" in src.name(2)
    with pytest.raises(IndexError):
        src.get_frame(6)
    src.close()


def test_not_a_cine_truncated_compressed_or_without_stamps(tmp_path):
    bad = tmp_path / "bad.cine"
    bad.write_bytes(b"RIFF" + bytes(100))
    with pytest.raises(InputError, match=r"bad\.cine: not a Phantom cine"):
        open_frames(bad)
    frames = movie(np.uint8)
    good = tmp_path / "good.cine"
    write_cine(good, frames, fps=1000)
    cut = tmp_path / "cut.cine"
    cut.write_bytes(good.read_bytes()[:-20])
    with pytest.raises(InputError, match=r"cut\.cine: truncated"):
        CineFile(cut)
    head = tmp_path / "head.cine"
    head.write_bytes(good.read_bytes()[:30])
    with pytest.raises(InputError, match=r"head\.cine: not a Phantom cine"):
        CineFile(head)
    comp = tmp_path / "comp.cine"
    write_cine(comp, frames, fps=1000, compression=1)
    with pytest.raises(InputError, match=r"comp\.cine: compressed"):
        CineFile(comp)
    old = tmp_path / "old.cine"
    write_cine(old, frames, fps=1000, tagged=False)
    with pytest.raises(InputError, match=r"old\.cine: .*time-stamp"):
        CineFile(old)
    with pytest.raises(InputError, match="not found"):
        open_frames(tmp_path / "missing.cine")
