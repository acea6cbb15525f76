"""Decoding ahead: frames decoded in the background while the analysis works on earlier ones.

:class:`Prefetcher` decodes a source's frames in background threads, at most a budget of frames
ahead (:func:`frames_ahead`); :class:`ReadAhead` serves ``get_frame`` in order.
"""
from __future__ import annotations

from typing import Iterator

import numpy as np

from pipeline.frames.directory import ImageDirectory
from pipeline.frames.reader import FrameReader, FrameSource


# Decoded frames held ahead of the analysis at most: enough to keep decoding through a run's start-up
# (imports, loading the kernels from numba's cache), small enough that memory does not depend on the
# movie's length.
AHEAD_BUDGET_MB = 48


def frames_ahead(source: FrameSource, budget_mb: float = AHEAD_BUDGET_MB, least: int = 8) -> int:
    """How many decoded frames of ``source`` fit in ``budget_mb`` (at least ``least``, at most all)."""
    rows, cols = source.shape[:2]
    itemsize = max(np.dtype(source.dtype).itemsize, 1)
    return int(min(max(least, budget_mb * 2 ** 20 // (rows * cols * itemsize)), max(len(source), 1)))


def decode_workers(source: FrameSource) -> int:
    """Threads worth decoding ``source`` with: two for files decoded independently, one for a file read
    sequentially under a lock (AVI, cine) or by a reader not known to be thread-safe (TIFF)."""
    return 2 if isinstance(source, ImageDirectory) else 1


class Prefetcher:
    """A source's frames, decoded ahead in background threads from the moment this is made.

    Image decoding (OpenCV, tifffile) releases the GIL, so the decoding runs on the other core while
    the caller does something else: imports the analysis, then analyses the previous frames.  At
    most ``ahead`` decoded frames are held (memory is flat in the movie's length).  Iterating yields
    the frames in order, None in place of a frame not ``wanted``; a frame's read error is raised
    when that frame is reached.  Always :meth:`close` it (or use it as a context manager): pending
    decodes are cancelled.

    Parameters
    ----------
    source : FrameSource
    ahead : int
        Frames decoded and not yet consumed, at most.
    workers : int
        Decoding threads.
    wanted : (n,) bool array, optional
        Frames to decode (default all); :meth:`set_wanted` may change it later.
    start : int
        The first frame yielded.
    """

    def __init__(self, source: FrameSource, ahead: int = 8, workers: int = 1,
                 wanted: np.ndarray | None = None, start: int = 0):
        from collections import deque
        from concurrent.futures import ThreadPoolExecutor

        self.source = source
        self._n = len(source)
        self._want = np.ones(self._n, bool) if wanted is None else np.asarray(wanted, bool)
        self._ahead = max(1, int(ahead))
        self._pool = ThreadPoolExecutor(max_workers=max(1, int(workers)), thread_name_prefix="decode")
        self._pending: deque = deque()  # (index, future or None), in order
        self._next = start                # the next index to submit
        self._fill()

    def _fill(self) -> None:
        while self._next < self._n and len(self._pending) < self._ahead:
            i = self._next
            self._pending.append((i, self._pool.submit(self.source.get_frame, i) if self._want[i] else None))
            self._next += 1

    def set_wanted(self, wanted: np.ndarray) -> None:
        """Decode only the frames with ``wanted[i]`` True from now on (frames already decoded and not
        wanted are dropped: None is yielded for them)."""
        self._want = np.asarray(wanted, bool)
        for i, fut in self._pending:
            if fut is not None and not self._want[i]:
                fut.cancel()

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> "Prefetcher":
        return self

    def __next__(self) -> np.ndarray | None:
        if not self._pending:
            raise StopIteration
        i, fut = self._pending.popleft()
        frame = fut.result() if fut is not None and self._want[i] else None
        self._fill()
        return frame

    def close(self) -> None:
        """Cancel the decodes not started and release the threads (those running finish their frame)."""
        for _, fut in self._pending:
            if fut is not None:
                fut.cancel()
        self._pending.clear()
        self._next = self._n
        self._pool.shutdown(wait=False, cancel_futures=True)

    def __enter__(self) -> "Prefetcher":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        pool = getattr(self, "_pool", None)
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)


def prefetch(source: FrameSource, ahead: int = 8, workers: int = 1,
             wanted: np.ndarray | None = None, start: int = 0) -> Iterator[np.ndarray | None]:
    """Iterate a source's frames in order while the next ones are decoded in background threads
    (a :class:`Prefetcher` closed when the iteration ends or is abandoned)."""
    with Prefetcher(source, ahead, workers, wanted, start) as frames:
        yield from frames


class ReadAhead(FrameReader):
    """A source whose frames, asked for in order, are decoded ahead in a background thread.

    For stages that read ``get_frame(i)`` with i increasing (the drum's bursts): the next frames are
    decoded while the current one is processed.  Any other access reads the source directly, and
    the read-ahead resumes where it was.  ``stream``: frames 0, 1, 2, ... of ``source`` already
    being decoded (a :class:`Prefetcher` started early), used in place
    of a read-ahead of its own.  ``replay``: the last that many frames read in order are kept, so
    that reading them again (a first look at the movie, then the pass over it) does not decode
    them again.
    """

    def __init__(self, source: FrameSource, ahead: int = 8, workers: int = 1, stream: Iterator | None = None,
                 replay: int = 0):
        from collections import OrderedDict

        self.source = source
        self._workers = workers
        self.shape, self.dtype = source.shape, source.dtype
        self.fps = getattr(source, "fps", None)
        self.timestamps_s = getattr(source, "timestamps_s", None)
        self._ahead = ahead
        self._stream: Iterator | None = stream
        self._next = 0
        self._replay = int(replay)
        self._recent: OrderedDict[int, np.ndarray] = OrderedDict()

    def __len__(self) -> int:
        return len(self.source)

    def name(self, i: int) -> str:
        return self.source.name(i)

    def get_frame(self, i: int) -> np.ndarray:
        if i != self._next:
            kept = self._recent.get(i)
            return kept if kept is not None else self.source.get_frame(i)
        if self._stream is None:
            self._stream = prefetch(self.source, ahead=self._ahead, workers=self._workers, start=i)
        self._next += 1
        frame = next(self._stream)
        if self._replay > 0:
            self._recent[i] = frame
            if len(self._recent) > self._replay:
                self._recent.popitem(last=False)
        return frame

    def close(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None
        self.source.close() if hasattr(self.source, "close") else None
