"""Test-session settings and the fixtures shared by the test packages."""
import os

# small linear algebra everywhere: multithreaded BLAS only slows it down on 2 shared cores
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest


def run_in_parallel(calls: list, workers: int = 2) -> list:
    """Call each of ``calls`` (``functools.partial`` of a library function) in a fresh Python process,
    at most ``workers`` at once; their results, in order.

    For independent, expensive builds (rendering and analysing movies) that would otherwise leave the
    machine's second core idle.  The functions must be importable by name (library functions, not
    functions of a test module) and their arguments and results picklable; each call computes exactly
    what it computes in the test process (the same seeds and settings)."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    with ProcessPoolExecutor(max_workers=min(workers, len(calls)),
                             mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(call) for call in calls]
        return [f.result() for f in futures]


@pytest.fixture(scope="session")
def in_parallel():
    """``in_parallel([functools.partial(function, ...), ...]) -> results``: :func:`run_in_parallel`."""
    return run_in_parallel


@pytest.fixture(scope="session")
def render_scene():
    """Render a scene document into a movie folder: ``render_scene(doc, out_dir) -> scene.toml``
    (:func:`synthetic.render_movie`, which needs no part of the pipeline)."""
    from synthetic import render_movie

    return render_movie


DRUM3_DOC = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468},
             "beads": {"diameter_mm": 3.0},
             "drum": {"diameter_mm": 450.0, "omega_rpm": 3.0},
             "render": {"n_frames": 50}}


@pytest.fixture(scope="session")
def drum3_movie(tmp_path_factory):
    """The right half of a 450 mm drum of 3 mm beads at 3 rpm (250 Hz, 0.468 mm/px), 50 frames, the
    drum renderer's defaults otherwise (straight chord, p = 14 1/s, seed 0): the movie folder.

    Rendered once for the session and shared by the drum-stage, interface, axis and report tests;
    they never change its frames, ``truth.h5`` or ``scene.toml`` (the report test writes a second
    config beside them)."""
    from synthetic.drum_movie import render

    out = tmp_path_factory.mktemp("drum3")
    render({k: dict(v) for k, v in DRUM3_DOC.items()}, out)
    return out
