"""Frames already in memory or in another library: a numpy stack, or a pims-style sequence.

:class:`ArrayFrames` puts an (n, rows, cols) or (n, rows, cols, 3) array (a stack the caller
rendered, loaded or memory-mapped) behind the reader protocol of :mod:`pipeline.frames.reader`;
:class:`SequenceFrames` does the same for anything with ``__len__`` and ``__getitem__`` returning
2-D or 3-D arrays (a pims reader, a list of frames).  Colour frames are RGB, as numpy, pims and
imageio give them, and are converted to grey (ITU-R 601 weights, same dtype for uint8, uint16 and
float32).
"""
from __future__ import annotations

import cv2
import numpy as np

from pipeline.errors import InputError
from pipeline.frames.reader import FrameReader


def rgb_to_grey(img: np.ndarray, what: str = "frame") -> np.ndarray:
    """A (rows, cols) grey frame from a (rows, cols), (rows, cols, 1), RGB or RGBA array.

    uint8, uint16 and float32 frames keep their dtype; other dtypes become float32.
    """
    img = np.asarray(img)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 2:
        return img if img.dtype in (np.uint8, np.uint16, np.float32) else img.astype(np.float32)
    if img.ndim == 3 and img.shape[2] in (3, 4):
        if img.dtype not in (np.uint8, np.uint16, np.float32):
            img = img.astype(np.float32)
        code = cv2.COLOR_RGB2GRAY if img.shape[2] == 3 else cv2.COLOR_RGBA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(img), code)
    raise InputError(f"{what}: unsupported frame layout {img.shape} (expected (rows, cols) or (rows, cols, 3))")


class ArrayFrames(FrameReader):
    """A numpy stack of frames as a frame source (no copy for grey uint8, uint16 or float32).

    Parameters
    ----------
    frames : array_like
        (n, rows, cols) grey or (n, rows, cols, 3) RGB frames; a single (rows, cols) frame is a
        stack of one.
    fps : float, optional
        The frame rate (Hz), if known.
    timestamps : (n,) array_like, optional
        The frame times (s), if known.

    Examples
    --------
    >>> import numpy as np
    >>> from pipeline.frames.array import ArrayFrames
    >>> src = ArrayFrames(np.zeros((3, 8, 10, 3), np.uint8), fps=500.0)
    >>> len(src), src.frame_shape, src.dtype, src.frame_rate
    (3, (8, 10), dtype('uint8'), 500.0)
    """

    def __init__(self, frames, fps: float | None = None, timestamps=None):
        arr = np.asarray(frames)
        if arr.ndim == 2:
            arr = arr[None]
        colour = arr.ndim == 4 and arr.shape[-1] in (1, 3, 4)
        if not (arr.ndim == 3 or colour) or arr.shape[0] == 0:
            raise InputError(f"frames array of shape {arr.shape}: expected (n, rows, cols) or (n, rows, cols, 3)")
        self._arr = arr
        self.path = None
        first = self.get_frame(0)
        self.shape = first.shape
        self.dtype = first.dtype
        self.fps = float(fps) if fps else None
        self.timestamps_s = None if timestamps is None else np.asarray(timestamps, np.float64)
        if self.timestamps_s is not None and self.timestamps_s.shape != (len(arr),):
            raise InputError(f"{len(self.timestamps_s)} timestamps for {len(arr)} frames")

    def __len__(self) -> int:
        return self._arr.shape[0]

    def name(self, i: int) -> str:
        return f"frames array[{i}]"

    def get_frame(self, i: int) -> np.ndarray:
        return rgb_to_grey(self._arr[i], self.name(i))


class SequenceFrames(FrameReader):
    """A pims reader (or any sequence of 2-D or 3-D arrays) as a frame source, read lazily.

    ``frame_rate`` is the sequence's own ``frame_rate`` attribute when it has one (pims' camera
    readers do), else None.

    Parameters
    ----------
    seq : sequence
        Anything with ``__len__`` and ``__getitem__(i)`` returning a (rows, cols) grey or
        (rows, cols, 3) RGB frame.

    Examples
    --------
    >>> import numpy as np
    >>> from pipeline.frames.array import SequenceFrames
    >>> src = SequenceFrames([np.full((4, 6), k, np.uint16) for k in range(5)])
    >>> len(src), src.frame_shape, int(src[-1][0, 0])
    (5, (4, 6), 4)
    """

    def __init__(self, seq):
        if not (hasattr(seq, "__len__") and hasattr(seq, "__getitem__")):
            raise InputError(f"{type(seq).__name__}: not a sequence of frames (needs __len__ and __getitem__)")
        if len(seq) == 0:
            raise InputError(f"{type(seq).__name__}: the sequence holds no frames")
        self._seq = seq
        self.path = None
        first = self.get_frame(0)
        self.shape = first.shape
        self.dtype = first.dtype
        rate = getattr(seq, "frame_rate", None)
        try:
            self.fps = float(rate) if rate and float(rate) > 0 else None
        except (TypeError, ValueError):
            self.fps = None

    def __len__(self) -> int:
        return len(self._seq)

    def name(self, i: int) -> str:
        return f"{type(self._seq).__name__}[{i}]"

    def get_frame(self, i: int) -> np.ndarray:
        img = rgb_to_grey(np.asarray(self._seq[i]), self.name(i))
        if hasattr(self, "shape") and img.shape != self.shape:
            raise InputError(f"{self.name(i)}: frame size {img.shape[1]}x{img.shape[0]} differs from the first frame's")
        return img
