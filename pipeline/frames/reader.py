"""The frame-reader protocol every format implements, and what the readers share.

Every source has ``len(src)``, ``src.shape`` (rows, cols), ``src.dtype``, ``src.get_frame(i)``
(a 2-D greyscale array) and iterates over its frames in order.  ``src.fps`` is the frame rate the
file carries, or None; ``src.name(i)`` names frame ``i`` for error messages.  Pixel coordinates
follow OpenCV and trackpy: the centre of the top-left pixel is (0, 0), ``x`` is the column and
``y`` the row.
"""
from __future__ import annotations

import re
from typing import Iterator, Protocol

import cv2
import numpy as np

IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".bmp"}


class FrameSource(Protocol):
    """The reader protocol every frame format implements."""

    shape: tuple[int, int]
    dtype: np.dtype
    fps: float | None

    def __len__(self) -> int: ...

    def get_frame(self, i: int) -> np.ndarray: ...

    def name(self, i: int) -> str: ...

    def __iter__(self) -> Iterator[np.ndarray]: ...


class FrameReader:
    """What every reader shares: iteration through ``get_frame`` and use as a context manager.

    A reader subclasses this and implements ``__len__`` and ``get_frame(i)`` (and ``close`` when it
    holds a file open); ``name(i)`` defaults to frame i of the one file at ``self.path``.
    """

    def name(self, i: int) -> str:
        """What to call frame ``i`` in messages."""
        return f"{self.path}[frame {i}]"

    def __iter__(self) -> Iterator[np.ndarray]:
        for i in range(len(self)):
            yield self.get_frame(i)

    def close(self) -> None:
        """Release the file (nothing to do for readers that open files per frame)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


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
