"""Frames without a flowing layer: each degenerate input of the slice analysis is a clear one-line
error (a :class:`NoFlowError` with the numbers found), never a numpy error.  The truth is
constructed data: velocities drawn about a known mean, profiles with no gradient, a movie of beads
that do not move."""
import re

import numpy as np
import pytest

from pipeline.config.scene import scene_from_doc
from pipeline.slice.slice_fit import fit_slice
from pipeline.slice.slice_stage import NoFlowError, analyse_slice, drift_is_significant, slice_settings


def test_a_drift_is_significant_only_beyond_three_standard_errors():
    rng = np.random.default_rng(3)
    vx, vy, w = rng.normal(0, 1, 500), rng.normal(0, 1, 500), np.full(500, 5.0)
    assert not drift_is_significant(vx, vy, w)        # mean 0: |mean| ~ 0.045 = 1 standard error
    assert drift_is_significant(vx + 0.5, vy, w)      # mean 0.5: ~11 standard errors
    assert not drift_is_significant(np.zeros(50), np.zeros(50), np.ones(50))  # nothing moves
    assert drift_is_significant(np.full(50, 0.2), np.zeros(50), np.ones(50))  # all move alike
    assert not drift_is_significant(np.array([1.0]), np.array([0.0]), np.array([5.0]))  # one track


@pytest.mark.parametrize("z, v, words", [
    (np.zeros(0), np.zeros(0), "0 tracks"),                                                  # nothing
    (np.linspace(-10, 0, 40), np.full(40, 5.0), "no flowing layer"),                        # no gradient
    (np.linspace(-10, 0, 40), -np.linspace(0, 300, 40), "no flowing layer"),                # flows upstream
    (np.linspace(-4, 0, 200), 30 * (np.linspace(-4, 0, 200) + 5), "below the layer"),        # no bed in view
])
def test_degenerate_profiles_are_clear_errors(z, v, words):
    with pytest.raises(ValueError, match=words) as info:
        fit_slice(z, v, 3.0)
    assert "zero-size" not in str(info.value) and "identity" not in str(info.value)


def test_a_movie_of_beads_that_do_not_move_is_no_flow():
    # 60 Gaussian highlights (sigma 1.35 px) at fixed places, fresh noise in each of 12 frames
    rng = np.random.default_rng(1)
    yy, xx = np.mgrid[0:120, 0:160]
    img = np.full((120, 160), 15.0)
    for cx, cy in zip(rng.uniform(8, 152, 60), rng.uniform(8, 112, 60)):
        img += 150 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 1.35 ** 2))
    frames = [np.clip(img + rng.normal(0, 1.0, img.shape), 0, 255).astype(np.uint8) for _ in range(12)]
    scene = scene_from_doc({"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227},
                            "beads": {"diameter_mm": 3.0}})
    with pytest.raises(NoFlowError) as info:
        analyse_slice(iter(frames), frames[0].shape, slice_settings(scene))
    msg = str(info.value)
    assert "no drift" in msg and "over 12 frames" in msg and "\n" not in msg
    n_tracks = int(re.search(r"(\d+) tracks over", msg).group(1))
    assert 40 <= n_tracks <= 120  # ~60 beads in each of the two windows
