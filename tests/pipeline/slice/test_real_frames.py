"""Real frames: ``drumflow locate --invert --size 11`` agrees with trackpy.

tests/data/bulk_water holds 5 real microscope frames (640x424, dark ~11 px particles on a bright,
noisy background; frames 0-4 of trackpy's bulk_water example).  Done-when: of trackpy's features
(``trackpy.locate(frame, 11, invert=True)``) brighter than its median mass, >= 90 % have one of
our centres within 0.5 px, on every frame.

Run this file as a script to print the figures per frame:
``python tests/pipeline/slice/test_real_frames.py [FRAMES_DIR]``.
"""
from __future__ import annotations

import sys
import warnings
from pathlib import Path

import h5py
import numpy as np
import pytest
from scipy.spatial import cKDTree

from pipeline.frames import open_frames
from pipeline.config.scene import scene_from_doc
from pipeline.slice.slice_stage import locate_frame, slice_settings

FRAMES = Path(__file__).resolve().parents[2] / "data" / "bulk_water"
SIZE_PX = 11.0


def trackpy_bright(frame: np.ndarray) -> np.ndarray:
    """(m, 2) centres of trackpy's features brighter than its median mass."""
    import trackpy as tp

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ft = tp.locate(frame, int(SIZE_PX), invert=True)
    return ft.loc[ft["mass"] > ft["mass"].median(), ["x", "y"]].to_numpy()


def agreement(ours_xy: np.ndarray, theirs_xy: np.ndarray) -> tuple[float, float]:
    """Fractions of ``theirs`` with one of ``ours`` within 0.5 px and within 2 px."""
    d, _ = cKDTree(ours_xy).query(theirs_xy)
    return float(np.mean(d < 0.5)), float(np.mean(d < 2.0))


def command_settings(frames_dir: Path):
    """The settings ``drumflow locate FRAMES --invert --size 11`` resolves (scene defaults otherwise)."""
    doc = {"scene": {"kind": "slice", "frames": str(frames_dir), "fps": 1.0, "pixel_size_mm": 1.0},
           "beads": {"diameter_mm": 2 * SIZE_PX}, "binarise": {"invert": True}, "locate": {"size_px": SIZE_PX}}
    return slice_settings(scene_from_doc(doc))


@pytest.fixture(scope="module")
def frames():
    src = open_frames(FRAMES)
    return [src.get_frame(i) for i in range(len(src))]


@pytest.fixture(scope="module")
def reference(frames):
    return [trackpy_bright(f) for f in frames]


def test_the_frames_are_the_real_ones(frames):
    assert len(frames) == 5 and frames[0].shape == (424, 640) and frames[0].dtype == np.uint8


def test_locate_agrees_with_trackpy_on_every_real_frame(frames, reference):
    st = command_settings(FRAMES)
    assert st.locate.method == "disc"  # auto picks the disc estimator for 11 px particles
    for k, (frame, ref) in enumerate(zip(frames, reference)):
        f = locate_frame(frame, st)
        within_half, within_two = agreement(np.c_[f.x_px, f.y_px], ref)
        assert within_half >= 0.90, f"frame {k}: {within_half:.3f} within 0.5 px"  # measured 0.965-0.981
        assert within_two >= 0.97, f"frame {k}: {within_two:.3f} within 2 px"      # measured >= 0.99
        assert 0.8 * len(ref) * 2 < len(f) < 1.5 * len(ref) * 2  # about as many features as trackpy's


def test_the_gaussian_window_of_the_same_size_does_not(frames, reference):
    """Why ``auto`` switches to the disc: the sigma = 3 px Gaussian window (size 11) agrees far less."""
    st = command_settings(FRAMES)
    from dataclasses import replace

    gauss = replace(st, locate=replace(st.locate, method="gaussian"))
    f = locate_frame(frames[0], gauss)
    assert agreement(np.c_[f.x_px, f.y_px], reference[0])[0] < 0.7  # measured 0.56


def test_drumflow_locate_command_writes_the_agreeing_features(tmp_path, reference):
    from pipeline.cli.main import main

    out = tmp_path / "bw.h5"
    assert main(["locate", "-q", str(FRAMES), "--invert", "--size", "11", "--out", str(out)]) == 0
    with h5py.File(out, "r") as h5:
        frame = h5["features/frame"][:]
        x, y = h5["features/x_px"][:], h5["features/y_px"][:]
        assert h5["features/x_px"].attrs["units"] == "px"
    assert set(np.unique(frame)) == set(range(len(reference)))
    for k, ref in enumerate(reference):
        on = frame == k
        assert agreement(np.c_[x[on], y[on]], ref)[0] >= 0.90


def figures(frames_dir: Path) -> None:
    """Print the agreement per frame for our disc (the default at 11 px) and Gaussian estimators."""
    from dataclasses import replace

    st = command_settings(frames_dir)
    src = open_frames(frames_dir)
    rows = []
    for k in range(len(src)):
        frame = src.get_frame(k)
        ref = trackpy_bright(frame)
        f = locate_frame(frame, st)
        g = locate_frame(frame, replace(st, locate=replace(st.locate, method="gaussian")))
        rows.append((*agreement(np.c_[f.x_px, f.y_px], ref), agreement(np.c_[g.x_px, g.y_px], ref)[0]))
        print(f"frame {k:2d}: disc {rows[-1][0]:.3f} within 0.5 px, {rows[-1][1]:.3f} within 2 px; "
              f"gaussian {rows[-1][2]:.3f} within 0.5 px")
    r = np.array(rows)
    print(f"min over frames: disc {r[:, 0].min():.3f} (0.5 px), {r[:, 1].min():.3f} (2 px); gaussian {r[:, 2].min():.3f}")


if __name__ == "__main__":
    figures(Path(sys.argv[1]) if len(sys.argv) > 1 else FRAMES)
