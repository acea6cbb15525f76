"""The drawings to check an analysis by eye: circles where the features are, of their size; tracks as
lines; histograms that count every feature.  The truth is hand-placed features and tracks."""
import math

import cv2
import numpy as np
import pandas as pd
import pytest

from pipeline.errors import InputError
from pipeline.report import overlay


def coloured(img: np.ndarray, rgb) -> np.ndarray:
    """(rows, cols) bool: the pixels of exactly colour ``rgb``."""
    return np.all(img == np.array(rgb, np.uint8), axis=2)


def test_circles_sit_on_the_features_with_their_size():
    # hand-placed: two features with radii 3 and 4 px (size = r / sqrt 2), one at a sub-pixel centre
    feats = pd.DataFrame({"x": [10.0, 30.5], "y": [12.0, 20.25], "size": [3 / math.sqrt(2), 4 / math.sqrt(2)],
                          "mass": [1.0, 2.0]})
    frame = np.full((40, 60), 100, np.uint16)
    img = overlay.draw_detections(frame, feats)
    assert img.shape == (40, 60, 3) and img.dtype == np.uint8
    on = coloured(img, overlay.DETECTION_RGB)
    rows, cols = np.nonzero(on)
    dist = np.min([np.abs(np.hypot(cols - x, rows - y) - r) for x, y, r in ((10.0, 12.0, 3.0), (30.5, 20.25, 4.0))], 0)
    assert len(rows) > 30 and dist.max() <= 1.0  # every drawn pixel is on one of the two rings
    for x, y, r in ((10.0, 12.0, 3.0), (30.5, 20.25, 4.0)):
        for a in np.linspace(0, 2 * np.pi, 12, endpoint=False):  # and each ring is drawn all round
            c, rr = int(round(x + r * np.cos(a))), int(round(y + r * np.sin(a)))
            assert on[rr - 1:rr + 2, c - 1:c + 2].any(), (x, y, a)
    assert not on[12, 10] and not on[20, 30]  # hollow circles: the centres stay visible


def test_the_class_column_picks_the_colour_and_area_gives_the_radius():
    feats = pd.DataFrame({"x_px": [10.0, 40.0], "y_px": [10.0, 10.0], "area_px": [math.pi * 9, math.pi * 9],
                          "resolved": [0, 1]})
    np.testing.assert_allclose(overlay.radii_px(feats), [3.0, 3.0])
    img = overlay.draw_detections(np.zeros((20, 50), np.uint8), feats)
    first, second = coloured(img, overlay.CLASS_RGB[0]), coloured(img, overlay.CLASS_RGB[1])
    assert first[:, :25].any() and not first[:, 25:].any()
    assert second[:, 25:].any() and not second[:, :25].any()


def test_tracks_are_lines_through_their_points_in_frame_order():
    # a track along row 5 from x = 5 to 25 (given out of frame order), and a one-point track (no line)
    tracks = pd.DataFrame({"x": [25.0, 5.0, 15.0, 40.0], "y": [5.0, 5.0, 5.0, 15.0], "frame": [2, 0, 1, 0],
                           "particle": [1, 1, 1, 2]})
    img = overlay.draw_tracks(np.zeros((20, 50), np.uint8), tracks)
    on = coloured(img, overlay.TRACK_RGB)
    assert on[5, 5:26].all() and on.sum() == 21  # exactly the 21 pixels of the segment


def test_the_subpixel_histogram_counts_every_finite_centre_once():
    # fractional parts by hand: x -> 0.05, 0.15, 0.95, 0.55 (NaN skipped); y -> 0.0, 0.0, 0.5, 0.999, 0.0
    feats = pd.DataFrame({"x": [0.05, 1.15, 2.95, 3.55, np.nan], "y": [4.0, 7.0, 2.5, 1.999, 3.0]})
    h = overlay.subpixel_histogram(feats, bins=10)
    assert h.x_counts.tolist() == [1, 1, 0, 0, 0, 1, 0, 0, 0, 1]
    assert h.y_counts.tolist() == [3, 0, 0, 0, 0, 1, 0, 0, 0, 1]
    np.testing.assert_allclose(h.edges, np.linspace(0, 1, 11))
    fig = overlay.subpixel_figure(h)
    heights = [sum(p.get_height() for p in ax.patches) for ax in fig.axes]
    assert heights == [4, 5]


def test_the_size_and_mass_histograms_hold_every_feature():
    rng = np.random.default_rng(0)
    feats = pd.DataFrame({"x": rng.uniform(0, 10, 200), "y": rng.uniform(0, 10, 200),
                          "size": rng.uniform(1, 3, 200), "mass": rng.uniform(10, 50, 200)})
    fig = overlay.size_mass_histogram(feats, bins=15)
    size_ax, mass_ax = fig.axes
    assert sum(p.get_height() for p in size_ax.patches) == 200
    assert sum(p.get_height() for p in mass_ax.patches) == 200


def test_grey_levels_are_stretched_to_8_bits():
    frame = np.linspace(1000, 3000, 400).reshape(20, 20).astype(np.uint16)
    rgb = overlay.to_rgb(frame)
    assert rgb.shape == (20, 20, 3) and rgb.min() == 0 and rgb.max() == 255
    assert (rgb[..., 0] == rgb[..., 1]).all()


def test_png_written_atomically_and_refused_without_force(tmp_path):
    img = overlay.draw_detections(np.zeros((16, 24), np.uint8), pd.DataFrame({"x": [8.0], "y": [8.0]}))
    path = overlay.write_png(tmp_path / "o.png", img)
    back = cv2.imread(str(path), cv2.IMREAD_COLOR)[:, :, ::-1]
    assert (back == img).all()
    with pytest.raises(InputError, match="exists"):
        overlay.write_png(path, img)
    overlay.write_png(path, np.zeros_like(img), force=True)
    assert cv2.imread(str(path)).max() == 0
    assert [p.name for p in tmp_path.iterdir()] == ["o.png"]  # no temporary file left


def test_the_run_overlay_is_named_after_the_output():
    assert overlay.run_overlay_path("out/slice.h5").as_posix() == "out/slice.overlay.png"
