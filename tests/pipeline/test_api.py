"""The public API (pipeline.locate, batch, link, run_scene, load_results) against rendered truth,
trackpy's own functions on its tables, and the command line's agreement with it."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pandas as pd
import pytest
from scipy.spatial import cKDTree

import pipeline
from pipeline.config.scene import scene_from_doc
from synthetic.slice_movie import SliceMovie, SliceRender

PX, D, FPS = 0.227, 3.0, 1000.0
D_PX = D / PX
SCENE = {"scene": {"kind": "slice", "frames": "frames", "fps": FPS, "pixel_size_mm": PX}, "beads": {"diameter_mm": D}}


@pytest.fixture(scope="module")
def rendered():
    """30 frames of the default slice movie and each frame's truth."""
    movie = SliceMovie(SliceRender(seed=7, n_frames=30), fps=FPS, pixel_size_mm=PX, diameter_mm=D)
    frames, truth = [], []
    for image, t in movie:
        frames.append(image)
        truth.append(t)
    return np.stack(frames), truth


@pytest.fixture(scope="module")
def features(rendered):
    return pipeline.batch(rendered[0], 5)


def match(f: pd.DataFrame, t: dict, radius: float = 1.5):
    """(located index, truth index, distance) of each located feature's nearest visible true bead."""
    vis = np.flatnonzero(t["visible"])
    d, j = cKDTree(np.stack([t["x_px"][vis], t["y_px"][vis]], 1)).query(f[["x", "y"]].to_numpy())
    ok = d < radius
    return np.flatnonzero(ok), vis[j[ok]], d[ok]


def test_locate_finds_the_rendered_beads_in_trackpys_columns(rendered):
    frames, truth = rendered
    f = pipeline.locate(frames[0], 5)
    assert list(f.columns) == ["y", "x", "mass", "size", "area_px"]
    assert len(f) > 200 and (f["mass"] > 0).all() and (f["size"] > 0).all()
    i, j, d = match(f, truth[0])
    assert len(i) > 0.97 * len(f)                                # nearly every feature is a bead
    assert np.sqrt(np.mean(d ** 2)) < 0.15                       # x = column, y = row, (0, 0) pixel centre
    # minmass drops the dim ones only; RGB frames give the same centres
    light = pipeline.locate(frames[0], 5, minmass=float(f["mass"].median()))
    assert 0.3 * len(f) < len(light) < 0.7 * len(f) and (light["mass"] >= f["mass"].median()).all()
    rgb = pipeline.locate(np.repeat(frames[0][..., None], 3, axis=2), 5)
    assert np.allclose(rgb[["x", "y"]], f[["x", "y"]])


def test_locate_options_and_errors(rendered):
    frame = rendered[0][0]
    dark = pipeline.locate(255 - frame, 5, invert=True)
    assert abs(len(dark) - len(pipeline.locate(frame, 5))) < 0.05 * len(dark)
    for method in ("gaussian", "grey", "binary", "disc"):
        assert len(pipeline.locate(frame, 5, method=method)) > 150, method
    assert len(pipeline.locate(frame, 5, threshold=40.0)) > 150
    with pytest.raises(ValueError, match="diameter"):
        pipeline.locate(frame, 0)
    with pytest.raises(ValueError, match="threshold"):
        pipeline.locate(frame, 5, threshold="median")
    with pytest.raises(ValueError, match="method"):
        pipeline.locate(frame, 5, method="magic")


def test_batch_numbers_frames_as_the_movie_does(rendered, features):
    frames, _ = rendered
    assert list(features.columns) == ["y", "x", "mass", "size", "area_px", "frame"]
    assert sorted(features["frame"].unique()) == list(range(30))
    part = pipeline.batch(pipeline.open_frames(frames)[10:13], 5)
    assert sorted(part["frame"].unique()) == [10, 11, 12]
    same = features[features["frame"].between(10, 12)].reset_index(drop=True)
    pd.testing.assert_frame_equal(part, same)


def true_ids(t: pd.DataFrame, truth: list[dict]) -> np.ndarray:
    """The true bead id of each row of a tracks table (-1 where no visible bead is near)."""
    ids = np.full(len(t), -1)
    for k in range(len(truth)):
        rows = np.flatnonzero(t["frame"].to_numpy() == k)
        i, j, _ = match(t.iloc[rows], truth[k])
        ids[rows[i]] = truth[k]["id"][j]
    return ids


@pytest.mark.parametrize("join", [True, False])
def test_link_follows_the_rendered_beads(rendered, features, join):
    _, truth = rendered
    t = pipeline.link(features, D_PX / 2, join_windows=join)
    assert {"particle", "frame", "x", "y", "mass"} <= set(t.columns)
    assert not t.duplicated(["particle", "frame"]).any()
    per = t.groupby("particle")["frame"].agg(["min", "max", "count"])
    assert (per["count"] >= 5).all() and (per["count"] == per["max"] - per["min"] + 1).all()  # contiguous
    crossing = (per["min"] // 10 != per["max"] // 10).mean()
    if join:
        assert crossing > 0.3                                     # most long tracks go on across windows
    else:
        assert crossing == 0                                      # the paper's disjoint windows
    assert len(per) > 200
    # each particle is one true bead, joined across windows or not
    ids = true_ids(t, truth)
    pure = pd.Series(ids).groupby(t["particle"]).agg(lambda s: (s == s.mode()[0]).mean())
    assert pure.mean() > 0.99 and pure.min() > 0.5


def test_link_is_the_scene_runs_linker(rendered, features):
    """The same tracks as the slice stage's track stage on the same located frames."""
    from pipeline.slice.slice_stage import locate_frame, slice_settings, track_frames

    frames, _ = rendered
    settings = slice_settings(scene_from_doc(SCENE))
    parts = []
    track_frames(((k, locate_frame(f, settings)) for k, f in enumerate(frames)), frames.shape[1:], settings,
                 track_sink=lambda **c: parts.append(c))
    got = {key: np.concatenate([c[key] for c in parts]) for key in parts[0]}
    t = pipeline.link(features, settings.link.search_px, tolerance=settings.link.tolerance_px, join_windows=False)
    assert len(t) == len(got["frame"]) and t["particle"].nunique() == len(np.unique(got["track"]))
    ours = t.sort_values(["particle", "frame"])
    theirs = np.lexsort((got["frame"], got["track"]))
    np.testing.assert_array_equal(ours["frame"], got["frame"][theirs])
    np.testing.assert_allclose(ours[["x", "y"]].to_numpy(), np.stack([got["x_px"], got["y_px"]], 1)[theirs])


def test_trackpys_functions_take_links_table(features):
    import trackpy

    t = pipeline.link(features, D_PX / 2)
    kept = trackpy.filter_stubs(t, 5)
    assert len(kept) == len(t)                                    # link keeps tracks of >= min_length only
    assert len(trackpy.filter_stubs(t, 8)) < len(t)
    drift = trackpy.compute_drift(t)
    assert list(drift.columns) == ["y", "x"] and drift.index.max() == 29
    assert list(drift.index) == list(range(1, 30))               # every step, across windows too
    assert drift["x"].iloc[-1] > 1.0                              # the layer flows to the right
    first = t[t["frame"] < 10]                                    # one window: quick
    msd = trackpy.emsd(first, mpp=PX, fps=FPS, max_lagtime=5)
    assert len(msd) == 5 and (msd > 0).all() and msd.is_monotonic_increasing
    assert trackpy.imsd(first, PX, FPS, max_lagtime=3).shape[1] == first["particle"].nunique()


def test_drift_of_links_table_is_the_drift_of_the_true_trajectories(rendered, features):
    """trackpy.compute_drift on link's table equals it on the same rows labelled by true bead: the
    steps across window boundaries are in it (with the paper's disjoint windows they are lost)."""
    import trackpy

    _, truth = rendered
    t = pipeline.link(features, D_PX / 2)
    ids = true_ids(t, truth)
    ok = ids >= 0
    labelled = t[ok].assign(particle=ids[ok])
    ours, true = trackpy.compute_drift(t[ok]), trackpy.compute_drift(labelled)
    assert len(ours) == len(true) == 29
    np.testing.assert_allclose(ours.to_numpy(), true.to_numpy(), atol=0.02 * abs(true["x"].iloc[-1]))
    apart = trackpy.compute_drift(pipeline.link(features, D_PX / 2, join_windows=False))
    assert 10 not in apart.index and 20 not in apart.index     # no particle spans those steps


def test_link_takes_trackpys_features_and_drumflows(rendered, features):
    import trackpy

    frames, _ = rendered
    tp = trackpy.batch(frames[:10], 5, minmass=200, processes=1)
    t = pipeline.link(tp, D_PX / 2)
    assert t["particle"].nunique() >= 5 and {"ep", "signal"} <= set(t.columns)
    ours = features.rename(columns={"x": "x_px", "y": "y_px"})[["frame", "x_px", "y_px"]]
    a = pipeline.link(ours, D_PX / 2)
    b = pipeline.link(features, D_PX / 2)
    np.testing.assert_array_equal(a[["frame", "x", "y", "particle"]], b[["frame", "x", "y", "particle"]])
    with pytest.raises(ValueError, match="frame"):
        pipeline.link(features.drop(columns="frame"), 5)
    with pytest.raises(ValueError, match="min_length"):
        pipeline.link(features, 5, window=4, min_length=5)
    empty = pipeline.link(features[features["frame"] < 3], D_PX / 2)   # too few frames for a track
    assert len(empty) == 0 and "particle" in empty


def test_cli_and_api_find_the_same_features(tmp_path):
    """drumflow locate and pipeline.locate share their defaults (a real frame, --invert --size 11)."""
    from pathlib import Path

    from pipeline.cli.main import main

    bulk = Path(__file__).parents[1] / "data" / "bulk_water"
    out = tmp_path / "f.h5"
    assert main(["locate", str(bulk), "--invert", "--size", "11", "--out", str(out), "--quiet"]) == 0
    cli = pipeline.load_results(out).features
    frames = pipeline.open_frames(bulk)
    for k in (0, 4):
        api = pipeline.locate(frames[k], 11, invert=True)
        mine = cli[cli["frame"] == k]
        assert len(api) == len(mine) > 500, k
        np.testing.assert_allclose(api[["x", "y"]].to_numpy(), mine[["x_px", "y_px"]].to_numpy())
    f0 = pipeline.locate(frames[0], 11, invert=True)
    assert len(f0) == len(cli[cli["frame"] == 0])


def test_cli_and_api_agree_on_a_rendered_frame_at_the_default_size(tmp_path, rendered):
    import cv2

    from pipeline.cli.main import main

    d = tmp_path / "frames"
    d.mkdir()
    for k in range(2):
        cv2.imwrite(str(d / f"f{k}.png"), rendered[0][k])
    assert main(["locate", str(d), "--out", str(tmp_path / "f.h5"), "--quiet"]) == 0
    cli = pipeline.load_results(tmp_path / "f.h5").features
    api = pipeline.batch(d, 5)
    np.testing.assert_allclose(api[["frame", "x", "y"]].to_numpy(), cli[["frame", "x_px", "y_px"]].to_numpy())


def test_run_scene_writes_or_returns_the_results(tmp_path):
    from synthetic.slice_movie import render

    doc = dict(SCENE, render={"seed": 3, "n_frames": 80})
    cfg = render(doc, tmp_path / "movie")
    out = tmp_path / "slice.h5"
    r = pipeline.run_scene(cfg, out)                              # a TOML path, written atomically
    assert r.path == out and out.is_file() and r.slice is not None
    assert abs(r.slice.theta_deg - 35.0) < 1.0 and len(r.slice.profile) > 3
    r2 = pipeline.run_scene(pipeline.load_scene(cfg))              # a Scene, in a temporary file
    assert r2.path is None and r2.slice.gamma_dot_per_s == r.slice.gamma_dot_per_s
    with pytest.raises(Exception, match="exists"):
        pipeline.run_scene(cfg, out)
    assert pipeline.run_scene(cfg, out, force=True).slice.theta_deg == r.slice.theta_deg


def test_import_pipeline_is_light():
    code = ("import sys, pipeline; heavy = [m for m in ('numpy', 'pandas', 'cv2', 'h5py', 'numba', 'scipy') "
            "if m in sys.modules]; print(heavy); assert not heavy, heavy; "
            "assert pipeline.__all__ and callable(pipeline.locate)")
    subprocess.run([sys.executable, "-c", code], check=True)
