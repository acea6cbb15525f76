"""Test-session settings and the fixtures shared by the test packages."""
import os

# small linear algebra everywhere: multithreaded BLAS only slows it down on 2 shared cores
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest


@pytest.fixture(scope="session")
def render_scene():
    """Render a scene document into a movie folder: ``render_scene(doc, out_dir) -> scene.toml``
    (:func:`synthetic.render_movie`, which needs no part of the pipeline)."""
    from synthetic import render_movie

    return render_movie
