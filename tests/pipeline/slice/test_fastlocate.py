"""The numba fast path of binarise + locate against the renderer's truth, drawn spots, and the
standard path (pipeline.slice.binarise + pipeline.slice.locate with the gaussian estimator) it stands in for."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.special import ndtr

from pipeline.slice.binarise import BinariseSettings, auto_level, binarise, otsu_level
from pipeline.slice.fastlocate import add_centres, crop_spans, fast_locate, full_spans, signal_level, smooth_background, supports
from pipeline.slice.locate import LocateSettings, locate
from synthetic.slice_movie import SliceMovie, SliceRender, in_frame
from synthetic.spots import camera

BS = BinariseSettings(background_px=15)
LS = LocateSettings(method="gaussian", size_px=5.0, min_area_px=2, max_area_px=100)


# ---------------------------------------------------------------- helpers (shared by this file)

def movie(n: int = 4, **render) -> list[tuple[np.ndarray, dict]]:
    """(image, truth) of a seeded slice movie (renderer defaults: ~400 beads in 480 x 234 px)."""
    return list(SliceMovie(SliceRender(n_frames=n, **render), fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0))


def inside(truth: dict, shape, margin: float = 3.5) -> np.ndarray:
    """(m, 2) true centres of the visible beads whose whole highlight is in the frame."""
    vis = truth["visible"] & in_frame(truth["x_px"], truth["y_px"], shape, margin)
    return np.c_[truth["x_px"][vis], truth["y_px"][vis]]


def match(found: np.ndarray, truth: np.ndarray, radius: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """(bool per true centre: matched within radius, (m, 2) errors found - true of the matched)."""
    if len(found) == 0:
        return np.zeros(len(truth), bool), np.zeros((0, 2))
    d, i = cKDTree(found).query(truth, distance_upper_bound=radius)
    ok = np.isfinite(d)
    return ok, found[i[ok]] - truth[ok]


def xy(f) -> np.ndarray:
    return np.c_[f.x_px, f.y_px]


def spots(shape, x, y, amp, sigma=1.35) -> np.ndarray:
    """Pixel-integrated Gaussian spots (float image)."""
    rows, cols = shape
    x, y = np.atleast_1d(np.asarray(x, float)), np.atleast_1d(np.asarray(y, float))
    amp = np.broadcast_to(amp, x.shape)
    c, r = np.arange(cols)[None], np.arange(rows)[None]
    wx = ndtr((c + 0.5 - x[:, None]) / sigma) - ndtr((c - 0.5 - x[:, None]) / sigma)
    wy = ndtr((r + 0.5 - y[:, None]) / sigma) - ndtr((r - 0.5 - y[:, None]) / sigma)
    return np.einsum("i,ir,ic->rc", amp * 2 * np.pi * sigma ** 2, wy, wx)


@pytest.fixture(scope="module")
def frames():
    return movie(4, seed=1)


# ---------------------------------------------------------------- against the truth and the standard path

def test_finds_the_beads_inside_the_frame_to_three_hundredths_of_a_pixel(frames):
    oks, errs, spurious = [], [], 0
    for image, truth in frames:
        f = xy(fast_locate(image, BS, LS))
        ok, err = match(f, inside(truth, image.shape))
        oks.append(ok)
        errs.append(err)
        vis = truth["visible"]
        d, _ = cKDTree(np.c_[truth["x_px"][vis], truth["y_px"][vis]]).query(f)
        spurious += int((d > 1.5).sum())
    err = np.concatenate(errs)
    assert np.concatenate(oks).mean() >= 0.99        # measured 0.997 (the rest: highlights merged in one blob)
    assert np.sqrt((err ** 2).sum(1).mean()) <= 0.03  # measured 0.022 radial
    assert np.abs(err.mean(0)).max() < 0.006           # no systematic shift
    assert spurious <= len(frames)                     # measured 0-1 per frame


def test_agrees_with_binarise_and_locate_gaussian(frames):
    """Same estimator: the centres both paths find agree to a few thousandths of a pixel, and
    each path finds almost exactly the beads the other finds."""
    for image, _ in frames[:2]:
        fast = xy(fast_locate(image, BS, LS))
        slow = xy(locate(*binarise(image, BS), LS))
        ok, diff = match(fast, slow, radius=1.0)
        assert ok.mean() > 0.99 and match(slow, fast, radius=1.0)[0].mean() > 0.99
        assert np.sqrt((diff ** 2).sum(1).mean()) < 0.01  # measured 0.005 (different backgrounds)


def test_supports_only_the_settings_it_implements():
    assert supports(BS, LS)
    assert supports(BinariseSettings(method="fixed", threshold=20.0, background_px=15), LS)
    assert not supports(BinariseSettings(method="adaptive"), LS)
    assert not supports(BinariseSettings(background_px=0), LS)
    for method in ("binary", "grey", "disc", "trackpy"):
        assert not supports(BS, LocateSettings(method=method))


# ---------------------------------------------------------------- the estimator on drawn spots

def test_not_pixel_locked_on_a_spot_swept_across_a_pixel():
    errs = []
    for x0 in 30.0 + np.arange(21) / 20:
        img = spots((60, 60), [x0], [30.3], 120.0)
        f = fast_locate(img.astype(np.float32), BinariseSettings(method="fixed", threshold=20.0, background_px=15), LS)
        assert len(f) == 1
        errs.append([f.x_px[0] - x0, f.y_px[0] - 30.3])
    assert np.abs(errs).max() < 0.003  # the refine stops within 5e-3 px steps, a fraction of which is left


def test_blobs_touching_the_border_are_dropped_and_the_rest_unbiased():
    """Beads 0.5..8 px from each edge (centre to the frame's edge): a bead whose highlight reaches
    the outermost pixels is dropped; from ~3 px in, beads are found, without bias."""
    rows = cols = 220
    d = np.arange(0.5, 8.01, 0.5)
    along = 12.0 + 12.0 * np.arange(d.size)
    x = np.concatenate([d - 0.5, cols - 0.5 - d, along, along])
    y = np.concatenate([along, along, d - 0.5, rows - 0.5 - d])
    edge = np.tile(d, 4)
    img = camera(spots((rows, cols), x, y, 150.0), np.ones((rows, cols)), 18.0, 1.0, np.random.default_rng(3))
    f = fast_locate(img, BS, LS)
    ok, err = match(xy(f), np.c_[x, y], radius=2.0)
    assert ok[edge >= 3.5].all()      # the whole highlight in the frame: found
    assert not ok[edge <= 1.5].any()  # cut: dropped
    assert np.abs(err).max() < 0.05   # what is reported is not biased by the clipped window (noise ~0.01)
    assert len(f) == ok.sum()


def test_touching_highlights_give_one_centre_per_blob_separated_ones_two():
    img = spots((60, 100), [30.0, 34.6, 70.0, 78.5], [30.0, 30.4, 30.0, 30.0], [150.0, 110.0, 150.0, 110.0])
    img = camera(img, np.ones(img.shape), 18.0, 1.0, np.random.default_rng(1))
    f = fast_locate(img, BS, LS)
    ok, err = match(xy(f), np.array([[30.0, 30.0], [34.6, 30.4], [70.0, 30.0], [78.5, 30.0]]), radius=1.0)
    assert ok.tolist() == [True, False, True, True]  # the dimmer of the merged pair is not reported
    assert np.abs(err[1:]).max() < 0.1              # the separated pair is resolved
    assert len(f) == 3


def test_invert_and_sixteen_bit_frames_give_the_same_centres(frames):
    image = frames[0][0]
    pos = fast_locate(image, BS, LS)
    neg = fast_locate(255 - image, BinariseSettings(background_px=15, invert=True), LS)
    wide = fast_locate(image.astype(np.uint16) * 257, BS, LS)
    assert len(pos) > 300 and len(neg) == len(pos) == len(wide)
    np.testing.assert_allclose(neg.x_px, pos.x_px, atol=1e-4)
    np.testing.assert_allclose(wide.y_px, pos.y_px, atol=1e-4)


def test_no_beads_gives_empty_features():
    """Camera noise alone stays below the automatic level (>= 5 noise RMS above the pedestal)."""
    blank = camera(np.zeros((60, 80)), np.ones((60, 80)), 20.0, 2.0, np.random.default_rng(0))
    f = fast_locate(blank, BS, LS)
    assert len(f) == 0 and f.x_px.shape == f.area_px.shape == (0,)
    assert len(fast_locate(np.full((60, 80), 20, np.uint8), BS, LS)) == 0


# ---------------------------------------------------------------- the steps

def test_level_is_binarise_auto_level_and_otsu(frames):
    image = frames[0][0]
    sig = image.astype(np.float32) - smooth_background(image, 15)
    sample = sig[::3, ::3]
    assert signal_level(sig, "otsu") == pytest.approx(otsu_level(sample), abs=1e-3)
    assert signal_level(sig, "auto") == pytest.approx(auto_level(sample), abs=0.2)  # histogram median / MAD


def test_background_follows_uneven_illumination_without_touching_the_highlights():
    rows, cols = 120, 200
    yy, xx = np.mgrid[0:rows, 0:cols]
    light = 30.0 + 0.2 * xx + 0.1 * yy                     # a strong gradient: 40 grey levels across
    truth = np.array([[40.3, 50.7], [120.6, 80.2], [160.1, 30.9]])
    img = light + spots((rows, cols), truth[:, 0], truth[:, 1], 120.0) + np.random.default_rng(2).normal(0, 1, (rows, cols))
    bg = smooth_background(img, 15)
    resid = img - bg - spots((rows, cols), truth[:, 0], truth[:, 1], 120.0)
    # the opening on 15 px blocks sits a few noise RMS below the mean, or above it on this steep slope
    assert abs(np.median(resid)) < 3 and np.percentile(np.abs(resid - np.median(resid)), 99) < 6
    f = fast_locate(img, BS, LS)
    ok, err = match(xy(f), truth)
    assert ok.all() and len(f) == 3 and np.abs(err).max() < 0.03


def test_crop_spans_keep_every_bead_of_the_frames_they_come_from(frames):
    image, _ = frames[0]
    full = fast_locate(image, BS, LS)
    span = crop_spans(full.x_px, full.y_px, image.shape, 26.0)
    assert span.shape == (image.shape[0], 2) and (span[:, 1] >= span[:, 0]).all()
    assert (span[:, 1] - span[:, 0]).sum() < 0.8 * image.size  # the area above the surface is left out
    for k in (0, 3):
        a = fast_locate(frames[k][0], BS, LS)
        b = fast_locate(frames[k][0], BS, LS, row_spans=span)
        ok, diff = match(xy(b), xy(a), radius=0.5)
        assert ok.mean() > 0.995 and np.abs(diff).max() < 0.01
    np.testing.assert_array_equal(full_spans(3, 7), [[0, 7]] * 3)


def test_crop_spans_spread_each_row_over_the_margin_like_a_min_max_filter():
    """Row r's span covers the centres within m rows of r (scipy.ndimage's minimum/maximum_filter1d
    of size 2 m + 1, ends repeated), widened by m columns."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    rng = np.random.default_rng(8)
    x, y = rng.uniform(20, 200, 30), rng.uniform(40, 90, 30)
    rows, cols, m = 120, 260, 5
    span = crop_spans(x, y, (rows, cols), float(m))
    r, c = np.rint(y).astype(int), np.rint(x).astype(int)
    lo, hi = np.full(rows, cols + m), np.full(rows, -m - 1)
    np.minimum.at(lo, r, c)
    np.maximum.at(hi, r, c)
    want_lo = np.clip(minimum_filter1d(lo, 2 * m + 1, mode="nearest") - m, 0, cols)
    want_hi = np.maximum(np.clip(maximum_filter1d(hi, 2 * m + 1, mode="nearest") + m + 1, 0, cols), want_lo)
    np.testing.assert_array_equal(span, np.stack([want_lo, want_hi], 1))
    assert (span[:30, 1] == span[:30, 0]).all() and (span[int(y.max()) + m + 2:, 1] == span[int(y.max()) + m + 2:, 0]).all()
    inside = span[np.rint(y).astype(int)]
    assert ((inside[:, 0] <= x - m + 1) & (x + m - 1 <= inside[:, 1])).all()


def test_add_centres_is_np_add_at_with_clipped_cells():
    rng = np.random.default_rng(4)
    x = np.concatenate([rng.uniform(-1, 50, 500), [2.0, 2.0]])  # beyond the edges, and a repeated cell
    y = np.concatenate([rng.uniform(-1, 30, 500), [3.0, 3.0]])
    hist = np.zeros((30 * 4, 50 * 4), np.float32)
    add_centres(hist, x, y, 4)
    ref = np.zeros_like(hist)
    np.add.at(ref, (np.clip(((y + 0.5) * 4).astype(np.int64), 0, ref.shape[0] - 1),
                    np.clip(((x + 0.5) * 4).astype(np.int64), 0, ref.shape[1] - 1)), 1.0)
    np.testing.assert_array_equal(hist, ref)


def test_bad_frames_fail_loudly_and_tiny_frames_do_not_crash():
    from pipeline.errors import InputError

    img = np.full((40, 40), 20.0)
    img[5, 5] = np.nan
    with pytest.raises(InputError, match="NaN"):
        fast_locate(img, BS, LS)
    for shape in ((1, 1), (2, 50), (50, 2), (3, 3)):
        assert len(fast_locate(np.full(shape, 7, np.uint8), BS, LS)) == 0


def test_locate_frame_takes_the_fast_path_only_for_the_gaussian_estimator(frames):
    from pipeline.config.scene import scene_from_doc
    from pipeline.slice.slice_stage import locate_frame, slice_settings

    doc = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227}, "beads": {"diameter_mm": 3.0}}
    image = frames[0][0]
    st = slice_settings(scene_from_doc(doc))
    np.testing.assert_array_equal(locate_frame(image, st).x_px, fast_locate(image, st.binarise, st.locate).x_px)
    grey = slice_settings(scene_from_doc({**doc, "locate": {"method": "grey"}}))
    np.testing.assert_array_equal(locate_frame(image, grey).x_px, locate(*binarise(image, grey.binarise), grey.locate).x_px)


# ---------------------------------------------------------------- deblending crowded beads

def test_deblending_resolves_touching_highlights_with_one_maximum():
    truth = np.array([[30.0, 30.0], [33.9, 31.2], [70.0, 30.0], [75.0, 30.0]])  # 4.1 px and 5.0 px apart
    img = spots((60, 100), truth[:, 0], truth[:, 1], [150.0, 100.0, 150.0, 110.0])
    img = camera(img, np.ones(img.shape), 18.0, 1.0, np.random.default_rng(6))
    one = fast_locate(img, BS, LS)
    two = fast_locate(img, BS, LS, deblend=True)
    assert len(one) == 2 and len(two) == 4  # one centre per blob, or one per highlight
    ok, err = match(xy(two), truth, radius=1.0)
    assert ok.all() and np.abs(err).max() < 0.1
    ok1, err1 = match(xy(one), truth[[0, 2]], radius=1.0)
    assert ok1.all() and np.abs(err1).max() > 0.2  # the merged pair's centre is pulled towards the dimmer


def test_late_frames_of_a_developed_flow():
    """Later frames, once the layer has sheared: back beads pass behind front ones and are hidden
    while a front bead covers their centre (the porthole rule), so highlights stay >= ~d/2 apart
    and one centre per blob finds them; deblending finds them too."""
    late = movie(52, seed=1)[40:]
    res = {}
    for deblend in (False, True):
        oks, errs = [], []
        for image, truth in late:
            ok, err = match(xy(fast_locate(image, BS, LS, deblend=deblend)), inside(truth, image.shape))
            oks.append(ok)
            errs.append(err)
        e = np.concatenate(errs)
        res[deblend] = (np.concatenate(oks).mean(), np.sqrt((e ** 2).sum(1).mean()))
    for deblend in (False, True):
        assert res[deblend][0] >= 0.99 and res[deblend][1] <= 0.03, res
