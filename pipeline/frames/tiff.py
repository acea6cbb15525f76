"""Multipage TIFF files and TIFF image stacks, read lazily through tifffile."""
from __future__ import annotations

import contextlib
import logging
from pathlib import Path

import numpy as np

from pipeline.errors import InputError

from pipeline.frames.reader import FrameReader, check_finite


@contextlib.contextmanager
def quiet_tifffile():
    """Keep tifffile's log messages (a broken page chain, say) off stderr: the reader reports
    what is wrong itself, in one line."""
    logger = logging.getLogger("tifffile")
    level = logger.level
    logger.setLevel(logging.CRITICAL + 1)
    try:
        yield
    finally:
        logger.setLevel(level)


MAX_PAGES = 10 ** 8
"""The longest page chain :func:`page_chain` follows (a loop guard)."""


def page_chain(path: Path) -> tuple[int, str | None]:
    """Follow a TIFF's chain of pages (image file directories) from its header.

    Returns the number of complete pages and, if the chain breaks before its end (a page or the
    offset of the next one beyond the end of the file: a truncated file), what is wrong; None
    when the chain ends properly.  Classic TIFF and BigTIFF, either byte order.
    """
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(16)
        if len(head) < 8 or head[:2] not in (b"II", b"MM"):
            return 0, "not a TIFF header"
        order = "little" if head[:2] == b"II" else "big"
        magic = int.from_bytes(head[2:4], order)
        if magic == 43:
            if len(head) < 16:
                return 0, "truncated header"
            off_size, count_size, entry_size = 8, 8, 20
            offset = int.from_bytes(head[8:16], order)
        elif magic == 42:
            off_size, count_size, entry_size = 4, 2, 12
            offset = int.from_bytes(head[4:8], order)
        else:
            return 0, "not a TIFF header"
        pages, seen = 0, set()
        while offset:
            if offset in seen or pages >= MAX_PAGES:
                return pages, "the chain of pages loops"
            seen.add(offset)
            if offset + count_size > size:
                return pages, "the next page lies beyond the end of the file"
            fh.seek(offset)
            count = int.from_bytes(fh.read(count_size), order)
            end = offset + count_size + count * entry_size
            if end + off_size > size:
                return pages, "the next page is cut short by the end of the file"
            fh.seek(end)
            offset = int.from_bytes(fh.read(off_size), order)
            pages += 1
    return pages, None


class MultipageTiff(FrameReader):
    """A multipage TIFF: one frame per page, or one multi-frame page (an image stack), read lazily.

    A file whose chain of pages breaks before its end, or whose last page's image data is cut
    short (a truncated copy), is refused with the page after which it is unreadable.
    """

    def __init__(self, path: str | Path):
        import tifffile

        self.path = Path(path)
        try:
            with quiet_tifffile():
                self._tif = tifffile.TiffFile(self.path)
                pages = self._tif.pages
                n_pages = len(pages)
                first = pages[0].asarray() if n_pages else None
        except Exception as exc:  # tifffile raises many types for a bad file
            raise InputError(f"{self.path}: not a readable TIFF ({one_line(exc)})") from None
        self._check_complete(n_pages)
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

    def _check_complete(self, n_pages: int) -> None:
        """Refuse a truncated file: a broken page chain, or a last page whose data ends past the file."""
        try:
            complete, fault = page_chain(self.path)
        except OSError as exc:
            raise InputError(f"{self.path}: cannot read the TIFF ({exc.strerror or exc})") from None
        if fault is not None:
            self._release()
            raise InputError(f"{self.path}: the TIFF is truncated or corrupt: unreadable after page {complete} "
                             f"({fault})")
        if n_pages:
            try:
                with quiet_tifffile():
                    last = self._tif.pages[n_pages - 1]
                    ends = [int(o) + int(c) for o, c in zip(last.dataoffsets, last.databytecounts)]
            except Exception as exc:
                self._release()
                raise InputError(f"{self.path}: the TIFF is truncated or corrupt: page {n_pages} is unreadable "
                                 f"({one_line(exc)})") from None
            if ends and max(ends) > self.path.stat().st_size:
                self._release()
                raise InputError(f"{self.path}: the TIFF is truncated: unreadable after page {n_pages - 1} "
                                 f"(the image data of page {n_pages} ends beyond the end of the file)")

    def _release(self) -> None:
        """Close the file of a reader refused while being opened."""
        tif = getattr(self, "_tif", None)
        if tif is not None:
            tif.close()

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
            with quiet_tifffile():
                raw = self._stack[i] if self._stack is not None else self._tif.pages[i].asarray()
            img = self._grey(np.asarray(raw))
        except InputError:
            raise
        except Exception as exc:
            raise InputError(f"{self.name(i)}: unreadable frame ({one_line(exc)})") from None
        if img.shape != self.shape:
            raise InputError(f"{self.name(i)}: frame size {img.shape[1]}x{img.shape[0]} differs from the first frame's")
        check_finite(img, self.name(i))
        return img


def one_line(exc: BaseException) -> str:
    """An exception's message as one line (its first), or its type's name."""
    return (str(exc).strip().splitlines() or [type(exc).__name__])[0]
