"""HDF5 output: atomic files, datasets with units, the root attributes every run writes.

An output is written to a temporary file beside the target and renamed onto it only when complete,
so an interrupted or failed run leaves no file behind and never damages an existing one.  The
temporary file is created exclusively under a random name; an existing output is replaced only
with ``force=True`` (or, for an update, only if it is still the file that was read), and of two
runs publishing one new output at once the second refuses.  :func:`data_sha256` is the checksum
of a stage's stored data that ``drumflow run --update`` verifies before reusing it.
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import errno
import os
import re
import stat
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Iterator, Mapping

import numpy as np

from pipeline.errors import InputError, StorageError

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


def _umask() -> int:
    """The process's file-creation mask: from ``/proc/self/status`` where there is one (reading it
    changes nothing), else by setting it and putting it back."""
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _remove(tmp: Path) -> None:
    with contextlib.suppress(FileNotFoundError):
        os.unlink(tmp)


def publish(tmp: Path, path: Path, force: bool, made: os.stat_result,
            replaces: os.stat_result | None = None) -> None:
    """Move the finished temporary file ``tmp`` onto ``path``.

    The temporary file must still be the one created (same device and inode, a regular file):
    a name swapped for a link while the output was written is refused.  Without ``force`` the
    target is claimed exclusively: ``os.link`` fails if the name exists, so of two runs writing one
    new output at once the second to finish refuses instead of replacing the first's file.  With
    ``replaces`` (the target's status when it was read, for an update) the target must still be
    that file, so an update does not replace an output rewritten meanwhile.
    """
    now = os.lstat(tmp)
    if not stat.S_ISREG(now.st_mode) or (now.st_dev, now.st_ino) != (made.st_dev, made.st_ino):
        raise InputError(f"{path}: the temporary file {tmp.name} was replaced while writing; nothing written")
    if replaces is not None:
        try:
            cur = os.stat(path)
        except FileNotFoundError:
            cur = None
        if cur is None or (cur.st_dev, cur.st_ino, cur.st_size, cur.st_mtime_ns) != (
                replaces.st_dev, replaces.st_ino, replaces.st_size, replaces.st_mtime_ns):
            raise InputError(f"{path}: changed while this run was updating it (another run?); not replaced")
    if force or replaces is not None:
        os.replace(tmp, path)
        return
    taken = f"{path}: output appeared while this run was writing it (another run?); not replaced " \
            "(use --force to replace it)"
    try:
        os.link(tmp, path)
    except FileExistsError:
        raise InputError(taken) from None
    except OSError:  # a file system without hard links: claim the name with O_EXCL, then rename onto it
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600))
        except FileExistsError:
            raise InputError(taken) from None
        os.replace(tmp, path)
        return
    _remove(tmp)


@contextlib.contextmanager
def atomic_path(path: str | Path, force: bool = False, *,
                replaces: os.stat_result | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; it becomes ``path`` only if the block succeeds.

    The temporary file is created exclusively (``tempfile.mkstemp``: a random name, ``O_EXCL``,
    so a file or link planted beside the target is never written through) in the target's folder,
    with the permissions a new file gets under the umask.  It is removed on any exception,
    ``KeyboardInterrupt`` and ``SystemExit`` included.  Without ``force`` an existing target is
    refused before and when publishing (:func:`publish`); ``replaces``: see :func:`publish`.
    """
    path = check_target(path, force or replaces is not None)
    try:
        fd, name = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    except OSError as exc:
        raise storage_error(exc, path) or exc from None
    tmp = Path(name)
    try:
        try:
            made = os.fstat(fd)
            os.fchmod(fd, 0o666 & ~_umask())
        finally:
            os.close(fd)
        yield tmp
        publish(tmp, path, force, made, replaces)
    except BaseException as exc:
        _remove(tmp)
        problem = storage_error(exc, path) if isinstance(exc, (OSError, RuntimeError)) else None
        if problem is not None:
            raise problem from None
        raise


STORAGE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM, errno.EFBIG, errno.EIO}
"""The errors of the storage itself (full, read-only, not permitted, too large, failing): the
user's to act on, so they end in one line."""


def storage_error(exc: BaseException, path: Path) -> StorageError | None:
    """The one-line :class:`~pipeline.errors.StorageError` for a write of ``path`` that failed
    because of its storage, or None for any other error.

    h5py reports the operating system's error inside its message (``errno = 28``) rather than in
    ``exc.errno``, so both are read.
    """
    code = getattr(exc, "errno", None)
    if code not in STORAGE_ERRNOS:
        found = re.search(r"errno = (\d+)", str(exc))
        code = int(found.group(1)) if found else None
    if code not in STORAGE_ERRNOS:
        return None
    return StorageError(f"{path}: cannot write it ({os.strerror(code)}); an existing output there is unchanged",
                        code)


@contextlib.contextmanager
def atomic_h5(path: str | Path, force: bool = False, *,
              replaces: os.stat_result | None = None) -> Iterator[h5py.File]:
    """Open a temporary HDF5 file for writing; it becomes ``path`` only when the block completes
    (:func:`atomic_path`: exclusive temporary file, removed on any exception)."""
    import h5py

    with atomic_path(path, force, replaces=replaces) as tmp:
        with h5py.File(tmp, "w") as f:
            yield f


def write(group: h5py.Group, name: str, data, units: str, compress: bool = True, **attrs) -> h5py.Dataset:
    """Write a dataset with its ``units`` attribute (``"1"`` for counts and indices).

    Datasets of more than 4096 values are gzip (level 1) + shuffle compressed unless ``compress`` is
    False: for per-track measurements (float64 whose low bits are noise) that gains ~10 % of the
    size at a small cost in write time."""
    arr = np.asarray(data)
    kw = {"compression": "gzip", "compression_opts": 1, "shuffle": True} if compress and arr.size > 4096 else {}
    ds = group.create_dataset(name, data=arr, **kw)
    ds.attrs["units"] = units
    for k, v in attrs.items():
        ds.attrs[k] = v
    return ds


def write_fitted(group: h5py.Group, name: str, value: float, ci95: float, sys: float | None = None) -> None:
    """Write a fitted scalar NAME and its 95 % half-width NAME_ci95 as attributes, and, if given,
    NAME_sys: the estimate of its systematic error (same units; docs/uncertainties.md says how
    each is estimated), to be quoted beside the statistical interval, not inside it."""
    group.attrs[name] = float(value)
    group.attrs[name + "_ci95"] = float(ci95)
    if sys is not None:
        group.attrs[name + "_sys"] = float(sys)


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
        self._sha = {name: _values_hash() for name in self.names}  # of the rows shipped so far

    def digests(self) -> dict[str, str]:
        """``dataset name (full HDF5 path) -> SHA-256 of its values`` as :func:`values_sha256` computes
        it from the file, for the rows appended so far: :func:`data_sha256` takes them instead of
        reading back and decompressing what was just written."""
        out = {}
        for name in self.names:
            h = self._sha[name].copy()
            for rows in self._pending[name]:
                h.update(np.ascontiguousarray(np.asarray(rows).astype(self._dtypes[name], copy=False)))
            out[self.group[name].name] = h.hexdigest()
        return out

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
            self._sha[name].update(np.ascontiguousarray(rows[:full * self.chunk]))  # rows that leave for good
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


# --------------------------------------------------------------------------------------------
# checksums of stored data


@dataclasses.dataclass(frozen=True)
class Stored:
    """One HDF5 group's share of a stage's stored data, for :func:`data_sha256`.

    Parameters
    ----------
    path : str
        The group.
    datasets : tuple of str or None
        The group's datasets included (None: every dataset; ``()``: none).  Each is hashed with
        its dtype, shape, values and attributes.
    attrs : tuple of str or None
        The group's attributes included (None: every attribute; ``()``: none).
    exclude : tuple of str
        Names left out when ``datasets`` or ``attrs`` is None (and sub-groups not walked).
    recursive : bool
        Also include every sub-group (all of its datasets and attributes), except ``exclude``.
    optional : bool
        The group may be absent (its absence is part of the checksum); else its absence, or the
        absence of a named dataset or attribute, raises ``KeyError``.
    """

    path: str
    datasets: tuple[str, ...] | None = None
    attrs: tuple[str, ...] | None = None
    exclude: tuple[str, ...] = ()
    recursive: bool = False
    optional: bool = False


HASH_BLOCK = 1 << 20  # values per read while hashing a dataset: memory stays bounded


def _hash_value(h, value) -> None:
    """Feed an attribute value or a block of a dataset into ``h`` in a canonical form: strings
    as UTF-8 with their lengths, numbers as dtype, shape and bytes."""
    if isinstance(value, (bytes, str)):
        b = value.encode("utf-8", "surrogateescape") if isinstance(value, str) else value
        h.update(b"s%d:" % len(b) + b)
        return
    arr = np.asarray(value)
    if arr.dtype.kind in "OUS":
        h.update(b"a%r:" % (arr.shape,))
        for v in arr.ravel().tolist():
            _hash_value(h, v if isinstance(v, (bytes, str)) else str(v))
        return
    arr = np.ascontiguousarray(arr)
    h.update(f"n{arr.dtype.str}{arr.shape}:".encode())
    h.update(arr.tobytes())


def _hash_attrs(h, obj, names) -> None:
    for name in names:
        h.update(b"@" + name.encode() + b"=")
        _hash_value(h, obj.attrs[name])


def _values_hash():
    import hashlib

    return hashlib.sha256(b"values:")


def values_sha256(ds: h5py.Dataset) -> str:
    """The SHA-256 (hex) of a dataset's values: numbers as their bytes in C order (read in blocks of
    :data:`HASH_BLOCK` values, so memory stays bounded), strings in :func:`_hash_value`'s form."""
    h = _values_hash()
    if not ds.shape:
        _hash_value(h, ds[()])
    elif ds.shape[0] > 0:
        step = max(1, HASH_BLOCK // max(1, int(np.prod(ds.shape[1:]))))
        for i in range(0, ds.shape[0], step):
            block = ds[i:i + step]
            if block.dtype.kind in "OUS":
                _hash_value(h, block)
            else:
                h.update(np.ascontiguousarray(block))
    return h.hexdigest()


def _hash_dataset(h, ds, known: Mapping[str, str]) -> None:
    h.update(f"D{ds.name}|{ds.dtype.str}|{ds.shape}:".encode())
    h.update((known.get(ds.name) or values_sha256(ds)).encode())
    _hash_attrs(h, ds, sorted(ds.attrs))


def _hash_group(h, g, part: Stored, top: bool, known: Mapping[str, str]) -> None:
    import h5py

    datasets = part.datasets if top else None
    attrs = part.attrs if top else None
    exclude = part.exclude if top else ()
    names = sorted(k for k in g if isinstance(g[k], h5py.Dataset) and k not in exclude) if datasets is None \
        else list(datasets)
    anames = sorted(k for k in g.attrs if k not in exclude) if attrs is None else list(attrs)
    h.update(f"G{g.name}:".encode())
    _hash_attrs(h, g, anames)
    for name in names:
        if name not in g or not isinstance(g[name], h5py.Dataset):
            raise KeyError(f"{g.name}/{name}")
        _hash_dataset(h, g[name], known)
    if part.recursive:
        for name in sorted(k for k in g if isinstance(g[k], h5py.Group) and k not in exclude):
            _hash_group(h, g[name], part, top=False, known=known)


def data_sha256(f: h5py.File, parts: tuple[Stored, ...], known: Mapping[str, str] | None = None) -> str:
    """The SHA-256 (hex) of a stage's stored data in ``f``: ``parts`` in their order, within each
    group its attributes and datasets sorted by name, each dataset as dtype, shape, the checksum of
    its values (:func:`values_sha256`) and attributes.

    The checksum depends on the values only, not on chunking or compression, so a copied or
    re-compressed group keeps it.  ``known``: values checksums already computed by the writer
    (:meth:`ColumnWriter.digests`, by full dataset path), used instead of reading those datasets;
    a verification passes none, so it reads everything.

    Raises
    ------
    KeyError
        A required group, dataset or attribute is missing (the message names it).
    OSError, ValueError, RuntimeError
        Stored bytes that HDF5 cannot read (a damaged file).
    """
    import hashlib

    import h5py

    known = known or {}
    h = hashlib.sha256()
    for part in parts:
        obj = f.get(part.path)
        if obj is None or not isinstance(obj, h5py.Group):
            if part.optional and obj is None:
                h.update(f"absent {part.path};".encode())
                continue
            raise KeyError(part.path)
        for name in part.attrs or ():
            if name not in obj.attrs:
                raise KeyError(f"{part.path} attribute {name}")
        _hash_group(h, obj, part, top=True, known=known)
    return h.hexdigest()
