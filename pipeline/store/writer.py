"""HDF5 output: atomic files, datasets with units, the root attributes every run writes.

An output is written to a temporary file beside the target and renamed onto it only when complete,
so an interrupted or failed run leaves no file behind and never damages an existing one.  An
existing output is replaced only with ``force=True``.
"""
from __future__ import annotations

import contextlib
import datetime as _dt
import os
from pathlib import Path
from typing import TYPE_CHECKING, Iterator

import numpy as np

from pipeline.errors import InputError

if TYPE_CHECKING:  # h5py is imported where a file is opened: importing this module stays cheap
    import h5py

FORMAT_VERSION = "1.0"


def drumflow_version() -> str:
    try:
        from importlib.metadata import version

        return version("drumflow")
    except Exception:
        return "0+unknown"


def check_target(path: str | Path, force: bool) -> Path:
    """Refuse to overwrite an existing output unless ``force``; make sure its folder exists."""
    path = Path(path)
    if path.exists() and not force:
        raise InputError(f"{path}: output exists (use --force to replace it)")
    if path.exists() and path.is_dir():
        raise InputError(f"{path}: output path is a directory")
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; rename it onto ``path`` if the block succeeds."""
    path = check_target(path, force)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_h5(path: str | Path, force: bool = False) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file for writing; it becomes ``path`` only when the block completes."""
    import h5py

    with atomic_path(path, force) as tmp:
        with h5py.File(tmp, "w") as f:
            yield f


def write(group: h5py.Group, name: str, data, units: str, compress: bool = True, **attrs) -> h5py.Dataset:
    """Write a dataset with its ``units`` attribute (``"1"`` for counts and indices).

    Datasets of more than 4096 values are gzip (level 1) + shuffle compressed unless ``compress`` is
    False: for per-track measurements (float64 whose low bits are noise) that gains ~10 % of the
    size for ~7 ms per 40 000 values."""
    arr = np.asarray(data)
    kw = {"compression": "gzip", "compression_opts": 1, "shuffle": True} if compress and arr.size > 4096 else {}
    ds = group.create_dataset(name, data=arr, **kw)
    ds.attrs["units"] = units
    for k, v in attrs.items():
        ds.attrs[k] = v
    return ds


def write_fitted(group: h5py.Group, name: str, value: float, ci95: float) -> None:
    """Write a fitted scalar NAME and its 95 % half-width NAME_ci95 as attributes."""
    group.attrs[name] = float(value)
    group.attrs[name + "_ci95"] = float(ci95)


def write_root_attrs(f: h5py.File, *, config_text: str, config_hash: str, source: str,
                     products: list[str]) -> None:
    """The root attributes every drumflow output carries."""
    f.attrs["format_version"] = FORMAT_VERSION
    f.attrs["drumflow_version"] = drumflow_version()
    f.attrs["config"] = config_text
    f.attrs["config_hash"] = config_hash
    f.attrs["source"] = source
    f.attrs["created"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    f.attrs["products"] = ",".join(products)


def shuffle_deflate(block: np.ndarray, level: int) -> bytes:
    """One chunk as HDF5's shuffle + deflate filters store it: the bytes regrouped by significance
    (all first bytes, then all second bytes, ...), then zlib-compressed at ``level``."""
    import zlib

    raw = np.ascontiguousarray(block).view(np.uint8).reshape(len(block), block.dtype.itemsize)
    return zlib.compress(np.ascontiguousarray(raw.T).tobytes(), level)


class ColumnWriter:
    """Append columnar 1-D datasets chunk by chunk (features, tracks), so memory stays flat.

    The datasets are chunked, gzip (level 1) + shuffle compressed, readable by any HDF5 reader.  The
    compression, which costs more than producing the rows, runs in a background thread (zlib releases
    the GIL); the compressed chunks are written as they are (``write_direct_chunk``), so the caller's
    thread only concatenates and writes bytes.

    Parameters
    ----------
    group : h5py.Group
        Where the columns go.
    columns : dict
        ``name -> (dtype, units)``.
    chunk : int
        Rows per HDF5 chunk.
    """

    LEVEL = 1          # gzip level
    IN_FLIGHT = 8      # chunks being compressed at most (memory stays bounded)

    def __init__(self, group: h5py.Group, columns: dict[str, tuple[str, str]], chunk: int = 65536):
        self.group = group
        self.n = 0           # rows in the datasets (after the last flush) or queued
        self.chunk = chunk
        for name, (dtype, units) in columns.items():
            ds = group.create_dataset(name, shape=(0,), maxshape=(None,), dtype=dtype, chunks=(chunk,),
                                      compression="gzip", compression_opts=self.LEVEL, shuffle=True)
            ds.attrs["units"] = units
        self.names = list(columns)
        self._dtypes = {name: group[name].dtype for name in self.names}
        self._pending: dict[str, list[np.ndarray]] = {n: [] for n in self.names}
        self._pending_rows = 0
        self._first_chunk = 0  # index of the chunk the pending rows start (a chunk boundary)
        self._jobs: list = []  # (name, chunk index, future of the compressed bytes), in order
        self._pool = None

    def append(self, **cols: np.ndarray) -> None:
        """Queue rows; they reach the file a chunk at a time (call :meth:`flush` at the end)."""
        m = len(next(iter(cols.values())))
        if m == 0:
            return
        for name in self.names:
            self._pending[name].append(np.asarray(cols[name]))
        self._pending_rows += m
        self.n += m
        if self._pending_rows >= self.chunk:
            self._ship(final=False)

    def _ship(self, final: bool) -> None:
        """Send the full chunks of the pending rows (and with ``final`` the partial last one, padded)
        to be compressed; the rows of a partial chunk stay pending."""
        from concurrent.futures import ThreadPoolExecutor

        if self._pool is None:
            self._pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="h5-deflate")
        full = self._pending_rows // self.chunk
        partial = self._pending_rows - full * self.chunk
        for name in self.names:
            rows = np.concatenate(self._pending[name]).astype(self._dtypes[name], copy=False)
            for c in range(full + (1 if final and partial else 0)):
                block = rows[c * self.chunk:(c + 1) * self.chunk]
                if len(block) < self.chunk:  # HDF5 stores whole chunks; the extent hides the padding
                    block = np.concatenate([block, np.zeros(self.chunk - len(block), block.dtype)])
                self._submit(name, self._first_chunk + c, block)
            self._pending[name] = [rows[full * self.chunk:]] if partial else []
        self._first_chunk += full
        self._pending_rows = partial

    def _submit(self, name: str, index: int, block: np.ndarray) -> None:
        while len(self._jobs) >= self.IN_FLIGHT:
            self._write(*self._jobs.pop(0))
        self._jobs.append((name, index, self._pool.submit(shuffle_deflate, block, self.LEVEL)))

    def _write(self, name: str, index: int, job) -> None:
        ds = self.group[name]
        end = (index + 1) * self.chunk
        if ds.shape[0] < end:
            ds.resize((min(end, self.n),))
        ds.id.write_direct_chunk((index * self.chunk,), job.result())

    def flush(self) -> None:
        """Write every queued row (a partial last chunk too: rows appended later rewrite it)."""
        if self._pending_rows:
            self._ship(final=True)
        for job in self._jobs:
            self._write(*job)
        self._jobs = []
        for name in self.names:
            if self.group[name].shape[0] != self.n:
                self.group[name].resize((self.n,))
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
