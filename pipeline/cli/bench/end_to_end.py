"""End to end from a PNG directory: ``drumflow run`` against merely decoding the files, and trackpy.

Also what each skip saves: products not stored, and ``--update`` after a fit setting changed.
"""
from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import h5py
import numpy as np


ROUNDS = 3  # interleaved rounds of decoding, drumflow run and trackpy (odd: a median round)
DECODE_FACTOR, ALLOWANCE_S = 1.5, 1.5  # the goal: a run within 1.5x decoding alone + 1.5 s
START_UP_GOAL_S = 1.5  # a run's fixed start-up with numba's cache warm


def decode_seconds(files: list[Path]) -> float:
    """Wall time to read and decode every file once, on one core."""
    t0 = time.perf_counter()
    for p in files:
        cv2.imdecode(np.fromfile(p, np.uint8), cv2.IMREAD_UNCHANGED)
    return time.perf_counter() - t0


def copy_first_frames(files: list[Path], n: int, dest: Path) -> Path:
    """The first ``n`` of ``files`` copied into the folder ``dest`` (made if needed): a short movie
    whose run measures a run's fixed start-up."""
    dest.mkdir(parents=True, exist_ok=True)
    for p in files[:n]:
        (dest / p.name).write_bytes(p.read_bytes())
    return dest


def run_cli(args: list[str], repeat: int = 2) -> float:
    """Wall time of a ``drumflow`` process (the best of ``repeat``: the machine is shared)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "pipeline.cli.main", *args, "-q", *(["--force"] if "--update" not in args
                                                                          and "--force" not in args else [])],
                       check=True, capture_output=True)
        best = min(best, time.perf_counter() - t0)
    return best


def peer_startup_seconds(repeat: int = 2) -> float:
    """Wall time of a fresh Python process importing what a trackpy script needs (OpenCV, trackpy):
    the peer's fixed cost, counted once, as ``drumflow run``'s own start-up is (best of ``repeat``)."""
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import cv2, trackpy"], check=True, capture_output=True)
        best = min(best, time.perf_counter() - t0)
    return best


def bench_e2e(quick: bool) -> tuple[list[dict], list[str]]:
    """Rows for the end-to-end table and the lines of the goals summary."""
    from pipeline.cli.bench.trackpy_peer import trackpy_slice
    from synthetic import render_movie as render_doc
    from pipeline.config.scene import load_scene
    from pipeline.slice.slice_stage import analyse_slice, slice_settings

    n = 120 if quick else 3000  # the goals are stated for a 3000-frame movie
    rows, notes = [], []
    with tempfile.TemporaryDirectory() as tmp:
        doc = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
               "beads": {"diameter_mm": 3.0}, "render": {"seed": 21, "n_frames": n}}
        scene_path = render_doc(doc, Path(tmp) / "movie")
        files = sorted((scene_path.parent / "frames").glob("*.png"))
        decode_seconds(files[:20])  # warm the file cache
        out = Path(tmp) / "out.h5"
        run_cli(["run", str(scene_path), "--out", str(out), "--force"], repeat=1)  # compile caches
        settings = slice_settings(load_scene(scene_path))
        import trackpy  # noqa: F401

        # Decoding, drumflow run (also without the features/tracks products) and trackpy are timed in
        # turns, ROUNDS times: this machine's speed drifts by ~30 % over minutes, so figures taken
        # minutes apart compare two machines.  Each round's ratios are of figures taken seconds
        # apart; the goals are read on the median round.
        # trackpy's per-frame work is timed on m frames with trackpy imported, scaled to n; its
        # start-up (a fresh process importing it) is added once, as drumflow run's own is.
        m = min(n, 200)
        rounds = []
        for _ in range(1 if quick else ROUNDS):
            t_dec_i = decode_seconds(files)
            t_run_i = run_cli(["run", str(scene_path), "--out", str(out), "--force"], repeat=1)
            t_lean_i = run_cli(["run", str(scene_path), "--out", str(out.with_name("lean.h5")), "--force",
                                "--set", "output.features=false", "--set", "output.tracks=false"], repeat=1)
            t0 = time.perf_counter()
            peer_frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in files[:m]]
            peer = trackpy_slice(peer_frames, settings)
            rounds.append((t_dec_i, t_run_i, (time.perf_counter() - t0) * n / m, t_lean_i))
        t_tp_start = peer_startup_seconds(repeat=1 if quick else 2)
        t_dec, t_run, t_tp_frames, t_lean = (min(r[k] for r in rounds) for k in range(4))  # the table: best of each
        t_tp = t_tp_start + t_tp_frames
        speedups = sorted((t_tp_start + tp) / run for _, run, tp, _ in rounds)
        over_decode = sorted(run / dec for dec, run, *_ in rounds)
        products = sorted(run - lean for _, run, _, lean in rounds)
        with h5py.File(out) as f:
            g_err = abs(f["slice"].attrs["gamma_dot_per_s"] / 34.0 - 1)
        t_update = run_cli(["run", str(scene_path), "--out", str(out), "--update", "--set", "drum.omega_rpm=0.01",
                            "--set", "drum.centre_px=[240.0, -60.0]"], repeat=1)
        # start-up: the fixed cost of a run (interpreter, imports, compiled kernels, HDF5), measured on
        # the smallest movie a run accepts
        tiny = copy_first_frames(files, 12, Path(tmp) / "tiny")
        t_start = run_cli(["run", str(tiny), "--fps", "1000", "--pixel-size", "0.227", "--bead-diameter", "3",
                           "--out", str(Path(tmp) / "tiny.h5")])
        frames = [cv2.imread(str(p), cv2.IMREAD_UNCHANGED) for p in files]
        t_ana = math.inf
        for _ in range(1 if quick else 2):  # the best of two, as every other figure here (shared machine)
            t0 = time.perf_counter()
            analyse_slice(iter(frames), frames[0].shape, settings)
            t_ana = min(t_ana, time.perf_counter() - t0)
        tp_err = abs(peer.fit.gamma_dot_per_s / 34.0 - 1)
    rows += [
        {"stage": "end-to-end", "setting": "decode PNGs only (1 core)", "seconds": t_dec, "frames_per_s": n / t_dec,
         "error_name": "gamma_dot rel", "error": math.nan, "tradeoff": False},
        {"stage": "end-to-end", "setting": "drumflow run (process)", "seconds": t_run, "frames_per_s": n / t_run,
         "error_name": "gamma_dot rel", "error": g_err, "default": True},
        {"stage": "end-to-end", "setting": "run, features/tracks off", "seconds": t_lean, "frames_per_s": n / t_lean,
         "error_name": "gamma_dot rel", "error": g_err, "tradeoff": False},
        {"stage": "end-to-end", "setting": "run --update (fit changed)", "seconds": t_update,
         "frames_per_s": n / t_update, "error_name": "gamma_dot rel", "error": g_err, "tradeoff": False},
        {"stage": "end-to-end", "setting": "analysis only, decoded frames", "seconds": t_ana, "frames_per_s": n / t_ana,
         "error_name": "gamma_dot rel", "error": g_err, "tradeoff": False},
        {"stage": "end-to-end", "setting": f"trackpy start-up + decode+locate+link (x{n}/{m})", "seconds": t_tp,
         "frames_per_s": n / t_tp,
         "error_name": "gamma_dot rel", "error": tp_err},
    ]
    limit_ratios = sorted(run / (DECODE_FACTOR * dec + ALLOWANCE_S) for dec, run, *_ in rounds)
    mid = len(rounds) // 2  # the median round (of an odd number)
    t_per_frame = (t_run - t_start) / (n - 12)  # what a frame beyond the 12-frame run's costs
    span = lambda v, fmt: f"{fmt.format(v[0])}-{fmt.format(v[-1])}" if len(v) > 1 else fmt.format(v[0])
    notes += [
        f"end to end, {n} PNG frames ({len(rounds)} rounds): drumflow run {t_run:.2f} s at best against decoding "
        f"alone {t_dec:.2f} s and a fixed start-up of {t_start:.2f} s (a 12-frame run); run / decode "
        f"{span(over_decode, '{:.2f}')}x by round; goal <= {DECODE_FACTOR}x decode + {ALLOWANCE_S} s: median round "
        f"at {limit_ratios[mid]:.2f} of its limit: {'ok' if limit_ratios[mid] <= 1 else 'NOT MET'}",
        f"start-up (a 12-frame run, numba's cache warm): {t_start:.2f} s (goal <= {START_UP_GOAL_S} s: "
        f"{'ok' if t_start <= START_UP_GOAL_S else 'NOT MET'})",
        f"analysis of decoded frames: {n / t_ana:.0f} frames/s on one core (goal >= 1000)",
        f"trackpy decode+locate+link on the same files: {t_tp:.2f} s at best (start-up {t_tp_start:.2f} s + "
        f"{t_tp_frames / n * 1e3:.1f} ms/frame, timed on {m}); drumflow run is {span(speedups, '{:.1f}')}x faster "
        f"end to end by round, median {speedups[mid]:.1f}x (goal >= 10x: {'ok' if speedups[mid] >= 10 else 'NOT MET'}), "
        f"and {t_tp_frames / t_ana:.0f}x on analysis alone; beyond the two start-ups, {t_tp_frames / n * 1e3:.1f} "
        f"ms/frame against drumflow's {t_per_frame * 1e3:.2f} ms/frame (decoding included): "
        f"{t_tp_frames / n / t_per_frame:.0f}x, the ratio a longer movie tends to",
        f"skips: products off saves {products[mid]:+.2f} s (median round; {span(products, '{:+.2f}')}); --update "
        f"after a fit change takes {t_update:.2f} s instead of {t_run:.2f} s",
    ]
    return rows, notes


def bench_memory(quick: bool) -> tuple[list[dict], list[str]]:
    from pipeline.cli.bench.memory import peak_mb_of

    short, long = (200, 1000) if quick else (500, 10000)
    peak_mb_of(20)  # compiles what is not cached yet: compiling would inflate the first peak
    a, b = peak_mb_of(short), peak_mb_of(long)
    rows = [{"stage": "memory", "setting": f"{short} frames", "seconds": math.nan, "error_name": "peak MB", "error": a},
            {"stage": "memory", "setting": f"{long} frames", "seconds": math.nan, "error_name": "peak MB", "error": b}]
    return rows, [f"peak memory: {short} frames {a:.0f} MB, {long} frames {b:.0f} MB: +{b - a:.0f} MB (goal <= 100 MB)"]
