"""Run time against error for the elementary-slice analysis, beside trackpy on the same frames.

``python -m pipeline.cli.bench.slice_bench [--quick]`` prints the table; :func:`bench_slice` returns its rows for
``drumflow bench`` / ``python -m pipeline.cli.bench``.  A synthetic slice movie (480 x 234 px, ~400 beads,
the default parameters: theta 35 deg, gamma_dot 34 1/s, R 12 mm) is rendered once, decoded frames
are kept in memory, and every setting is timed on the same frames:

* ``slice-loc``: the centroid estimator (binary, grey, the Gaussian window through
  binarise + locate, the numba fast path with and without deblending of touching highlights,
  trackpy's refine from our blobs, trackpy's own locate), and ROI cropping of the area above the
  free surface; errors against the renderer's truth: the radial centroid RMS (px) and the fraction
  of the beads inside the frame (centre >= 3.5 px from the edge) that are missed, on the first
  100 frames (20 in ``--quick``, where the beads have not crowded yet: RMS ~0.022 instead of ~0.033).
* ``slice-link``: the linker (numba kernel, its k-d tree reference, trackpy's link) on the same
  fast-path features; error: the fraction of tracks that follow more than one true bead.
* ``slice``: the whole analysis (binarise, locate, link over windows, histogram, profiles, fit) as
  run by :func:`pipeline.slice.slice_stage.analyse_slice`, for the tracking window, the frame stride (frames
  of unused windows are not located), the fraction of frames in the centre histogram, ROI cropping,
  the standard locate path, and trackpy's locate + link feeding the same profile code; errors
  |theta - 35| (deg), |gamma_dot / 34 - 1| and |R - 12| (mm), averaged over three movies (seeds
  1-3; one in ``--quick``): a single movie's errors are mostly chance.
* ``slice-time``: CPU time and frames/s of each stage on the reference path (binarise + locate,
  k-d tree linker, ``np.add.at`` histogram) and on the numba kernels a run uses; no error.

``seconds`` is CPU time of this process (``time.process_time``, the best of ``repeat`` runs):
the analysis is single-threaded, so it is its cost on one core, independent of what else runs on
the machine; ``wall_seconds`` is beside it.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
import warnings
from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

TRUTH = {"theta_deg": 35.0, "gamma_dot_per_s": 34.0, "R_mm": 12.0, "lambda_creep_mm": 7.6}
SCENE = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227}, "beads": {"diameter_mm": 3.0}}
INSIDE_MARGIN_PX = 3.5   # a bead is inside the frame when its whole highlight is
CROP_MARGIN_D = 2.0      # ROI crop: bead diameters kept beyond the outermost centres of the first window


# ---------------------------------------------------------------------------------------- the movie

def render_movie(n_frames: int, seed: int = 1) -> tuple[list[np.ndarray], list[dict]]:
    """Decoded frames and per-frame truth (visible beads: id, x_px, y_px) of the default slice movie."""
    from synthetic.slice_movie import SliceMovie, SliceRender

    movie = SliceMovie(SliceRender(n_frames=n_frames, seed=seed), fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0)
    frames, truth = [], []
    for image, t in movie:
        vis = t["visible"]
        frames.append(image)
        truth.append({"id": t["id"][vis], "x_px": t["x_px"][vis], "y_px": t["y_px"][vis]})
    return frames, truth


def cpu(fn: Callable[[], object], repeat: int = 1) -> tuple[float, float, object]:
    """(best CPU seconds, wall seconds of that run, result) of ``repeat`` calls of ``fn``."""
    best, wall, out = math.inf, math.inf, None
    for _ in range(repeat):
        t0, w0 = time.process_time(), time.perf_counter()
        out = fn()
        dt = time.process_time() - t0
        if dt < best:
            best, wall = dt, time.perf_counter() - w0
    return best, wall, out


def row(stage: str, setting: str, seconds: float, n_frames: int, error_name: str = "", error: float = math.nan,
        default: bool = False, wall: float = math.nan) -> dict:
    return {"stage": stage, "setting": setting, "seconds": seconds, "frames_per_s": n_frames / seconds,
            "error_name": error_name, "error": error, "default": default, "wall_seconds": wall}


# ---------------------------------------------------------------------------------------- errors

def centroid_errors(found: list[np.ndarray], truth: list[dict], shape: tuple[int, int]) -> tuple[float, float]:
    """(radial RMS px of the matched beads inside the frame, fraction of them missed), within 1.5 px."""
    from synthetic.slice_movie import in_frame

    errs, oks = [], []
    for f, t in zip(found, truth):
        inside = in_frame(t["x_px"], t["y_px"], shape, INSIDE_MARGIN_PX)
        ref = np.c_[t["x_px"][inside], t["y_px"][inside]]
        if len(f) == 0:
            oks.append(np.zeros(len(ref), bool))
            continue
        d, i = cKDTree(f).query(ref, distance_upper_bound=1.5)
        ok = np.isfinite(d)
        oks.append(ok)
        errs.append(f[i[ok]] - ref[ok])
    e = np.concatenate(errs) if errs else np.zeros((0, 2))
    return float(np.sqrt((e ** 2).sum(1).mean())) if len(e) else math.nan, float(1 - np.concatenate(oks).mean())


def true_ids(points: np.ndarray, t: dict) -> np.ndarray:
    """The renderer's id of the bead nearest each found centre (within 1 px), else -1."""
    if len(points) == 0:
        return np.zeros(0, np.int64)
    d, i = cKDTree(np.c_[t["x_px"], t["y_px"]]).query(points, distance_upper_bound=1.0)
    ok = np.isfinite(d)
    return np.where(ok, t["id"][np.minimum(i, len(t["id"]) - 1)], -1)


def wrong_link_fraction(tracks: list[list[tuple[int, int]]], ids: list[np.ndarray]) -> float:
    """Fraction of tracks (lists of (frame, feature index)) that do not follow one true bead."""
    if not tracks:
        return math.nan
    wrong = 0
    for tr in tracks:
        seen = {int(ids[k][j]) for k, j in tr}
        wrong += len(seen) != 1 or -1 in seen
    return wrong / len(tracks)


def slice_errors(result) -> dict[str, float]:
    """The error to expect of each result: its deviation from the truth combined with its own standard
    error (ci95 / 1.96), so that a setting using fewer tracks is not credited with a lucky draw."""
    o, f = result.orientation, result.fit
    expect = lambda dev, ci95: math.hypot(dev, ci95 / 1.959964)
    return {"lambda_rel": expect(f.lambda_creep_mm / TRUTH["lambda_creep_mm"] - 1,
                                 f.lambda_creep_mm_ci95 / TRUTH["lambda_creep_mm"]),
            "theta_deg": expect(o.theta_deg - TRUTH["theta_deg"], o.theta_deg_ci95),
            "gamma_dot_rel": expect(f.gamma_dot_per_s / TRUTH["gamma_dot_per_s"] - 1,
                                    f.gamma_dot_per_s_ci95 / TRUTH["gamma_dot_per_s"]),
            "R_mm": expect(f.R_mm - TRUTH["R_mm"], f.R_mm_ci95)}


# ---------------------------------------------------------------------------------------- the analyses

def analyse(frames: list[np.ndarray], settings, locate_one: Callable | None = None):
    """The slice analysis with the frames of unused windows (stride) and not in the histogram left
    unlocated; ``locate_one(frame)`` defaults to :func:`pipeline.slice.slice_stage.locate_frame`."""
    from pipeline.slice.slice_stage import analyse_tracking, frames_of_windows, locate_frame, track_frames

    locate_one = locate_one or (lambda f: locate_frame(f, settings))
    w, n = settings.link.window, len(frames)
    needed = frames_of_windows(n, w, settings.stride) | frames_of_windows(n, w, round(1 / settings.frame_fraction))
    located = ((k, locate_one(f) if needed[k] else None) for k, f in enumerate(frames))
    return analyse_tracking(track_frames(located, frames[0].shape, settings), settings)


def crop_for(frames: list[np.ndarray], settings) -> np.ndarray:
    """Row spans around the beads of the first window (plus CROP_MARGIN_D bead diameters)."""
    from pipeline.slice.fastlocate import crop_spans
    from pipeline.slice.slice_stage import locate_frame

    feats = [locate_frame(f, settings) for f in frames[:settings.link.window]]
    x = np.concatenate([f.x_px for f in feats])
    y = np.concatenate([f.y_px for f in feats])
    d_px = settings.diameter_mm / settings.pixel_size_mm
    return crop_spans(x, y, frames[0].shape, CROP_MARGIN_D * d_px)


# ---------------------------------------------------------------------------------------- the benches

def bench_locate(frames, truth, settings, repeat: int) -> list[dict]:
    from pipeline.cli.bench.trackpy_peer import trackpy_locate
    from pipeline.slice.binarise import binarise
    from pipeline.slice.fastlocate import fast_locate
    from pipeline.slice.locate import locate
    from pipeline.slice.slice_stage import locate_frame

    bs, ls = settings.binarise, settings.locate
    spans = crop_for(frames, settings)
    xy = lambda f: np.c_[f.x_px, f.y_px]
    methods = {
        "binary (binarise + locate)": lambda im: xy(locate(*binarise(im, bs), _with(ls, "binary"))),
        "grey (binarise + locate)": lambda im: xy(locate(*binarise(im, bs), _with(ls, "grey"))),
        "gaussian (binarise + locate)": lambda im: xy(locate(*binarise(im, bs), _with(ls, "gaussian"))),
        "gaussian, fast path, whole frame": lambda im: xy(locate_frame(im, settings)),
        "gaussian, fast path, ROI crop (default)": lambda im: xy(fast_locate(im, bs, ls, row_spans=spans)),
        "gaussian, fast path, deblended": lambda im: xy(fast_locate(im, bs, ls, deblend=True)),
        "trackpy refine from our blobs": lambda im: xy(locate(*binarise(im, bs), _with(ls, "trackpy"))),
        "trackpy.locate (peer)": lambda im: trackpy_locate(im)[["x", "y"]].to_numpy(),
    }
    rows = []
    n = len(frames)
    for name, fn in methods.items():
        fn(frames[0])  # compile / import
        t, w, found = cpu(lambda: [fn(im) for im in frames], repeat)
        rms, missed = centroid_errors(found, truth, frames[0].shape)
        default = name.endswith("(default)")  # a run crops each window to where beads were
        rows.append(row("slice-loc", name, t, n, "centroid_rms_px", rms, default, w))
        rows.append(row("slice-loc", name, t, n, "missed_fraction", missed, default, w))
    return rows


def _with(ls, method: str):
    from dataclasses import replace

    return replace(ls, method=method)


def bench_link(frames, truth, settings, repeat: int) -> list[dict]:
    from pipeline.slice.link import link_window, link_window_kdtree
    from pipeline.slice.slice_stage import locate_frame
    import pandas as pd

    lk = settings.link
    pts = [np.c_[f.x_px, f.y_px] for f in (locate_frame(im, settings) for im in frames)]
    ids = [true_ids(p, t) for p, t in zip(pts, truth)]
    starts = range(0, len(pts) - lk.min_length + 1, lk.window)
    rows = []
    n = len(frames)
    for name, linker in (("numba kernel", link_window), ("k-d tree reference", link_window_kdtree)):
        linker(pts[:lk.window], lk)
        t, w, out = cpu(lambda: [(w0, linker(pts[w0:w0 + lk.window], lk, w0)) for w0 in starts], repeat)
        tracks = [[(w0 + k, int(m)) for k, m in enumerate(members) if m >= 0] for w0, wt in out for members in wt.members]
        rows.append(row("slice-link", name, t, n, "wrong_link_fraction", wrong_link_fraction(tracks, ids),
                        name == "numba kernel", w))
    # trackpy's linker on the same features (its own nearest-neighbour rule; windows it gives up on are lost)
    feats = [pd.DataFrame({"x": p[:, 0], "y": p[:, 1]}) for p in pts]
    t, w, tp = cpu(lambda: _trackpy_tracks(feats, lk), 1)
    rows.append(row("slice-link", "trackpy.link (peer)", t, n, "wrong_link_fraction", wrong_link_fraction(tp, ids),
                    False, w))
    return rows


def _trackpy_tracks(feats, lk) -> list[list[tuple[int, int]]]:
    """trackpy.link per window, as (frame, feature index) lists of the tracks of min_length frames."""
    import pandas as pd
    import trackpy as tp
    from trackpy.linking import SubnetOversizeException

    tp.quiet()
    tracks = []
    for w0 in range(0, len(feats) - lk.min_length + 1, lk.window):
        df = pd.concat([f.assign(frame=w0 + k, fid=np.arange(len(f))) for k, f in enumerate(feats[w0:w0 + lk.window])],
                       ignore_index=True)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                linked = tp.link(df, lk.search_px, memory=0, adaptive_stop=0.5, adaptive_step=0.9)
        except SubnetOversizeException:
            continue
        for _, g in linked.groupby("particle"):
            if len(g) >= lk.min_length:
                tracks.append(list(zip(g["frame"].astype(int), g["fid"].astype(int))))
    return tracks


def analysis_variants(frames: list[np.ndarray], settings) -> dict[str, Callable]:
    """The whole-analysis settings that trade time for accuracy, each a call on ``frames``."""
    from dataclasses import replace

    from pipeline.cli.bench.trackpy_peer import trackpy_slice
    from pipeline.slice.binarise import binarise
    from pipeline.slice.fastlocate import fast_locate
    from pipeline.slice.locate import locate
    from pipeline.slice.slice_stage import analyse_slice

    shape = frames[0].shape
    spans = crop_for(frames, settings)
    bs, ls = settings.binarise, settings.locate
    return {
        "default (window 10, stride 1, all frames, crop)": lambda: analyse_slice(iter(frames), shape, settings),
        "window 5": lambda: analyse(frames, replace(settings, link=replace(settings.link, window=5))),
        "window 20": lambda: analyse(frames, replace(settings, link=replace(settings.link, window=20))),
        "stride 2": lambda: analyse(frames, replace(settings, stride=2)),
        "stride 2, histogram on the same 1/2": lambda: analyse(frames, replace(settings, stride=2, frame_fraction=0.5)),
        "stride 4, histogram on the same 1/4": lambda: analyse(frames, replace(settings, stride=4, frame_fraction=0.25)),
        "histogram on 1/2 of the frames": lambda: analyse(frames, replace(settings, frame_fraction=0.5)),
        "histogram on 1/10 of the frames": lambda: analyse(frames, replace(settings, frame_fraction=0.1)),
        "no ROI crop (whole frames)": lambda: analyse_slice(iter(frames), shape, replace(settings, crop=False)),
        "deblended locate": lambda: analyse(frames, settings, lambda im: fast_locate(im, bs, ls, deblend=True)),
        "standard locate (binarise + locate gaussian)": lambda: analyse(frames, settings,
                                                                        lambda im: locate(*binarise(im, bs), ls)),
        "trackpy locate + link (peer)": lambda: trackpy_slice(frames, settings),
    }


def bench_analysis(movies: list[list[np.ndarray]], settings, repeat: int) -> list[dict]:
    """The whole analysis per setting, on every movie: mean CPU time per movie, mean |error|."""
    from pipeline.errors import USER_ERRORS

    keys = ("theta_deg", "gamma_dot_rel", "R_mm", "lambda_rel")
    times: dict[str, list[float]] = {}
    walls: dict[str, list[float]] = {}
    errs: dict[str, list[dict]] = {}
    for frames in movies:
        for name, fn in analysis_variants(frames, settings).items():
            reps = 1 if ("trackpy" in name or "standard" in name) else repeat
            try:
                t, w, res = cpu(fn, reps)
                e = slice_errors(res)
            except (*USER_ERRORS, RuntimeError) as exc:  # too few frames for this setting (quick movies)
                t, w, e = math.nan, math.nan, {k: math.nan for k in keys}
                print(f"slice bench: {name}: {exc}", file=sys.stderr)
            times.setdefault(name, []).append(t)
            walls.setdefault(name, []).append(w)
            errs.setdefault(name, []).append(e)
    rows = []
    n = len(movies[0])
    for name in times:
        t, w = float(np.mean(times[name])), float(np.mean(walls[name]))
        for key in keys:
            rows.append(row("slice", name, t, n, key, float(np.mean([e[key] for e in errs[name]])),
                            name.startswith("default"), w))
    return rows


def bench_stages(frames, settings, repeat: int) -> list[dict]:
    """CPU time per stage on the reference path (numpy, OpenCV, k-d trees) and on the numba kernels."""
    from pipeline.slice.binarise import binarise
    from pipeline.slice.link import link_window, link_window_kdtree
    from pipeline.slice.locate import locate
    from pipeline.slice.slice_stage import HIST_OVERSAMPLE, analyse_slice, analyse_tracking, locate_frame, track_frames

    n = len(frames)
    bs, ls, lk = settings.binarise, settings.locate, settings.link
    t_loc, w_loc, feats = cpu(lambda: [locate_frame(im, settings) for im in frames], repeat)
    t_old, w_old, _ = cpu(lambda: [locate(*binarise(im, bs), ls) for im in frames], 1)
    pts = [np.c_[f.x_px, f.y_px] for f in feats]
    starts = range(0, n - lk.min_length + 1, lk.window)
    t_lnk, w_lnk, _ = cpu(lambda: [link_window(pts[w0:w0 + lk.window], lk, w0) for w0 in starts], repeat)
    t_kdt, w_kdt, _ = cpu(lambda: [link_window_kdtree(pts[w0:w0 + lk.window], lk, w0) for w0 in starts], repeat)

    def add_at() -> None:
        hist = np.zeros((frames[0].shape[0] * HIST_OVERSAMPLE, frames[0].shape[1] * HIST_OVERSAMPLE), np.float32)
        for f in feats:
            hc = np.clip(((f.x_px + 0.5) * HIST_OVERSAMPLE).astype(np.int64), 0, hist.shape[1] - 1)
            hr = np.clip(((f.y_px + 0.5) * HIST_OVERSAMPLE).astype(np.int64), 0, hist.shape[0] - 1)
            np.add.at(hist, (hr, hc), 1.0)

    t_hist_old, w_hist_old, _ = cpu(add_at, repeat)
    t_trk, w_trk, tracking = cpu(lambda: track_frames(enumerate(feats), frames[0].shape, settings), repeat)
    t_post, w_post, _ = cpu(lambda: analyse_tracking(tracking, settings), repeat)
    t_all, w_all, _ = cpu(lambda: analyse_slice(iter(frames), frames[0].shape, settings), repeat)
    s = "slice-time"
    return [
        row(s, "binarise+locate: reference (binarise + locate)", t_old, n, wall=w_old),
        row(s, "binarise+locate: fast path (default)", t_loc, n, wall=w_loc),
        row(s, "link: reference (k-d trees)", t_kdt, n, wall=w_kdt),
        row(s, "link: numba kernel (default)", t_lnk, n, wall=w_lnk),
        row(s, "centre histogram: reference (np.add.at)", t_hist_old, n, wall=w_hist_old),
        row(s, "track stage: kernels (link + histogram + buffers)", t_trk, n, wall=w_trk),
        row(s, "orient + profile + fit (once per movie)", t_post, n, wall=w_post),
        row(s, "reference path: sum of the stages", t_old + t_kdt + t_hist_old + t_post, n),
        row(s, "analyse_slice, whole (default)", t_all, n, wall=w_all),
    ]


def bench_slice(quick: bool) -> list[dict]:
    """All rows of the slice benchmark (see the module docstring); quick: 60 frames, else 1000."""
    import cv2

    from pipeline.config.scene import scene_from_doc
    from pipeline.slice.slice_stage import slice_settings

    cv2.setNumThreads(1)  # one core
    n = 60 if quick else 1000
    n_loc = 20 if quick else 100  # the slow estimators run on the first frames only
    repeat = 2 if quick else 3  # the expensive settings (trackpy, the standard path) run once
    seeds = (1,) if quick else (1, 2, 3)  # the slice errors: mean over independent movies
    settings = slice_settings(scene_from_doc(SCENE))
    frames, truth = render_movie(n, seeds[0])
    rows = bench_locate(frames[:n_loc], truth[:n_loc], settings, repeat)
    rows += bench_link(frames[:min(n, 100)], truth, settings, repeat)
    rows += bench_stages(frames, settings, repeat)
    del truth
    movies = [frames] + [render_movie(n, s)[0] for s in seeds[1:]]
    rows += bench_analysis(movies, settings, repeat)
    return rows


def slice_goals(rows: list[dict]) -> list[str]:
    """One-line summaries of the slice speed goals from the rows."""
    get = lambda stage, setting, err=None: next(r for r in rows if r["stage"] == stage and r["setting"].startswith(setting)
                                                 and (err is None or r["error_name"] == err))
    whole = get("slice-time", "after: analyse_slice")
    fast = get("slice-loc", "gaussian, fast path", "centroid_rms_px")
    missed = get("slice-loc", "gaussian, fast path", "missed_fraction")
    link = get("slice-link", "numba kernel")
    d = {r["error_name"]: r["error"] for r in rows if r["stage"] == "slice" and r["setting"].startswith("default")}
    tp = next(r for r in rows if r["stage"] == "slice" and r["setting"].startswith("trackpy"))
    return [f"slice analysis: {whole['frames_per_s']:.0f} frames/s on one core (goal >= 1000), "
            f"{tp['seconds'] / whole['seconds']:.0f}x faster than trackpy locate + link on the same frames",
            f"slice accuracy: centroid RMS {fast['error']:.4f} px (goal <= 0.03), {100 * (1 - missed['error']):.2f} % "
            f"of the beads inside found (goal >= 99 %), wrong links {link['error']:.4f}; theta error "
            f"{d['theta_deg']:.3f} deg (0.2), gamma_dot {100 * d['gamma_dot_rel']:.2f} % (2 %), R {d['R_mm']:.2f} mm (1)"]


def main(argv: list[str] | None = None) -> int:
    from pipeline.cli.bench.pareto import format_table, mark_pareto

    p = argparse.ArgumentParser(prog="python -m pipeline.cli.bench.slice_bench", description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="60 frames instead of 1000")
    a = p.parse_args(argv)
    rows = mark_pareto(bench_slice(a.quick))
    print(format_table(rows))
    print("\n".join(slice_goals(rows)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
