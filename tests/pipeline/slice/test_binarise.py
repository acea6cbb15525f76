"""Tests of pipeline/slice/binarise.py: thresholds, background removal, invert, the band-pass."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.slice.binarise import BinariseSettings, auto_level, band_pass, binarise, otsu_level, remove_background
from synthetic.slice_movie import SliceMovie, SliceRender, in_frame
from synthetic.spots import camera, draw_spots, illumination_field


def slice_frame(seed: int = 0, **render) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First frame of a seeded slice movie: image, (m, 2) visible in-frame centres, their amplitudes."""
    movie = SliceMovie(SliceRender(n_frames=1, seed=seed, **render), fps=1000.0, pixel_size_mm=0.227,
                       diameter_mm=3.0)
    image, truth = next(iter(movie))
    vis = truth["visible"] & in_frame(truth["x_px"], truth["y_px"], image.shape, 3)
    return image, np.c_[truth["x_px"][vis], truth["y_px"][vis]], movie.amp[vis]


def in_mask(mask: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """True where the pixel holding each centre is on in the mask."""
    return mask[np.rint(xy[:, 1]).astype(int), np.rint(xy[:, 0]).astype(int)] > 0


def test_otsu_separates_two_populations():
    rng = np.random.default_rng(0)
    low, high = rng.normal(10, 5, 5000), rng.normal(100, 5, 5000)
    level = otsu_level(np.concatenate([low, high]).astype(np.float32))
    assert low.max() < level < high.min()  # well separated: a level in the gap
    overlapping = np.concatenate([rng.normal(10, 20, 20000), rng.normal(100, 20, 20000)]).astype(np.float32)
    assert 50 < otsu_level(overlapping) < 60  # equal sizes and widths: the midpoint, 55
    assert otsu_level(np.full(10, 3.0, np.float32)) == 3.0  # flat image: no split, no NaN


def test_auto_level_lies_between_the_noise_floor_and_otsu():
    rng = np.random.default_rng(1)
    background = rng.normal(0, 2, 20000)
    img = np.concatenate([background, rng.normal(150, 10, 500), rng.normal(60, 6, 500)]).astype(np.float32)
    level = auto_level(img)
    assert level <= otsu_level(img)
    assert level >= 5 * 2 * 0.9            # >= 5 noise RMS above the pedestal (noise 2)
    assert level < 40                      # below the dim population (60), which Otsu may cut


@pytest.mark.parametrize("illumination, kept", [(0.35, 1.0), (0.8, 0.995)])
def test_uneven_illumination_loses_no_beads(illumination, kept):
    """Every visible bead's centre is in the mask, dim back beads included, under uneven light.

    At the extreme strength 0.8 the darkest corner is lit at ~20 %: a back bead there can fall
    below half Otsu's level (measured: 1 of 434 lost).
    """
    image, truth, _ = slice_frame(seed=2, illumination=illumination)
    mask, signal = binarise(image, BinariseSettings(background_px=15))
    assert in_mask(mask, truth).mean() >= kept
    # the top-hat flattens the background: medians of the bead-free pixels in 4 x 4 tiles agree
    far = mask == 0
    tiles = [(slice(i, i + 58), slice(j, j + 120)) for i in range(0, 232, 58) for j in range(0, 480, 120)]
    spread = lambda img: np.ptp([np.median(img[t][far[t]]) for t in tiles])
    assert spread(signal) < 1.5   # measured 0.8
    assert spread(image) > 10     # the raw frame's background varies by 11-26 grey levels


def test_top_hat_keeps_the_highlight_height_under_a_gradient():
    rows, cols = 80, 120
    x, y = np.array([20.3, 60.7, 100.1]), np.array([40.2, 39.6, 40.5])
    spots = draw_spots((rows, cols), x, y, np.full(3, 100.0), np.full(3, 1.35))
    gain = illumination_field((rows, cols), 0.0) * np.linspace(0.6, 1.4, cols)[None]
    img = camera(spots, gain, 20.0, 0.0, np.random.default_rng(0))
    sig = remove_background(img, BinariseSettings(background_px=15))
    for xi, yi, g in zip(x, y, gain[0, np.rint(x).astype(int)]):
        peak = sig[int(round(yi)) - 1:int(round(yi)) + 2, int(round(xi)) - 1:int(round(xi)) + 2].max()
        expected = spots[int(round(yi)) - 1:int(round(yi)) + 2, int(round(xi)) - 1:int(round(xi)) + 2].max() * g
        assert abs(peak - expected) < 0.08 * expected + 1.0


def test_invert_gives_the_same_mask_and_signal_for_dark_particles():
    image, truth, _ = slice_frame(seed=3)
    mask, signal = binarise(image, BinariseSettings(background_px=15))
    mask_i, signal_i = binarise(255 - image, BinariseSettings(background_px=15, invert=True))
    np.testing.assert_array_equal(mask_i, mask)
    np.testing.assert_allclose(signal_i, signal, atol=1e-4)
    # without invert, the dark particles are background: their centres are not in the mask
    mask_wrong, _ = binarise(255 - image, BinariseSettings(background_px=15))
    assert in_mask(mask_wrong, truth).mean() < 0.2  # measured 0.08 (noise blobs)


def test_sixteen_bit_frames_binarise_like_eight_bit():
    image, truth, _ = slice_frame(seed=4)
    mask8, sig8 = binarise(image, BinariseSettings(background_px=15))
    mask16, sig16 = binarise(image.astype(np.uint16) * 257, BinariseSettings(background_px=15))
    assert (mask16 != mask8).mean() < 1e-3  # the same up to histogram-bin rounding
    np.testing.assert_allclose(sig16, sig8 * 257, rtol=1e-5, atol=1e-2)


def test_fixed_and_adaptive_thresholds():
    image, truth, _ = slice_frame(seed=5)
    settings = BinariseSettings(method="fixed", threshold=30.0, background_px=15)
    mask, signal = binarise(image, settings)
    np.testing.assert_array_equal(mask > 0, signal > 30.0)
    assert set(np.unique(mask)) <= {0, 255} and mask.dtype == np.uint8 and signal.dtype == np.float32
    mask_a, _ = binarise(image, BinariseSettings(method="adaptive", background_px=15, block_px=21))
    assert in_mask(mask_a, truth).mean() >= 0.99
    mask_o, _ = binarise(image, BinariseSettings(method="otsu", background_px=15))
    mask_auto, _ = binarise(image, BinariseSettings(background_px=15))
    assert in_mask(mask_auto, truth).mean() >= in_mask(mask_o, truth).mean()  # auto keeps the dim ones


def test_band_pass_removes_slow_variations_and_keeps_particles():
    rows, cols = 60, 80
    yy, xx = np.mgrid[0:rows, 0:cols].astype(np.float32)
    ramp = 40 + 0.7 * xx - 0.3 * yy
    # both filters preserve linear functions exactly, so a ramp band-passes to 0 (inside the frame)
    assert np.abs(band_pass(ramp, 11, 1.0)[8:-8, 8:-8]).max() < 1e-3
    assert np.abs(band_pass(np.full((rows, cols), 9.0, np.float32), 11, 1.0)).max() < 1e-4
    spot = draw_spots((rows, cols), [40.3], [30.6], [50.0], [1.35]).astype(np.float32)
    bp = band_pass(spot + ramp, 11, 1.0)
    assert bp.min() >= 0.0 and bp.dtype == np.float32
    assert np.unravel_index(np.argmax(bp), bp.shape) == (31, 40)
    assert bp.sum() > 0.3 * spot.sum()  # most of the particle survives (the box mean removes its base)
    # white noise: the sigma = 1 px noise filter divides its RMS by ~2 sqrt(pi) = 3.5
    noise = np.random.default_rng(0).normal(0, 10, (200, 200)).astype(np.float32)
    import cv2

    smooth = cv2.GaussianBlur(noise, (0, 0), 1.0)
    assert 2.8 < noise.std() / smooth.std() < 4.0
    assert band_pass(noise, 11, 1.0).std() < noise.std() / 4
