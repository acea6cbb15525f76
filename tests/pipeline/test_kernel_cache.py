"""The compiled-kernel cache is used only when it verifies (:mod:`pipeline.kernel_cache`).

Each run is a fresh Python with ``NUMBA_CACHE_DIR`` set to a directory of the test's own, so the
cache it reads and writes is the test's.  One clean run compiles the kernels once for the module;
each test starts from a copy of its cache.
"""
from __future__ import annotations

import json
import hashlib
import os
import pickle
import shutil
import subprocess
import sys
import types
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

SCRIPT = """
import json
import numpy as np
from pipeline.slice.binarise import BinariseSettings
from pipeline.slice.fastlocate import fast_locate
from pipeline.slice.locate import LocateSettings

yy, xx = np.mgrid[0:48, 0:48]
img = 15 + sum(150 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 1.35 ** 2))
               for cx, cy in ((14.3, 15.7), (30.2, 28.1), (20.5, 35.5)))
f = fast_locate(img.astype(np.uint8), BinariseSettings(background_px=15),
                LocateSettings(method="gaussian", size_px=5.0, min_area_px=2, max_area_px=100))
print(json.dumps([f.x_px.tolist(), f.y_px.tolist()]))
"""


def run(cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=ROOT, env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    return proc


def removed(proc: subprocess.CompletedProcess) -> list[str]:
    """The warning lines of the files removed (one per kernel module)."""
    return [line for line in proc.stderr.splitlines() if "compiled-kernel cache of" in line and "removed" in line]


def data_files(cache: Path) -> list[Path]:
    return sorted(cache.rglob("locate_kernels.*.nbc"))


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> tuple[Path, str]:
    """A cache written by one run (compiled), and that run's results."""
    cache = tmp_path_factory.mktemp("clean") / "numba"
    first = run(cache)
    assert data_files(cache) and removed(first) == []
    return cache, first.stdout


@pytest.fixture
def cache(clean, tmp_path) -> Path:
    copy = tmp_path / "numba"
    shutil.copytree(clean[0], copy)
    return copy


def test_a_clean_cache_verifies_and_is_loaded(clean, cache):
    before = {p: p.stat().st_mtime_ns for p in data_files(cache)}
    again = run(cache)
    assert removed(again) == [] and again.stdout == clean[1]
    assert {p: p.stat().st_mtime_ns for p in data_files(cache)} == before  # loaded, not compiled again


@pytest.mark.parametrize("keep_mtime", [False, True])
def test_truncated_cache_files_are_removed_and_compiled_again(clean, cache, keep_mtime):
    # truncated in place with its time kept: the record's size tells; with a new time (as any write
    # leaves it): the file is no longer a whole pickle
    truncated = data_files(cache)
    for p in truncated:
        st = p.stat()
        p.write_bytes(p.read_bytes()[: st.st_size // 2])
        if keep_mtime:
            os.utime(p, ns=(st.st_atime_ns, st.st_mtime_ns))
    proc = run(cache)
    lines = removed(proc)
    assert len(lines) == 1 and f"removed {len(truncated)} file(s)" in lines[0]
    assert ("size differs" if keep_mtime else "truncated") in lines[0]
    assert "Traceback" not in proc.stderr and proc.stdout == clean[1]
    assert removed(run(cache)) == []  # the recompiled files were recorded


def test_a_cache_file_older_than_a_source_of_its_package_is_removed(tmp_path, monkeypatch):
    # as after editing a module whose kernels a cached kernel calls: numba checks only the defining
    # module's source, so the cache's age against the whole package's sources decides
    from numba import config

    from pipeline import kernel_cache

    monkeypatch.setattr(config, "CACHE_DIR", "")
    pkg = tmp_path / "pkg"
    (pkg / "__pycache__").mkdir(parents=True)
    for name in ("kernels.py", "callee.py"):
        (pkg / name).write_text("")
    module = types.ModuleType("pkg_kernels_for_the_test")
    module.__file__ = str(pkg / "kernels.py")
    tag = f"py{sys.version_info[0]}{sys.version_info[1]}{getattr(sys, 'abiflags', '')}"
    index = pkg / "__pycache__" / f"kernels.step-10.{tag}.nbi"
    index.write_bytes(pickle.dumps(1) + pickle.dumps(2))  # two whole pickles, as numba's index
    fresh = (pkg / "callee.py").stat().st_mtime_ns
    os.utime(index, ns=(fresh + 10**9, fresh + 10**9))
    assert kernel_cache.verify(module) is module and index.exists()  # newer than every source: kept
    kernel_cache._verified.pop(module.__name__)
    os.utime(pkg / "callee.py", ns=(fresh + 2 * 10**9, fresh + 2 * 10**9))  # the callee edited since
    kernel_cache.verify(module)
    kernel_cache._verified.pop(module.__name__)
    assert not index.exists()


class Planted:
    """A pickle that, when loaded, creates a marker file."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


@pytest.mark.skipif(not hasattr(os, "getuid") or os.getuid() != 0, reason="needs root to give a file to another user")
def test_a_cache_file_planted_by_another_user_is_removed_without_being_loaded(clean, cache, tmp_path):
    marker = tmp_path / "loaded"
    index = sorted(cache.rglob("locate_kernels.*.nbi"))[-1]
    evil = pickle.dumps(1) + pickle.dumps(Planted(marker))  # a whole pickle pair numba would load
    index.write_bytes(evil)
    os.chown(index, 65534, 65534)
    proc = run(cache)
    assert not marker.exists()
    assert not index.exists() or index.stat().st_uid == os.getuid()  # gone, or compiled again by numba
    assert any("not owned by the user" in line for line in removed(proc))
    assert proc.stdout == clean[1]


def test_an_index_changed_in_place_is_removed_without_being_loaded(clean, cache, tmp_path):
    marker = tmp_path / "loaded"
    index = sorted(cache.rglob("locate_kernels.*.nbi"))[-1]
    st = index.stat()
    evil = pickle.dumps(1) + pickle.dumps(Planted(marker))
    index.write_bytes(evil + b"\0" * max(0, st.st_size - len(evil)))
    os.utime(index, ns=(st.st_atime_ns, st.st_mtime_ns))  # its recorded time kept: only the content differs
    proc = run(cache)
    assert not marker.exists()
    assert any("differs from the record" in line for line in removed(proc))
    assert proc.stdout == clean[1]


def test_a_cache_file_writable_by_others_is_removed(clean, cache):
    target = next(cache.rglob("locate_kernels.locate-*.nbc"))  # the entry kernel's: compiled again
    target.chmod(0o666)
    proc = run(cache)
    assert [line for line in removed(proc) if target.name in line and "writable by others" in line]
    assert proc.stdout == clean[1]
    assert target.stat().st_mode & 0o022 == 0  # compiled again, by numba, with the user's umask


def test_the_manifest_records_size_and_sha256(cache):
    manifests = sorted(cache.rglob("drumflow-kernels.json"))
    assert len(manifests) == 1
    files = json.loads(manifests[0].read_text())["files"]
    present = sorted(p.name for p in manifests[0].parent.iterdir() if p.suffix in (".nbi", ".nbc"))
    assert sorted(files) == present and any(n.endswith(".nbc") for n in present)
    for name, entry in files.items():
        data = (manifests[0].parent / name).read_bytes()
        assert entry == {"size": len(data), "sha256": hashlib.sha256(data).hexdigest(),
                         "mtime_ns": (manifests[0].parent / name).stat().st_mtime_ns}
    assert manifests[0].stat().st_mode & 0o022 == 0


def test_a_manifest_not_of_the_user_is_ignored(clean, cache):
    manifest = next(cache.rglob("drumflow-kernels.json"))
    manifest.chmod(0o666)  # anyone could have blessed any file: its records are not used
    proc = run(cache)
    assert removed(proc) == [] and proc.stdout == clean[1]  # the user's own whole files still verify
    assert manifest.stat().st_mode & 0o022 == 0  # replaced by one of the user's own


def test_a_failed_cache_load_is_recovered_once(tmp_path):
    """A file that changes after it verified: the first call fails in numba's loading, then recompiles."""
    from pipeline import kernel_cache

    calls = []

    def call():
        calls.append(1)
        if len(calls) == 1:
            numba_caching = os.path.join("numba", "core", "caching.py")  # as if raised there
            exec(compile("raise EOFError('Ran out of input')", numba_caching, "exec"))
        return "ok"

    module = types.ModuleType("fake_kernels")  # no cache files anywhere: nothing of the user's is removed
    module.__file__ = str(tmp_path / "fake_kernels.py")
    assert kernel_cache.first_call([module], call) == "ok" and len(calls) == 2
    with pytest.raises(ValueError):
        kernel_cache.first_call([module], lambda: (_ for _ in ()).throw(ValueError("a bug")))
