"""Guessing the polarity, bead size and estimator from the frames (:mod:`pipeline.slice.autoparams`).

Truths: the renderers' bead sizes and polarities (synthetic.backlit, the synthetic slice movie's
~5 px highlights); on real frames, what the data sets are (tests/data/*/README): bulk_water's dark
~11 px colloids (trackpy's diameter 11), hydrogel's dark ~29 px beads.
"""
from __future__ import annotations

import logging
from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest

from pipeline.errors import InputError
from pipeline.frames import open_frames
from pipeline.slice.autoparams import Guess, guess_parameters, polarity_warning
from synthetic.backlit import BacklitRender, render_backlit

DATA = Path(__file__).resolve().parents[2] / "data"


@pytest.fixture(scope="module")
def highlights():
    from synthetic.slice_movie import SliceMovie, SliceRender

    movie = SliceMovie(SliceRender(n_frames=2, seed=1), fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)
    return [image for image, _ in movie]


def test_paper_highlights_are_bright_gaussian_spots(highlights):
    g = guess_parameters(highlights)
    assert isinstance(g, Guess) and not g.invert and g.method == "gaussian"
    assert 4.0 <= g.size_px <= 6.5  # the renderer's highlights: 3.7 sigma = 5 px
    assert g.polarity_ratio >= 1.5 and "bright beads" in g.reasons


@pytest.mark.parametrize("appearance, invert", [("dark", True), ("bright", False)])
def test_dense_packings_polarity_and_size(appearance, invert):
    img, t = render_backlit(BacklitRender(appearance=appearance, seed=5))
    g = guess_parameters(img)
    assert g.invert is invert and g.method == "dense"
    assert 24.0 <= g.size_px <= 36.0  # the two populations: 26 and 34 px
    assert "clearly" in g.reasons


def test_bulk_water_dark_colloids():
    frames = open_frames(DATA / "bulk_water")
    g = guess_parameters([frames.get_frame(i) for i in range(3)])
    assert g.invert and g.method == "disc" and g.size_px == 11.0  # trackpy's example diameter


def test_hydrogel_dark_beads():
    img = cv2.imread(str(DATA / "hydrogel" / "hydrogel_000.png"), cv2.IMREAD_GRAYSCALE)
    g = guess_parameters(img)
    assert g.invert and g.method == "dense" and 20.0 <= g.size_px <= 32.0


def test_a_blank_frame_is_refused_in_one_line():
    with pytest.raises(InputError, match="no round particles"):
        guess_parameters(np.full((64, 64), 100, np.uint8))


def test_wrong_explicit_polarity_is_flagged(highlights):
    img, _ = render_backlit(BacklitRender(seed=5))
    assert "try --invert" in polarity_warning(img, False, 30.0)
    assert polarity_warning(img, True, 30.0) is None
    assert "without --invert" in polarity_warning(highlights[0], True, 5.0)
    assert polarity_warning(highlights[0], False, 5.0) is None


def test_cli_size_and_invert_auto_are_decided_said_and_recorded(tmp_path, caplog):
    from pipeline.cli.main import main

    frames = tmp_path / "frames"
    frames.mkdir()
    img, t = render_backlit(BacklitRender(seed=5))
    cv2.imwrite(str(frames / "f_000.png"), img)
    out = tmp_path / "f.h5"
    with caplog.at_level(logging.INFO, logger="drumflow"):
        assert main(["locate", str(frames), "--size", "auto", "--invert", "auto", "--out", str(out)]) == 0
    assert any("chose size" in r.message and "invert on" in r.message for r in caplog.records)
    with h5py.File(out) as f:
        g = f["features"]
        assert g.attrs["invert_chosen"] and g.attrs["method_chosen"] == "dense"
        assert 24.0 <= g.attrs["size_px_chosen"] <= 36.0 and g.attrs["parameters_from"] == "guessed"
        assert len(g["x_px"]) == len(g["class"]) == len(g["resolved"]) > 150
        assert len(g.attrs["class_diameters_px"]) == 2
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="drumflow"):  # a bare --invert still means true: no warning
        assert main(["locate", str(frames), "--invert", "--size", "30", "--out", str(out), "--force", "-q"]) == 0
        assert main(["locate", str(frames), "--size", "30", "--out", str(out), "--force", "-q"]) == 0
    warnings = [r.message for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "dark particles on a bright background: try --invert" in warnings[0]


def test_scene_auto_is_resolved_once_from_the_first_frames(tmp_path, highlights, caplog):
    # truth: the slice renderer's bright ~5 px highlights
    from pipeline.config.scene import scene_from_doc
    from pipeline.slice.slice_stage import slice_settings

    frames = tmp_path / "frames"
    frames.mkdir()
    for k, img in enumerate(highlights):
        cv2.imwrite(str(frames / f"f_{k:03d}.png"), img)
    doc = {"scene": {"kind": "slice", "frames": str(frames), "fps": 1000.0, "pixel_size_mm": 0.227},
           "beads": {"diameter_mm": 3.0}, "locate": {"size_px": "auto"}, "binarise": {"invert": "auto"}}
    with caplog.at_level(logging.INFO, logger="drumflow"):
        s = slice_settings(scene_from_doc(doc))
        again = slice_settings(scene_from_doc(doc))
    assert s == again and not s.binarise.invert and s.locate.method == "gaussian"
    assert 4.0 <= s.locate.size_px <= 6.5
    assert sum("chose size" in r.message for r in caplog.records) == 1  # said once, not per resolution
