"""Decoding ahead: frames decoded in the background while the analysis works on earlier ones.

:class:`Prefetcher` decodes a source's frames in background threads, at most a budget of frames
ahead (:func:`frames_ahead`); :class:`ReadAhead` serves ``get_frame`` in order.
"""
from __future__ import annotations
import os
import re
import select
from pathlib import Path
from typing import Iterator, Protocol
import cv2
import numpy as np
from pipeline.errors import InputError
from pipeline.frames.directory import ImageDirectory
from pipeline.frames.reader import FrameReader, FrameSource


AHEAD_BUDGET_MB = 48  # decoded frames held ahead of the analysis at most (~0.4-0.5 s of decoding, about
# the start-up of a run with compiled kernels; a forked decoder's parent may hold up to half as much
# again of frames it decoded itself).  A ring of slots reused: a fresh page costs ~3 us here (zeroed
# and mapped by the kernel), and with 128 MB every slot of a 1000-frame movie was a fresh one
# (1000-frame slice run 1.41-1.66 -> 1.36-1.41 s, 512-frame drum run 1.13-1.39 -> 1.10-1.14 s)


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


class ForkedDecoder:
    """A directory's frames decoded ahead in a forked child process, from the moment this is made.

    Decoding threads need the GIL for a moment around every frame, and a process importing numba
    and scipy holds it for long stretches (module code, loading extension modules): measured here,
    two decoding threads got through ~220 frames during the ~0.65 s of ``drumflow run``'s imports,
    a free core decodes ~600.  A child process has its own interpreter: it decodes at full speed
    into shared memory while the parent imports and then analyses.  Same interface as
    :class:`Prefetcher` (iterate, :meth:`set_wanted`, :meth:`close`).

    The child (forked before the parent starts any thread) writes frame ``i`` into slot
    ``i % slots`` of an anonymous shared mapping and one byte on the ``ready`` pipe: ``F`` (in its
    slot), ``N`` (not wanted, not decoded) or ``S`` (decode it yourself: the child's read failed,
    or the frame's dtype differs from the first frame's; the parent's own read then raises the
    error or returns the frame, exactly as a thread would).  The parent copies the frame out and
    returns one byte on the ``credit`` pipe: the child waits for that credit before it reuses the
    slot, so at most ``slots`` frames are held.  Either side ending closes its pipes: the child
    stops at EOF, the parent reports a child that vanished.

    The parent shares the decoding when it would wait: while the child's byte for the frame asked
    for has not come, the parent decodes a frame itself, the first one not yet taken at least
    :data:`TAKE_MARGIN` beyond the frame the child is at (which the child publishes in the
    mapping), within ``slots`` of the one asked for and with at most ``slots // 2`` of its own.
    (The first, not the last: the two then move through the movie together and finish decoding at
    once, instead of the parent being left with its own frames at the end to analyse alone.)  It
    marks the frame taken there first; the child sends ``N`` for a taken frame instead of decoding
    it.  A child that read the mark a moment too early decodes the frame as well: one decode
    wasted, the result the same.  A frame whose own read fails is read again when its turn comes
    (the error is raised then, in order).

    Parameters
    ----------
    source : ImageDirectory (any reader whose ``get_frame`` is safe to call in a forked child)
    ahead : int
        Slots: frames decoded and not yet consumed, at most.
    """

    TAKE_MARGIN = 4  # frames beyond the child's the parent may take (closer, the child may be at it)

    def __init__(self, source: FrameSource, ahead: int):
        import mmap

        self.source = source
        self._n = len(source)
        self._shape = tuple(source.shape[:2])
        self._dtype = np.dtype(source.dtype)
        self._slots = max(1, min(int(ahead), self._n))
        self._frame_bytes = int(np.prod(self._shape)) * self._dtype.itemsize
        # the mapping: the frame the child is at (int64), the wanted and the taken masks (n bytes
        # each), then the slots
        mask = (self._n + 63) // 64 * 64
        self._slot0 = 64 + 2 * mask
        self._mem = mmap.mmap(-1, self._slot0 + self._slots * self._frame_bytes)
        self._child_at = np.frombuffer(self._mem, np.int64, 1)
        self._want = np.frombuffer(self._mem, np.uint8, self._n, 64)
        self._taken = np.frombuffer(self._mem, np.uint8, self._n, 64 + mask)
        self._want[:] = 1
        self._own: dict[int, np.ndarray | None] = {}  # frames the parent decoded (None: its read failed)
        self._next = 0
        ready_r, ready_w = os.pipe()
        credit_r, credit_w = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child: decode, then leave without running the parent's exit handlers
            status = 1
            try:
                os.close(ready_r)
                os.close(credit_w)
                self._produce(ready_w, credit_r)
                status = 0
            finally:
                os._exit(status)
        os.close(ready_w)
        os.close(credit_r)
        self._pid, self._ready, self._credit = pid, ready_r, credit_w

    @staticmethod
    def usable(source: FrameSource) -> bool:
        """Whether ``source`` can be decoded in a forked child here: a directory of image files, on
        Linux (fork), in a process that has not started threads yet (forking them is unsafe)."""
        import sys
        import threading

        return (isinstance(source, ImageDirectory) and sys.platform.startswith("linux") and hasattr(os, "fork")
                and threading.active_count() == 1)

    def _slot(self, i: int) -> np.ndarray:
        start = self._slot0 + (i % self._slots) * self._frame_bytes
        return np.frombuffer(self._mem, self._dtype, int(np.prod(self._shape)), start).reshape(self._shape)

    def _produce(self, ready: int, credit: int) -> None:
        """The child's loop (see the class docstring)."""
        for i in range(self._n):
            if i >= self._slots and not os.read(credit, 1):
                return  # the parent closed: stop
            self._child_at[0] = i
            if not self._want[i] or self._taken[i]:
                kind = b"N"
            else:
                try:
                    frame = self.source.get_frame(i)
                    ok = frame.shape == self._shape and frame.dtype == self._dtype
                except Exception:
                    ok = False
                if ok:
                    self._slot(i)[...] = frame
                kind = b"F" if ok else b"S"
            try:
                os.write(ready, kind)
            except BrokenPipeError:
                return

    def set_wanted(self, wanted: np.ndarray) -> None:
        """Decode only the frames with ``wanted[i]`` True from now on (frames already decoded and not
        wanted are dropped: None is yielded for them)."""
        self._want[:] = np.asarray(wanted, bool)

    def __len__(self) -> int:
        return self._n

    def __iter__(self) -> "ForkedDecoder":
        return self

    def _frame_to_take(self, i: int) -> int:
        """The frame the parent would decode itself while it waits for frame ``i`` (-1: none): the
        first wanted, untaken one of those it may hold, TAKE_MARGIN or more beyond the child's."""
        if len(self._own) >= self._slots // 2:
            return -1
        lo = max(i + 1, int(self._child_at[0]) + self.TAKE_MARGIN)
        hi = min(self._n, i + self._slots)
        if hi <= lo:
            return -1
        free = np.flatnonzero(self._want[lo:hi] & (self._taken[lo:hi] ^ 1))
        return lo + int(free[0]) if free.size else -1

    def _decode_while_waiting(self, i: int) -> None:
        """Decode frames here (:meth:`_frame_to_take`) until the child's byte for frame ``i`` is in."""
        while not select.select([self._ready], [], [], 0)[0]:
            j = self._frame_to_take(i)
            if j < 0:
                return
            self._taken[j] = 1
            try:
                self._own[j] = self.source.get_frame(j)
            except Exception:
                self._own[j] = None  # read again in its turn, which raises the error there

    def __next__(self) -> np.ndarray | None:
        i = self._next
        if i >= self._n or self._pid is None:
            raise StopIteration
        if i not in self._own:
            self._decode_while_waiting(i)
        kind = os.read(self._ready, 1)  # waits for the child (the GIL released)
        if not kind:
            raise RuntimeError(f"{self.source.name(i)}: the decoding process ended unexpectedly")
        self._next += 1
        own = self._own.pop(i, None)
        try:
            if not self._want[i]:
                return None
            if own is not None:
                return own
            if kind == b"F":
                return self._slot(i).copy()
            # "S": read here (raises the read's error); "N": wanted since, or taken and its read failed
            return self.source.get_frame(i)
        finally:
            try:
                os.write(self._credit, b"c")  # slot i % slots is free
            except BrokenPipeError:
                pass  # the child has decoded every frame and left

    def close(self) -> None:
        """Stop the child (if still decoding) and release the pipes."""
        import signal

        if self._pid is None:
            return
        for fd in (self._ready, self._credit):
            os.close(fd)
        try:
            os.kill(self._pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(self._pid, 0)
        self._pid = None

    def __enter__(self) -> "ForkedDecoder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        if getattr(self, "_pid", None) is not None:
            self.close()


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
    being decoded (a :class:`ForkedDecoder` or :class:`Prefetcher` started early), used in place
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
