"""The backlit packing renderer: its truth against the packing rules and the pixels it draws."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from synthetic.backlit import BacklitRender, random_packing, render_backlit


@pytest.fixture(scope="module")
def dense():
    return render_backlit(BacklitRender(seed=7, noise=0.0, illumination=0.0))


def test_same_seed_same_frame_and_truth():
    a, ta = render_backlit(BacklitRender(shape=(120, 160), seed=3))
    b, tb = render_backlit(BacklitRender(shape=(120, 160), seed=3))
    assert np.array_equal(a, b) and np.array_equal(ta["x_px"], tb["x_px"])


def test_packing_overlaps_no_more_than_allowed_and_is_dense(dense):
    # truth: the packing rule r_i + r_j - |c_i - c_j| <= max_overlap_px, checked on the returned centres
    _, t = dense
    xy = np.c_[t["x_px"], t["y_px"]]
    r = t["diameter_px"] / 2
    pairs = cKDTree(xy).query_pairs(40.0, output_type="ndarray")
    gap = np.hypot(*(xy[pairs[:, 0]] - xy[pairs[:, 1]]).T) - r[pairs[:, 0]] - r[pairs[:, 1]]
    assert gap.min() >= -1.5 - 0.01
    assert np.mean(gap < 0.5) > 0.1  # many neighbours touch: the merged blobs the locator must split
    assert np.mean(np.bincount(pairs[gap < 0.5].ravel(), minlength=len(xy)) >= 2) > 0.3


def test_two_populations_in_proportion(dense):
    _, t = dense
    assert set(np.unique(t["class"])) == {0, 1}
    assert 0.35 < np.mean(t["class"] == 0) < 0.65
    for k, d in enumerate((34.0, 26.0)):
        assert np.median(t["diameter_px"][t["class"] == k]) == pytest.approx(d, rel=0.02)


def test_pixels_dark_inside_beads_bright_outside(dense):
    # truth: transmitted light is background x (1 - contrast / background) inside a disc, background outside
    img, t = dense
    yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
    centre = img[np.rint(t["y_px"]).astype(int).clip(0, img.shape[0] - 1),
                 np.rint(t["x_px"]).astype(int).clip(0, img.shape[1] - 1)]
    assert np.all(np.abs(centre.astype(float) - 70.0) <= 3)
    far = np.zeros(img.shape, bool)
    far[40:-40, 40:-40] = True  # beads centred beyond the frame (not in the truth) shade its edges
    for x, y, d in zip(t["x_px"], t["y_px"], t["diameter_px"]):
        far &= np.hypot(xx - x, yy - y) > d / 2 + 3
    assert far.any() and np.all(np.abs(img[far].astype(float) - 200.0) <= 2)


@pytest.mark.parametrize("appearance", ["bright", "ring"])
def test_bright_and_ring_beads(appearance):
    img, t = render_backlit(BacklitRender(shape=(160, 200), appearance=appearance, seed=2, noise=0.0,
                                          illumination=0.0))
    r = t["diameter_px"] / 2
    i = int(np.argmax(t["inside"]))
    x, y, rr = t["x_px"][i], t["y_px"][i], r[i]
    rim = img[int(round(y)), int(round(x + rr - 1.5))]
    centre = img[int(round(y)), int(round(x))]
    assert rim > 140  # dark field 30 + contrast 130 on the rim
    assert (centre > 140) if appearance == "bright" else (centre < 40)


def test_random_packing_respects_the_frame_padding():
    rng = np.random.default_rng(0)
    xy = random_packing((100, 100), np.full(30, 20.0), 0.7, 0.0, rng)
    assert xy.min() >= -20 and xy.max() <= 119
