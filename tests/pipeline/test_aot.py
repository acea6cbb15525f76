"""pipeline.aot: the drum kernels compiled ahead of time give numba's JIT results to the bit, load
without numba, and a build that cannot be made falls back to the JIT once, loudly."""
import subprocess
import sys

import cv2
import numpy as np
import pytest

from pipeline import aot


def python(code: str, **env) -> subprocess.CompletedProcess:
    import os

    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env={**os.environ, **env})


@pytest.fixture(scope="module")
def both():
    """(ahead of time, JIT) kernel modules."""
    import pipeline.drum.drum_kernels as jit

    compiled = aot.load("pipeline.drum.drum_kernels")
    if compiled is jit:
        pytest.skip("no ahead-of-time build on this machine (no C compiler): the JIT is all there is")
    return compiled, jit


def frames(seed: int, shape=(120, 160)):
    rng = np.random.default_rng(seed)
    base = cv2.GaussianBlur(rng.integers(0, 256, shape).astype(np.float32), (0, 0), 1.5)
    a = np.clip(base * 3 - 200, 0, 255).astype(np.uint8)
    b = np.clip(np.roll(base, 2, axis=1) * 3 - 200 + rng.normal(0, 2, shape), 0, 255).astype(np.uint8)
    return a, b


def test_compiled_kernels_equal_the_jit_to_the_bit(both):
    compiled, jit = both
    a, b = frames(1)
    table = np.clip(4 + np.arange(256) // 10, 0, 255).astype(np.uint8)
    boxes = np.array([[0, 120, 0, 160], [30, 70, 20, 100]], np.int64)
    for angle in (0.3, -1.7, 8.0):
        fwd = cv2.getRotationMatrix2D((-40.0, 200.0), angle, 1.0)
        back = cv2.getRotationMatrix2D((-40.0, 200.0), -angle, 1.0)
        np.testing.assert_array_equal(compiled.turn_cubic_u8(a, fwd, 150, 100), jit.turn_cubic_u8(a, fwd, 150, 100))
        mats = np.ascontiguousarray(np.array([[fwd, back]] * 2, np.float64))
        got, want = np.zeros_like(a), np.zeros_like(a)
        compiled.flag_turned_u8(a, b, boxes, mats, table, got)
        jit.flag_turned_u8(a, b, boxes, mats, table, want)
        assert 0.01 < want.mean() < 0.9
        np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(compiled.flag_below(table), jit.flag_below(table))


def test_the_build_key_follows_the_source_and_the_machine(tmp_path):
    src = tmp_path / "k.py"
    src.write_text("x = 1\n")
    k1 = aot.build_key(src)
    assert k1 == aot.build_key(src) and len(k1) == 16
    src.write_text("x = 2\n")
    assert aot.build_key(src) != k1
    assert "flags" in aot.cpu_signature() or sys.platform != "linux"


def test_a_module_is_built_once_into_the_cache_and_loaded_without_numba(tmp_path):
    code = ("import sys; from pipeline.aot import load; k = load('pipeline.drum.drum_kernels'); "
            "print(k.__name__, 'numba' in sys.modules)")
    first = python(code, DRUMFLOW_AOT_DIR=str(tmp_path))
    assert first.returncode == 0, first.stderr
    built = list(tmp_path.glob("drum_kernels_aot-*"))
    if first.stdout.split()[0] != "drum_kernels_aot":
        pytest.skip("no ahead-of-time build on this machine")
    assert len(built) == 1 and not list(tmp_path.glob(".build-*"))  # one whole file, no leftovers
    again = python(code, DRUMFLOW_AOT_DIR=str(tmp_path))
    assert again.stdout.split() == ["drum_kernels_aot", "False"]  # loaded, not built: no numba
    off = python(code, DRUMFLOW_AOT_DIR=str(tmp_path), DRUMFLOW_AOT="0")
    assert off.stdout.split() == ["pipeline.drum.drum_kernels", "True"]


def test_a_build_that_fails_falls_back_to_the_jit_and_is_not_tried_again(tmp_path):
    code = ("import logging, sys; logging.basicConfig(); from pipeline.aot import load; "
            "print(load('pipeline.drum.drum_kernels').__name__)")
    env = dict(DRUMFLOW_AOT_DIR=str(tmp_path), CC="/nonexistent/cc", LDSHARED="/nonexistent/cc -shared")
    first = python(code, **env)
    assert first.returncode == 0, first.stderr
    assert first.stdout.strip() == "pipeline.drum.drum_kernels"
    assert "could not compile pipeline.drum.drum_kernels ahead of time" in first.stderr
    assert len(list(tmp_path.glob("*.failed"))) == 1
    again = python(code, **env)
    assert again.stdout.strip() == "pipeline.drum.drum_kernels" and "could not compile" not in again.stderr


def test_compiled_kernels_release_the_gil(both):
    """A compiled kernel running in a thread lets the main thread run Python meanwhile (as numba's
    nogil=True kernels do): without it, threads would take turns."""
    import threading

    compiled, _ = both
    img = np.random.default_rng(2).integers(0, 256, (3000, 3000), dtype=np.uint8)
    M = cv2.getRotationMatrix2D((10.0, 10.0), 1.0, 1.0)
    compiled.turn_cubic_u8(img[:100, :100].copy(), M, 100, 100)
    t = threading.Thread(target=lambda: [compiled.turn_cubic_u8(img, M, 3000, 3000) for _ in range(3)])
    count = 0
    t.start()
    while t.is_alive():
        count += 1
    t.join()
    assert count > 10_000  # held, the GIL would let the loop run only between the calls


def test_nowhere_to_keep_the_build_falls_back_to_the_jit(tmp_path):
    (tmp_path / "a_file").write_text("")
    code = ("import logging; logging.basicConfig(); from pipeline.aot import load; "
            "print(load('pipeline.drum.drum_kernels').__name__)")
    out = python(code, DRUMFLOW_AOT_DIR=str(tmp_path / "a_file" / "cache"))
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "pipeline.drum.drum_kernels"
    assert "is writable" in out.stderr
