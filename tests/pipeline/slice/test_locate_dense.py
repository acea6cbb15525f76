"""Touching and overlapping beads (the ``dense`` estimator) on rendered packings and real footage.

Truths: the renderer's centres, diameters and classes (:mod:`synthetic.backlit`); on real frames,
the hand-checked centres of tests/data/hydrogel/hydrogel_000_centres.csv (README there).
Done-when: recall and precision >= 0.97, centre RMS <= 0.1 d.
"""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial import cKDTree

import pipeline
from pipeline.slice.separate import ISOLATED, SPLIT, classify_sizes, separate_discs
from synthetic.backlit import BacklitRender, render_backlit

HYDROGEL = Path(__file__).resolve().parents[2] / "data" / "hydrogel"


def scores(x, y, tx, ty, td, inside):
    """(recall over the beads wholly inside, precision, centre RMS / d, matched truth index per feature)."""
    d, j = cKDTree(np.c_[x, y]).query(np.c_[tx, ty])
    hit = d < 0.5 * td
    df, jf = cKDTree(np.c_[tx, ty]).query(np.c_[x, y])
    precision = float(np.mean(df < 0.5 * td[jf]))
    rms = float(np.sqrt(np.mean((d[inside & hit] / td[inside & hit]) ** 2)))
    return float(np.mean(hit[inside])), precision, rms, jf


@pytest.fixture(scope="module")
def packing():
    return render_backlit(BacklitRender(seed=11))


def test_two_sizes_of_touching_dark_beads(packing):
    img, t = packing
    f = pipeline.locate(img, 30, invert=True, method="dense")
    recall, precision, rms, j = scores(f.x.to_numpy(), f.y.to_numpy(), t["x_px"], t["y_px"], t["diameter_px"],
                                       t["inside"])
    assert recall >= 0.97 and precision >= 0.97
    assert rms <= 0.01  # measured ~0.0025 d (~0.07 px); the target is 0.1 d
    # diameters and the two classes against the renderer's
    assert np.median(np.abs(f["diameter_px"].to_numpy() - t["diameter_px"][j])) < 0.5
    assert np.mean(f["class"].to_numpy() == t["class"][j] ^ 1) > 0.97  # class 0 is the smaller: truth 1 (26 px)
    d_small, d_large = f.attrs["class_diameters_px"]
    assert d_small == pytest.approx(26.0, abs=1.0) and d_large == pytest.approx(34.0, abs=1.0)
    # most beads touch a neighbour: cut out of merged blobs
    assert set(f["resolved"].astype(str)) == {"isolated", "split"}
    assert np.mean(f["resolved"] == "split") > 0.5


@pytest.mark.parametrize("render, invert", [(dict(appearance="bright", seed=3), False),
                                            (dict(centre_shading=0.4, seed=4), True),
                                            (dict(diameters_px=(28.0,), number_fractions=(1.0,), seed=5), True)])
def test_bright_shaded_and_single_size_packings(render, invert):
    img, t = render_backlit(BacklitRender(**render))
    f = separate_discs(img, 30.0, invert)
    recall, precision, rms, _ = scores(f.x_px, f.y_px, t["x_px"], t["y_px"], t["diameter_px"], t["inside"])
    assert recall >= 0.97 and precision >= 0.97 and rms <= 0.01


def test_a_lone_disc_is_isolated_and_exact():
    # truth: the drawn disc's centre (a single 30 px disc; its edge's coverage is exact to first order)
    yy, xx = np.mgrid[0:80, 0:90]
    img = np.full((80, 90), 200.0)
    x0, y0, r = 44.3, 38.7, 15.0
    img -= 130 * np.clip(r - np.hypot(xx - x0, yy - y0) + 0.5, 0, 1)
    f = separate_discs(cv2.GaussianBlur(img, (0, 0), 0.8).astype(np.float32), 30.0, True)
    assert len(f) == 1 and f.resolved[0] == ISOLATED
    assert abs(f.x_px[0] - x0) < 0.02 and abs(f.y_px[0] - y0) < 0.02
    assert f.diameter_px[0] == pytest.approx(30.0, abs=0.3)


def test_two_touching_discs_are_split():
    yy, xx = np.mgrid[0:80, 0:120]
    img = np.full((80, 120), 200.0)
    for x0 in (40.2, 69.2):  # 29 px apart: 30 px discs overlapping by 1 px, one blob
        img -= 130 * np.clip(15.0 - np.hypot(xx - x0, yy - 40.4) + 0.5, 0, 1)
    f = separate_discs(np.maximum(img, 0).astype(np.float32), 30.0, True)
    assert len(f) == 2 and set(f.resolved) == {SPLIT}
    assert np.allclose(np.sort(f.x_px), [40.2, 69.2], atol=0.15) and np.allclose(f.y_px, 40.4, atol=0.1)


def test_classify_sizes_one_or_two_populations():
    rng = np.random.default_rng(0)
    one = rng.normal(30, 0.5, 200)
    k, d = classify_sizes(one)
    assert set(k) == {0} and d[0] == pytest.approx(30, abs=0.2)
    two = np.r_[rng.normal(26, 0.5, 100), rng.normal(34, 0.5, 80)]
    k, d = classify_sizes(two)
    assert np.array_equal(k, np.r_[np.zeros(100), np.ones(80)]) and d == pytest.approx((26, 34), abs=0.3)


@pytest.fixture(scope="module")
def hydrogel():
    img = cv2.imread(str(HYDROGEL / "hydrogel_000.png"), cv2.IMREAD_GRAYSCALE)
    hand = np.loadtxt(HYDROGEL / "hydrogel_000_centres.csv", delimiter=",", skiprows=1)
    return img, hand


def in_box(xy):  # the hand-checked box, 7 px in from its edges so that no bead sits on the boundary
    return (xy[:, 0] >= 535) & (xy[:, 0] <= 705) & (xy[:, 1] >= 315) & (xy[:, 1] <= 445)


@pytest.mark.parametrize("size", [29, "auto"])
def test_hydrogel_hand_checked_beads(hydrogel, size):
    img, hand = hydrogel
    f = pipeline.locate(img, size, invert=True if size != "auto" else "auto")
    assert f.attrs["parameters"]["method"] == "dense"
    xy = f[["x", "y"]].to_numpy()
    d, _ = cKDTree(xy).query(hand[in_box(hand)])
    d_ours, _ = cKDTree(hand).query(xy[in_box(xy)])
    assert in_box(hand).sum() >= 20
    assert np.mean(d < 0.5 * 29) >= 0.97 and np.mean(d_ours < 0.5 * 29) >= 0.97
    assert np.sqrt(np.mean(d ** 2)) <= 0.1 * 29  # measured ~0.5 px (0.02 d)
    # the whole frame holds ~700 beads, ~630 of them wholly in view away from the dark frame border
    assert 560 <= len(f) <= 720


def test_hydrogel_flickering_frame_keeps_its_beads():
    # frame 2 is ~10 % brighter: the level follows the beads, not the dark border
    counts = [len(separate_discs(cv2.imread(str(HYDROGEL / f"hydrogel_{k:03d}.png"), 0), 29.0, True))
              for k in range(3)]
    assert max(counts) - min(counts) <= 0.05 * max(counts)
