"""The drum axis from the rim (section V) on rendered movies, and the refusal of a given axis that
cannot be right."""
from __future__ import annotations

import math

import pytest

from pipeline.config.scene import load_scene
from pipeline.drum.axis import ViewGeometry, check_axis, find_axis, frame_stats
from pipeline.errors import InputError
from pipeline.frames import open_frames

BEAD_PX = 3.0 / 0.468


@pytest.mark.parametrize("movie", ["right3", "left6_mirrored"])
def test_axis_found_from_the_rim(movie, request, view_of):
    src, geom, _ = view_of(request.getfixturevalue(movie))
    mean, spread = frame_stats(src, 25)
    fit = find_axis(mean, spread, geom.radius_px, BEAD_PX, "test")
    assert math.hypot(fit.centre_px[0] - geom.centre_px[0], fit.centre_px[1] - geom.centre_px[1]) < 1.5
    assert fit.rms_px < 1.0 and fit.arc_deg > 15


def test_an_axis_that_cannot_be_right_is_refused(right3, view_of):
    src, geom, _ = view_of(right3)
    mean, spread = frame_stats(src, 25)
    check_axis(mean, spread, geom, BEAD_PX, "test")  # the right one passes
    wrong = ViewGeometry((geom.centre_px[0] + 25, geom.centre_px[1]), 0.468, 225.0, geom.omega_rad_s, 250.0)
    with pytest.raises(InputError, match="does not match the rim"):
        check_axis(mean, spread, wrong, BEAD_PX, "test")
    outside = ViewGeometry((3000.0, 200.0), 0.468, 225.0, geom.omega_rad_s, 250.0)
    with pytest.raises(InputError, match="outside the drum"):
        check_axis(mean, spread, outside, BEAD_PX, "test")
    with pytest.raises(InputError, match="rim"):  # a much smaller drum has no rim here
        find_axis(mean, spread, 150.0, BEAD_PX, "test")


def test_axis_found_from_a_thin_bright_rim_ring(tmp_path):
    """The independent renderer draws the wall as a thin bright ring (two edges): the axis is found
    from its inner edge, within 0.5 px of the truth."""
    from synthetic.independent import render_independent_drum
    out = tmp_path / "ind"
    render_independent_drum(out, n_frames=12, seed=3, half="right", omega_rpm=6.0)
    scene = load_scene(out / "scene.toml")
    px = scene.scene.pixel_size_mm
    mean, spread = frame_stats(open_frames(out / "frames"), 12)
    fit = find_axis(mean, spread, scene.drum.diameter_mm / 2 / px, scene.beads.diameter_mm / px, "test")
    true = scene.drum.centre_px
    assert math.hypot(fit.centre_px[0] - true[0], fit.centre_px[1] - true[1]) < 0.5
    assert fit.rms_px < 0.5 and fit.arc_deg > 15
