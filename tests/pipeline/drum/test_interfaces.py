"""Section V interfaces on rendered half-drum movies: H, S against the renderer's truth."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.frames import open_frames
from pipeline.drum.axis import ViewGeometry, find_axis, frame_stats
from pipeline.drum.interfaces import RPM, ExtractSettings, Profiles, changed, extract_interfaces, rotation_warp, stitch

BEAD_PX = 3.0 / 0.468
SETTINGS = ExtractSettings(bursts=2)


def central_errors(prof: Profiles, truth: dict) -> tuple[np.ndarray, np.ndarray]:
    """H and S minus the truth over the central 80 % of the layer in view (mm)."""
    order = np.argsort(truth["X_mm"])
    X_t = truth["X_mm"][order]
    in_view = X_t[(X_t >= prof.X_mm[0]) & (X_t <= prof.X_mm[-1])]
    a, b = in_view.min(), in_view.max()
    m = (prof.X_mm > a + 0.1 * (b - a)) & (prof.X_mm < b - 0.1 * (b - a))
    dH = prof.H_mm[m] - np.interp(prof.X_mm[m], X_t, truth["H_mm"][order])
    dS = prof.S_mm[m] - np.interp(prof.X_mm[m], X_t, truth["S_mm"][order])
    return dH, dS


def rms(a: np.ndarray) -> float:
    return float(np.sqrt(np.mean(a ** 2)))


@pytest.mark.parametrize("movie", ["right3", "left6_mirrored"])
def test_interfaces_match_the_truth(movie, request, view_of):
    src, geom, truth = view_of(request.getfixturevalue(movie))
    prof = extract_interfaces(src, geom, SETTINGS, bead_px=BEAD_PX)
    dH, dS = central_errors(prof, truth)
    assert np.isfinite(dH).mean() > 0.95 and np.isfinite(dS).mean() > 0.95
    assert rms(dH[np.isfinite(dH)]) < 1.5
    assert rms(dS[np.isfinite(dS)]) < 1.5
    assert np.nanmedian(prof.H_std_mm) < 1.5  # spread over bursts, finite where both bursts saw it
    assert prof.n_bursts == 2 and len(prof.X_mm) == 480


def test_rotation_compensation_keeps_the_bed_still(left6_mirrored, view_of):
    """Turned back with the drum the bed does not change; not turned, it is taken for flow."""
    src, geom, truth = view_of(left6_mirrored)
    f0, f2 = src.get_frame(0), src.get_frame(2)
    rows, cols = np.mgrid[0:f0.shape[0], 0:f0.shape[1]]
    X = (cols - geom.centre_px[0]) * 0.468
    Z = (geom.centre_px[1] - rows) * 0.468
    order = np.argsort(truth["X_mm"])
    bed = (Z < np.interp(X, truth["X_mm"][order], truth["H_mm"][order]) - 10) & (np.hypot(X, Z) < 215)
    w = cv2.warpAffine(f0, rotation_warp(geom, 2, (0, 0)), f0.shape[::-1], flags=cv2.INTER_CUBIC)
    assert (changed(w, f2, 25.0, None) | changed(f2, w, 25.0, None))[bed].mean() < 0.01
    assert (changed(f0, f2, 25.0, None) | changed(f2, f0, 25.0, None))[bed].mean() > 0.2

    still = extract_interfaces(src, geom, SETTINGS, bead_px=BEAD_PX)
    moving = extract_interfaces(src, geom, ExtractSettings(bursts=2, compensate_rotation=False,
                                                           threshold=still.threshold), bead_px=BEAD_PX)
    dH_still, _ = central_errors(still, truth)
    dH_moving, _ = central_errors(moving, truth)
    assert rms(dH_still[np.isfinite(dH_still)]) < 1.5
    # without compensation the bed joins the layer: H is lost (the region reaches the frame) or far off
    lost = ~np.isfinite(dH_moving)
    assert lost.mean() > 0.5 or rms(dH_moving[~lost]) > 5.0


def test_still_movie_has_no_layer(tmp_path):
    frames = tmp_path / "frames"
    frames.mkdir()
    rng = np.random.default_rng(0)
    still = np.clip(rng.normal(20, 2, (200, 240)), 0, 255).astype(np.uint8)
    for i in range(30):
        cv2.imwrite(str(frames / f"f{i:03d}.png"), still)
    src = open_frames(frames)
    geom = ViewGeometry((120.0, 100.0), 0.468, 225.0, 3 * RPM, 250.0)
    with pytest.raises(InputError, match="no flowing layer"):
        extract_interfaces(src, geom, ExtractSettings(bursts=1), bead_px=BEAD_PX, where=str(frames))
    with pytest.raises(InputError, match="fewer than one burst"):
        extract_interfaces(src, geom, ExtractSettings(burst_frames=40), bead_px=BEAD_PX)
    mean, spread = frame_stats(src, 25)
    with pytest.raises(InputError, match="nothing moves"):
        find_axis(mean, spread, geom.radius_px, BEAD_PX, "still")


def test_stitch_averages_the_overlap_and_keeps_gaps():
    def profile(X, H, S):
        n = len(X)
        return Profiles(X_mm=X, H_mm=H, S_mm=S, H_std_mm=np.full(n, 0.2), S_std_mm=np.full(n, 0.3),
                        n_bursts=2, threshold=10.0, centre_px=(0.0, 0.0))
    left_X = np.arange(-50.0, 5.0 + 1e-9, 0.5)
    right_X = np.arange(-4.75, 60.0, 0.5)
    line = lambda X, c: 0.5 * X + c  # noqa: E731
    right_H = line(right_X, 1.0)
    right_H[(right_X > 30) & (right_X < 35)] = np.nan
    out = stitch([profile(left_X, line(left_X, 0.0), line(left_X, 20.0)),
                  profile(right_X, right_H, line(right_X, 20.0))], 0.5)
    assert out.X_mm[0] == -50.0 and out.X_mm[-1] == pytest.approx(59.75, abs=0.5)
    over = (out.X_mm > -4.5) & (out.X_mm < 4.5)
    assert np.allclose(out.H_mm[over], line(out.X_mm[over], 0.5), atol=1e-9)  # the mean of 0 and 1
    only_right = (out.X_mm > 10) & (out.X_mm < 25)
    assert np.allclose(out.H_mm[only_right], line(out.X_mm[only_right], 1.0), atol=1e-9)
    assert np.all(np.isnan(out.H_mm[(out.X_mm > 31) & (out.X_mm < 34)]))
    assert np.allclose(out.S_mm[np.isfinite(out.S_mm)], line(out.X_mm[np.isfinite(out.S_mm)], 20.0), atol=1e-9)


def test_second_lag_measures_the_lag_bias_without_changing_lag_k(right3, view_of):
    """H from lag 2k (same pass) reads lower where the bed feeds the layer, by about |Omega| w k / fps
    more, growing towards the top point P; the lag-k profiles are exactly those without the check."""
    import dataclasses

    from pipeline.drum.interfaces import extrapolate_lag, lag_bias_rms_mm

    src, geom, truth = view_of(right3)
    prof = extract_interfaces(src, geom, SETTINGS, bead_px=BEAD_PX)
    alone = extract_interfaces(src, geom, dataclasses.replace(SETTINGS, lag_check=False), bead_px=BEAD_PX)
    assert (prof.lag_frames, prof.lag2_frames) == (8, 16) and alone.H_lag2_mm is None
    assert np.array_equal(prof.H_mm, alone.H_mm, equal_nan=True)
    assert np.array_equal(prof.S_mm, alone.S_mm, equal_nan=True)
    d = prof.H_lag2_mm - prof.H_mm
    X = prof.X_mm
    near_centre = np.nanmean(d[(X > 0) & (X < 50)])
    near_P = np.nanmean(d[(X > 150) & (X < 200)])
    bound = abs(geom.omega_rad_s) * 200.0 * prof.lag_frames / geom.fps  # |Omega| w k / fps at w = 200 mm
    assert -1.5 * bound < near_P < -0.5 and near_P < near_centre - 1.0
    zero = extrapolate_lag(prof)
    assert np.allclose(zero.H_mm, 2 * prof.H_mm - prof.H_lag2_mm, equal_nan=True)
    assert np.array_equal(zero.S_mm, prof.S_mm, equal_nan=True)
    assert lag_bias_rms_mm(prof) > 0.5 and math.isnan(lag_bias_rms_mm(alone)) and extrapolate_lag(alone) is None



def test_restore_highlight_offset_undoes_the_reach_correction_of_H_only():
    """remove_highlight_offset moves a sloping H up by r / cos(slope) (the parallel curve at the
    reach r), H(2k) and every burst with it, S down; restore_highlight_offset puts H, H(2k) and
    the bursts back exactly and leaves S corrected."""
    from pipeline.drum.interfaces import remove_highlight_offset, restore_highlight_offset

    X = np.arange(400) * 0.468
    H = -60.0 + 0.7 * X  # slope 0.7: 1 / cos = sqrt(1.49)
    S = H + 20.0
    bursts = np.stack([H + 0.1, H - 0.1])
    prof = Profiles(X_mm=X, H_mm=H, S_mm=S, H_std_mm=np.zeros_like(X), S_std_mm=np.zeros_like(X),
                    n_bursts=2, threshold=20.0, centre_px=(0.0, 0.0), H_bursts_mm=bursts,
                    S_bursts_mm=bursts + 20.0, H_lag2_mm=H - 1.0, lag2_frames=16)
    r_mm = 0.7
    moved = remove_highlight_offset(prof, r_mm, BEAD_PX)
    inner = slice(20, -20)  # away from the ends of the smoothing window
    np.testing.assert_allclose(moved.H_mm[inner] - H[inner], r_mm * math.sqrt(1.49), rtol=1e-9)
    np.testing.assert_allclose(moved.S_mm[inner] - S[inner], -r_mm * math.sqrt(1.49), rtol=1e-9)
    np.testing.assert_allclose(moved.H_lag2_mm - moved.H_mm, -1.0, atol=1e-12)
    back = restore_highlight_offset(moved)
    np.testing.assert_allclose(back.H_mm, H, atol=1e-12)
    np.testing.assert_allclose(back.H_lag2_mm, H - 1.0, atol=1e-12)
    np.testing.assert_allclose(back.H_bursts_mm, bursts, atol=1e-12)
    assert np.array_equal(back.S_mm, moved.S_mm) and back.H_reach_mm is None
    assert restore_highlight_offset(back) is back and restore_highlight_offset(prof) is prof  # none removed


def gaussian_spots(shape: tuple[int, int], centres: np.ndarray, sigma_px: float = 1.2) -> np.ndarray:
    """Grey image (float) of Gaussian highlights of 150 grey levels on a background of 20 at ``centres`` (n, 2) (col, row)."""
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    img = np.full(shape, 20.0)
    for x, y in centres:
        img += 150.0 * np.exp(-((cc - x) ** 2 + (rr - y) ** 2) / (2 * sigma_px ** 2))
    return img


@pytest.mark.parametrize("angle_deg", [0.58, -1.15, 1.73])
def test_turn_moves_highlights_to_their_rotated_places(angle_deg):
    """Turning a frame of highlights gives the frame of the highlights turned (the renderer's truth), to
    the interpolation error of a bicubic of a 1.2 px highlight, and matches cv2's bicubic warp."""
    rng = np.random.default_rng(3)
    shape, centre = (150, 230), (118.3, -40.6)  # the axis above the frame, as in a half-drum view
    pts = np.column_stack([rng.uniform(10, 220, 60), rng.uniform(10, 140, 60)])
    M = cv2.getRotationMatrix2D(centre, angle_deg, 1.0)
    moved = pts @ M[:, :2].T + M[:, 2]
    src = np.clip(np.rint(gaussian_spots(shape, pts)), 0, 255).astype(np.uint8)
    truth = gaussian_spots(shape, moved)
    from pipeline.drum.interfaces import turn
    out = turn(src, M, (shape[1], shape[0]))
    inner = np.s_[8:-8, 8:-8]  # highlights turned in from outside the frame are not in src
    err = out[inner].astype(float) - truth[inner]
    assert out.dtype == np.uint8 and out.shape == shape
    assert np.sqrt(np.mean(err ** 2)) < 1.0 and np.abs(err).max() < 8.0
    ref = cv2.warpAffine(src, M, (shape[1], shape[0]), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
    d = out.astype(int) - ref
    assert np.abs(d).max() <= 2 and np.sqrt(np.mean(d ** 2)) < 0.5  # cv2 included, border replicated
    # an output box of the crop (shift_warp) is the same part of the whole turned frame
    from pipeline.drum.interfaces import shift_warp
    box = turn(src, shift_warp(M, 37, 51), (90, 40))
    assert np.abs(box.astype(int) - out[51:91, 37:127]).max() <= 1


def test_one_pass_flags_equal_the_two_comparisons():
    """changed_either_u8 gives exactly changed(prev_w, cur) | changed(cur_b, prev) with a table threshold."""
    from pipeline.drum.interfaces import changed_either_u8
    rng = np.random.default_rng(5)
    cur, prev = (rng.integers(0, 256, (60, 80), dtype=np.uint8) for _ in range(2))
    prev_w, cur_b = (rng.integers(0, 256, (37, 53), dtype=np.uint8) for _ in range(2))
    table = np.clip(5 + np.arange(256) // 4, 0, 255).astype(np.uint8)
    c, p = cur[3:40, 7:60], prev[3:40, 7:60]  # the box at column 7, row 3
    want = changed(prev_w, c, table, None) | changed(cur_b, p, table, None)
    assert 0.05 < want.mean() < 0.95
    np.testing.assert_array_equal(changed_either_u8(prev_w, cur_b, cur, prev, 7, 3, table), want)


def test_compiled_comparison_flags_what_the_cv2_comparison_flags(right3, view_of):
    """One comparison (frames 10 - k and 10) over band pieces: the compiled path (compare_pieces) gives
    exactly compare_turned's flags piece by piece, and the flags of cv2's bicubic warps on all but a
    few pixels (those within a grey level of the threshold)."""
    from pipeline.drum.interfaces import auto_lag, compare_pieces, compare_turned, noise_threshold, pack_pieces, shift_warp
    src, geom, _ = view_of(right3)
    k = auto_lag(geom)
    prev, cur = src.get_frame(10 - k), src.get_frame(10)
    W = [rotation_warp(geom, k, (0, 0)), rotation_warp(geom, -k, (0, 0))]
    size = (cur.shape[1], cur.shape[0])
    table = noise_threshold(cv2.warpAffine(prev, W[0], size, flags=cv2.INTER_CUBIC,
                                           borderMode=cv2.BORDER_REPLICATE), cur, np.ones(cur.shape, bool))
    rects = [(y0, min(y0 + 32, cur.shape[0]), 40 + y0 // 4, 300 + y0 // 8) for y0 in range(0, cur.shape[0], 32)]
    pieces = [(y0, y1, x0, x1, [shift_warp(M, x0, y0) for M in W]) for y0, y1, x0, x1 in rects]
    fast = np.zeros(cur.shape, np.uint8)
    compare_pieces(prev, cur, pieces, table, None, fast)
    each = np.zeros(cur.shape, np.uint8)
    ref = np.zeros(cur.shape, np.uint8)
    for y0, y1, x0, x1, Ms in pieces:
        each[y0:y1, x0:x1] |= compare_turned(prev, cur, Ms, (x0, y0, x1, y1), table, None)
        pw, cb = (cv2.warpAffine(img, M, (x1 - x0, y1 - y0), flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
                  for img, M in zip((prev, cur), Ms))
        ref[y0:y1, x0:x1] |= changed(pw, cur[y0:y1, x0:x1], table, None) | changed(cb, prev[y0:y1, x0:x1], table, None)
    np.testing.assert_array_equal(fast, each)
    packed = np.zeros(cur.shape, np.uint8)  # the pieces packed once per burst: the same call
    compare_pieces(prev, cur, pieces, table, None, packed, pack_pieces(pieces))
    np.testing.assert_array_equal(packed, fast)
    far = [(y0, y1, x0, x1, [np.array([[0.6, -0.8, 0.0], [0.8, 0.6, 0.0]])] * 2) for y0, y1, x0, x1, _ in pieces]
    assert pack_pieces(far) is None and pack_pieces([]) is None  # turned too far: cv2's warps piece by piece
    assert ref.sum() > 500  # the layer's beads are flagged
    assert np.mean(fast != ref) < 0.002 and np.sum(fast != ref) < 0.02 * ref.sum()


def test_edges_within_a_closing_radius_of_the_frame_side_are_not_profile_points():
    """The dilation-erosion takes what lies beyond the array as set: a sloping edge meeting the
    frame's side stays dilated there, so those columns are dropped (not the ones near the rim)."""
    from pipeline.drum.interfaces import column_edges

    rows_n, cols_n = 60, 80
    region = np.zeros((rows_n, cols_n), bool)
    for c in range(cols_n):
        region[10:30 + c // 4, c] = True  # a layer whose lower edge slopes down to the right
    valid = np.ones_like(region)
    geom = ViewGeometry((40.0, -100.0), 0.5, 100.0, 0.3, 250.0)
    H0, S0 = column_edges(region, valid, (0, 0), cols_n, geom)
    H, S = column_edges(region, valid, (0, 0), cols_n, geom, reach_px=6)
    assert np.isfinite(H0).all() and np.isfinite(S0).all()
    assert np.isnan(H[:6]).all() and np.isnan(H[-6:]).all() and np.isnan(S[:6]).all()
    assert np.array_equal(H[6:-6], H0[6:-6]) and np.array_equal(S[6:-6], S0[6:-6])
