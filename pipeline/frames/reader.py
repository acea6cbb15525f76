"""The frame-reader protocol every format implements, and what the readers share.

Every source is a lazy sequence of 2-D greyscale frames, in the conventions of pims:

* ``len(src)``; ``src[i]`` a (rows, cols) array (negative ``i`` counts from the end);
  ``src[a:b:c]`` (or a list of indices) a lazy sub-sequence with the same protocol;
  iteration in order;
* ``src.frame_shape`` (rows, cols) and ``src.dtype``;
* ``src.frame_rate`` (Hz) and ``src.timestamps`` ((n,) frame times, s) where the file has them,
  else None.

The pipeline's own callers use the older names of the same things: ``src.shape``
(= ``frame_shape``), ``src.fps`` (= ``frame_rate``), ``src.timestamps_s`` (= ``timestamps``),
``src.get_frame(i)`` (``i`` in 0..n-1) and ``src.name(i)`` (frame ``i`` for error messages).
Pixel coordinates follow OpenCV and trackpy: the centre of the top-left pixel is (0, 0), ``x`` is
the column and ``y`` the row.
"""
from __future__ import annotations

import operator
import re
from typing import Iterator, Protocol

import cv2
import numpy as np

IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".bmp"}


class FrameSource(Protocol):
    """The reader protocol every frame format implements (see the module docstring).

    Attributes
    ----------
    frame_shape, shape : tuple of int
        (rows, cols) of every frame (px).
    dtype : numpy.dtype
        The frames' dtype (uint8, uint16 or float32).
    frame_rate, fps : float or None
        The frame rate the file carries (Hz), or None.
    timestamps, timestamps_s : (n,) float64 array or None
        The frame times the file carries (s), or None.

    Examples
    --------
    Any reader :func:`pipeline.open_frames` returns has the protocol:

    >>> import numpy as np
    >>> from pipeline.frames import open_frames
    >>> src = open_frames(np.arange(24, dtype=np.uint16).reshape(2, 3, 4))
    >>> len(src), src.frame_shape, src.dtype, src.frame_rate, src.timestamps
    (2, (3, 4), dtype('uint16'), None, None)
    >>> src[-1][0].tolist(), [f.shape for f in src[:1]]
    ([12, 13, 14, 15], [(3, 4)])
    """

    shape: tuple[int, int]
    dtype: np.dtype
    fps: float | None
    timestamps_s: np.ndarray | None

    @property
    def frame_shape(self) -> tuple[int, int]: ...

    @property
    def frame_rate(self) -> float | None: ...

    @property
    def timestamps(self) -> np.ndarray | None: ...

    def __len__(self) -> int: ...

    def __getitem__(self, key): ...

    def get_frame(self, i: int) -> np.ndarray: ...

    def name(self, i: int) -> str: ...

    def __iter__(self) -> Iterator[np.ndarray]: ...


class FrameReader:
    """What every reader shares: indexing, slicing, iteration and use as a context manager.

    A reader subclasses this, sets ``shape``, ``dtype`` and ``fps`` (and ``timestamps_s`` when the
    file has frame times), and implements ``__len__`` and ``get_frame(i)`` for ``i`` in 0..n-1
    (and ``close`` when it holds a file open); ``name(i)`` defaults to frame i of the one file at
    ``self.path``.  This class adds the pims-style protocol on top: ``frame_shape``,
    ``frame_rate``, ``timestamps``, ``src[i]`` (negative indices too) and ``src[a:b:c]`` (a lazy
    :class:`FrameSubset`).

    Examples
    --------
    >>> import numpy as np
    >>> from pipeline.frames import open_frames
    >>> src = open_frames(np.zeros((6, 4, 5), np.uint8))
    >>> len(src), src.frame_shape, src[-1].shape
    (6, (4, 5), (4, 5))
    >>> sub = src[1::2]
    >>> len(sub), sub.frame_numbers
    (3, [1, 3, 5])
    """

    fps: float | None = None
    timestamps_s: np.ndarray | None = None

    @property
    def frame_shape(self) -> tuple[int, int]:
        """(rows, cols) of every frame (px); the same as ``shape``."""
        return tuple(self.shape)

    @property
    def frame_rate(self) -> float | None:
        """The frame rate the file carries (Hz), or None; the same as ``fps``."""
        return self.fps

    @property
    def timestamps(self) -> np.ndarray | None:
        """(n,) frame times the file carries (s), or None; the same as ``timestamps_s``."""
        return self.timestamps_s

    def name(self, i: int) -> str:
        """What to call frame ``i`` in messages."""
        return f"{self.path}[frame {i}]"

    def _index(self, i) -> int:
        n = len(self)
        try:
            k = operator.index(i)
        except TypeError:
            raise TypeError(f"frame indices must be integers, slices or sequences of integers, not {type(i).__name__}") from None
        if k < 0:
            k += n
        if not 0 <= k < n:
            raise IndexError(f"frame {i} out of range for {n} frames")
        return k

    def __getitem__(self, key):
        if isinstance(key, slice):
            return FrameSubset(self, list(range(len(self)))[key])
        if isinstance(key, (list, tuple, np.ndarray)) and not (isinstance(key, np.ndarray) and key.ndim == 0):
            key = np.asarray(key)
            if key.dtype == bool:
                if key.shape != (len(self),):
                    raise IndexError(f"boolean index of shape {key.shape} for {len(self)} frames")
                key = np.flatnonzero(key)
            return FrameSubset(self, [self._index(k) for k in key.tolist()])
        return self.get_frame(self._index(key))

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self.get_frame(i)

    def __repr__(self) -> str:
        rows, cols = self.frame_shape
        rate = f", {self.frame_rate:g} Hz" if self.frame_rate else ""
        where = getattr(self, "path", None)
        return (f"<{type(self).__name__} {len(self)} frames of {rows} x {cols} px, {np.dtype(self.dtype)}{rate}"
                f"{f': {where}' if where is not None else ''}>")

    def close(self) -> None:
        """Release the file (nothing to do for readers that open files per frame)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class FrameSubset(FrameReader):
    """A lazy sub-sequence of another reader (what ``src[a:b:c]`` returns): nothing is read until
    a frame is asked for.

    ``frame_numbers`` are the frames' indices in the parent (what :func:`pipeline.batch` numbers
    them by, as trackpy numbers a sliced pims sequence by ``frame_no``); ``timestamps`` the
    parent's times of those frames.  Closing the subset does not close the parent.
    """

    def __init__(self, parent: FrameReader, indices: list[int]):
        self.parent = parent
        self.indices = [int(i) for i in indices]
        self.shape = parent.shape
        self.dtype = parent.dtype
        self.fps = parent.fps
        stamps = getattr(parent, "timestamps_s", None)
        self.timestamps_s = None if stamps is None else np.asarray(stamps)[self.indices]
        self.path = getattr(parent, "path", None)

    @property
    def frame_numbers(self) -> list[int]:
        """The frames' indices in the outermost parent reader."""
        up = getattr(self.parent, "frame_numbers", None)
        return [up[i] for i in self.indices] if up is not None else list(self.indices)

    def __len__(self) -> int:
        return len(self.indices)

    def get_frame(self, i: int) -> np.ndarray:
        return self.parent.get_frame(self.indices[i])

    def name(self, i: int) -> str:
        return self.parent.name(self.indices[i])


def check_finite(img: np.ndarray, name: str) -> None:
    """Refuse a float frame holding NaN or infinite grey levels, naming it (``name``: its file).

    Examples
    --------
    >>> check_finite(np.array([[0.0, np.nan]], np.float32), "a.tif")
    Traceback (most recent call last):
    ...
    pipeline.errors.InputError: a.tif: 1 pixel(s) with NaN or infinite grey levels (the first at row 0, column 1)
    """
    if img.dtype.kind == "f" and not np.isfinite(img).all():
        from pipeline.errors import InputError

        bad = ~np.isfinite(img)
        r, c = np.argwhere(bad)[0]
        raise InputError(f"{name}: {int(bad.sum())} pixel(s) with NaN or infinite grey levels "
                         f"(the first at row {int(r)}, column {int(c)})")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def png_fault(buf: np.ndarray) -> str | None:
    """What is wrong with the chunk structure of the PNG file ``buf`` (uint8 bytes), or None.

    Checks the signature, that every chunk lies within the file, that the image data's chunks
    (IHDR, IDAT, IEND) carry a correct CRC and that IEND ends it.  A file that fails would make
    libpng print its own warnings to the process's stderr before OpenCV gives up; checked here,
    it is refused in one line instead.  The cost is a CRC over the file (a few percent of its
    decoding).
    """
    import zlib

    data = memoryview(buf).cast("B") if isinstance(buf, np.ndarray) else memoryview(buf)
    n = len(data)
    if n < 8 or bytes(data[:8]) != PNG_SIGNATURE:
        return "no PNG signature"
    pos = 8
    while True:
        if pos + 12 > n:
            return f"truncated at byte {n} (no IEND chunk)"
        length = int.from_bytes(data[pos:pos + 4], "big")
        kind = bytes(data[pos + 4:pos + 8])
        end = pos + 12 + length
        if length > 2 ** 31 - 1 or end > n:
            return f"truncated in a {kind.decode('latin-1')!r} chunk at byte {pos}"
        if kind in (b"IHDR", b"IDAT", b"IEND", b"PLTE"):
            crc = int.from_bytes(data[end - 4:end], "big")
            if zlib.crc32(data[pos + 4:end - 4]) != crc:
                return f"bad CRC in the {kind.decode('latin-1')!r} chunk at byte {pos}"
        if kind == b"IEND":
            return None
        pos = end


def natural_key(name: str) -> list:
    """Sort key that orders ``f2.png`` before ``f10.png``."""
    return [int(tok) if tok.isdigit() else tok.lower() for tok in re.split(r"(\d+)", name)]


def to_grey(img: np.ndarray) -> np.ndarray:
    """Convert an OpenCV image (grey, BGR or BGRA; 8 or 16 bit) to a 2-D grey array of the same dtype."""
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise ValueError(f"unsupported image layout {img.shape}")
