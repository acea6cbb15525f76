"""Rendered half-drum movies and their truth, shared by the tests of the axis and of the interfaces."""
from __future__ import annotations

from pathlib import Path

import h5py
import pytest

from pipeline.config.scene import load_scene
from pipeline.drum.axis import ViewGeometry
from pipeline.drum.interfaces import RPM
from pipeline.frames import open_frames
from synthetic.drum_movie import render


def render_movie(out: Path, n_frames: int = 50, **render_kw) -> Path:
    """A 450 mm drum of 3 mm beads at 3 rpm (250 Hz, 0.468 mm/px) rendered into ``out``."""
    drum = render_kw.pop("drum", {})
    doc = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468},
           "beads": {"diameter_mm": 3.0},
           "drum": {"diameter_mm": 450.0, "omega_rpm": 3.0, **drum},
           "render": {"n_frames": n_frames, **render_kw}}
    render(doc, out)
    return out


def read_view(out: Path) -> tuple[object, ViewGeometry, dict]:
    """The frames of a rendered movie, its true view geometry and the renderer's truth."""
    scene = load_scene(out / "scene.toml")
    geom = ViewGeometry(tuple(scene.drum.centre_px), 0.468, 225.0, scene.drum.omega_rpm * RPM, 250.0)
    with h5py.File(out / "truth.h5", "r") as f:
        truth = {k: f["truth"][k][()] for k in f["truth"]}
    return open_frames(out / "frames"), geom, truth


@pytest.fixture(scope="session")
def view_of():
    """``view_of(movie_dir) -> (frames, geometry, truth)`` of a rendered movie."""
    return read_view


@pytest.fixture(scope="session")
def right3(tmp_path_factory):
    """The right half at 3 rpm."""
    return render_movie(tmp_path_factory.mktemp("right3"))


@pytest.fixture(scope="session")
def left6_mirrored(tmp_path_factory):
    """-6 rpm (the layer flows to the right, P on the left wall), the left half, a steeper chord."""
    return render_movie(tmp_path_factory.mktemp("left6"), drum={"omega_rpm": -6.0}, half="left",
                        theta_deg=40.0, p_per_s=12.0)
