"""Multipage TIFF files and TIFF image stacks, read lazily through tifffile."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import InputError

from pipeline.frames.reader import FrameReader


class MultipageTiff(FrameReader):
    """A multipage TIFF: one frame per page, or one multi-frame page (an image stack), read lazily."""

    def __init__(self, path: str | Path):
        import tifffile

        self.path = Path(path)
        try:
            self._tif = tifffile.TiffFile(self.path)
            pages = self._tif.pages
            first = pages[0].asarray() if len(pages) else None
        except Exception as exc:  # tifffile raises many types for a bad file
            raise InputError(f"{self.path}: not a readable TIFF ({exc})") from None
        if first is None:
            raise InputError(f"{self.path}: the TIFF has no pages")
        self._stack = None
        colour = first.ndim == 3 and first.shape[-1] in (3, 4)
        if first.ndim == 4 or (first.ndim == 3 and not colour):
            # a single page holding the whole stack: map it (uncompressed) or read it once
            try:
                self._stack = tifffile.memmap(self.path, mode="r")
            except Exception:
                self._stack = first
            self._n = self._stack.shape[0]
            first = self._stack[0]
        else:
            self._n = len(pages)
        first = self._grey(np.asarray(first))
        self.shape = first.shape
        self.dtype = first.dtype
        self.fps = None

    def _grey(self, img: np.ndarray) -> np.ndarray:
        if img.ndim == 3 and img.shape[-1] in (3, 4):
            return img[..., :3].astype(np.float32) @ np.array([0.299, 0.587, 0.114], np.float32)
        if img.ndim != 2:
            raise InputError(f"{self.path}: unsupported page layout {img.shape}")
        return img

    def __len__(self) -> int:
        return self._n

    def get_frame(self, i: int) -> np.ndarray:
        try:
            raw = self._stack[i] if self._stack is not None else self._tif.pages[i].asarray()
            img = self._grey(np.asarray(raw))
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{self.name(i)}: unreadable frame ({exc})") from None
        if img.shape != self.shape:
            raise InputError(f"{self.name(i)}: frame size {img.shape[1]}x{img.shape[0]} differs from the first frame's")
        return img
