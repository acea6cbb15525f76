"""Phantom ``.cine`` movies (Vision Research high-speed cameras), read through pims.

The cine file is parsed by :class:`pims.Cine` (the maintained reader of the soft-matter project:
pip extra ``drumflow[cine]``).  This module puts it behind the reader protocol of
:mod:`pipeline.frames.reader` and adds what the analysis needs from the file:

* ``fps``: the recording rate the camera stored in its SETUP block (Hz);
* ``timestamps_s``: each frame's time relative to the trigger (s), from the file's tagged
  time-stamp block (difference of two TIME64 stamps: whole seconds exactly, then the 2^-32 s
  fractions, so the times keep their ~1e-10 s resolution instead of the ~2e-7 s of a double
  holding a Unix time).

Supported: uncompressed monochrome files, 8 or 16 bits per pixel (10- and 12-bit packed are
unpacked by pims), and interpolated colour files (converted to grey, same dtype).  Compressed or
raw (un-interpolated Bayer) files are refused with an :class:`~pipeline.errors.InputError`, as is a
file that is not a cine (no ``CI`` magic), a truncated file, or one without the time-stamp block.
"""
from __future__ import annotations

import struct
import threading
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import InputError
from pipeline.frames.reader import FrameReader

MAGIC = b"CI"
HEADER = struct.Struct("<2sHHHiIiIIIIQ")  # CINEFILEHEADER, 44 bytes
BITMAP = struct.Struct("<IiiHHIIiiII")    # BITMAPINFOHEADER, 40 bytes


def read_file_header(path: Path) -> dict:
    """The CINEFILEHEADER and BITMAPINFOHEADER fields this reader checks before handing the file to pims.

    Raises
    ------
    InputError
        Not a cine file, a header cut short, or sections that lie beyond the end of the file.
    """
    size = path.stat().st_size
    with open(path, "rb") as fh:
        raw = fh.read(HEADER.size)
        if len(raw) < HEADER.size or raw[:2] != MAGIC:
            raise InputError(f"{path}: not a Phantom cine file (no 'CI' header)")
        (_, _, compression, _, _, _, first_image_no, image_count, off_image_header, off_setup,
         off_image_offsets, _) = HEADER.unpack(raw)
        fh.seek(off_image_header)
        bmp = fh.read(BITMAP.size)
    if len(bmp) < BITMAP.size:
        raise InputError(f"{path}: truncated cine file (no image header)")
    _, width, height, _, bit_count, _, image_size, *_ = BITMAP.unpack(bmp)
    if image_count == 0:
        raise InputError(f"{path}: the cine file holds no images")
    if width <= 0 or height == 0:
        raise InputError(f"{path}: cine image size {width}x{height} is not valid")
    if off_image_offsets + 8 * image_count > size or off_setup >= size:
        raise InputError(f"{path}: truncated cine file (its header points beyond the end of the file)")
    return {"compression": compression, "first_image_no": first_image_no, "image_count": image_count,
            "width": width, "height": abs(height), "bit_count": bit_count, "image_size": image_size,
            "off_image_offsets": off_image_offsets, "file_size": size}


def times_to_trigger(stamps: list, trigger: dict) -> np.ndarray:
    """Frame times relative to the trigger (s) from pims' (datetime, fraction) pairs.

    The whole seconds are differenced as integers and the fractions separately, so the result
    keeps the file's 2^-32 s resolution.
    """
    t0 = int(round(trigger["datetime"].timestamp()))
    whole = np.array([int(round(dt.timestamp())) - t0 for dt, _ in stamps], dtype=np.float64)
    frac = np.array([f for _, f in stamps], dtype=np.float64) - float(trigger["second_fraction"])
    return whole + frac


class CineFile(FrameReader):
    """A Phantom ``.cine`` movie as a frame source.

    Parameters
    ----------
    path : str or Path
        The cine file.

    Attributes
    ----------
    shape : (rows, cols)
    dtype : numpy dtype of the frames (uint8 or uint16)
    fps : float or None
        Recording rate stored in the file (Hz).
    timestamps_s : (n,) float64 array
        Frame times relative to the trigger (s).
    first_image_no : int
        Number of the first frame stored, relative to the trigger (may be negative).
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise InputError(f"{self.path}: cine file not found")
        head = read_file_header(self.path)
        if head["compression"] != 0:
            raise InputError(f"{self.path}: compressed or raw (un-interpolated) cine files are not supported "
                             f"(compression = {head['compression']}); save the movie uncompressed")
        try:
            from pims import Cine
        except ImportError:
            raise InputError(f"{self.path}: reading Phantom .cine files needs pims "
                             "(pip install 'drumflow[cine]')") from None
        try:
            self._cine = Cine(str(self.path))
            stamps, trigger = self._cine.frame_time_stamps, self._cine.trigger_time
            locations = np.asarray(self._cine.image_locations, dtype=np.int64)
        except (TypeError, KeyError, AttributeError):
            raise InputError(f"{self.path}: the cine file has no frame time-stamp block "
                             "(files from Phantom software older than ~2003 are not supported)") from None
        except Exception as exc:  # pims raises struct.error, ValueError, OSError on a damaged file
            raise InputError(f"{self.path}: not a readable cine file ({exc})") from None
        n = len(self._cine)
        if len(stamps) < n or len(locations) < n:
            raise InputError(f"{self.path}: the cine file has {len(stamps)} time stamps and {len(locations)} "
                             f"image offsets for {n} images")
        if locations.min() < 0 or locations.max() + 8 + head["image_size"] > head["file_size"]:
            raise InputError(f"{self.path}: truncated cine file (an image lies beyond the end of the file)")
        self._n = n
        self._lock = threading.Lock()
        self.first_image_no = int(head["first_image_no"])
        rate = float(self._cine.frame_rate)
        self.fps = rate if rate > 0 else None
        self.timestamps_s = times_to_trigger(stamps[:n], trigger)
        first = self.get_frame(0)
        self.shape = first.shape
        self.dtype = first.dtype

    def __len__(self) -> int:
        return self._n

    def get_frame(self, i: int) -> np.ndarray:
        """Frame ``i`` (0-based, in file order) as a 2-D grey array, top row first."""
        if not 0 <= i < self._n:
            raise IndexError(f"frame {i} out of range (0..{self._n - 1})")
        try:
            with self._lock:
                img = np.asarray(self._cine.get_frame(i))
        except Exception as exc:  # a short read or an undocumented layout
            raise InputError(f"{self.name(i)}: unreadable frame ({exc})") from None
        if img.ndim == 3 and img.shape[2] == 3:
            img = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)
        if img.ndim != 2:
            raise InputError(f"{self.name(i)}: unsupported cine image layout {img.shape}")
        return np.ascontiguousarray(img)


    def close(self) -> None:
        self._cine.close()

