"""Figures of the drum stage on rendered half-drum movies: accuracy against the truth, and speed.

``python -m pipeline.cli.bench.drum_bench [--quick]`` renders the movies into a temporary folder and prints one
row per (stage, setting): seconds, the error measured against the renderer's truth, and whether the
setting is the default.  The full run uses the paper's movies (512 frames, 20 bursts of 25); quick
uses 100 frames (4 bursts).  The independent movies come from :mod:`synthetic.independent`.
"""
from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from pipeline.cli.bench.end_to_end import copy_first_frames, decode_seconds, run_cli
from pipeline.drum.drum_stage import analyse_drum
from pipeline.errors import InputError
from pipeline.frames import open_frames
from pipeline.drum.axis import ViewGeometry, find_axis, frame_stats
from pipeline.drum.bead_velocity import bead_velocities, interface_offsets, layer_band, move_interface
from pipeline.drum.interfaces import RPM, ExtractSettings, extract_interfaces, frames_used
from pipeline.config.scene import load_scene
from synthetic.drum_movie import render

CASES = {  # p: the true closure coefficient; best: the scenario the fit should pick
    "3rpm-straight-right": {"drum": {"omega_rpm": 3.0}, "render": {"interface": "straight", "half": "right"},
                            "p": 14.0, "best": "undecided"},
    "3rpm-straight-left": {"drum": {"omega_rpm": 3.0}, "render": {"interface": "straight", "half": "left"},
                           "p": 14.0, "best": "undecided"},
    "6rpm-straight-left": {"drum": {"omega_rpm": 6.0}, "render": {"interface": "straight", "theta_deg": 40.0,
                                                                   "p_per_s": 12.0, "half": "left"},
                           "p": 12.0, "best": "undecided"},
    "6rpm-curved-a-both": {"drum": {"omega_rpm": 6.0}, "render": {"interface": "curved", "half": "both"},
                           "p": 14.0, "best": "a"},
    "6rpm-curved-b-both": {"drum": {"omega_rpm": 6.0}, "render": {"interface": "curved", "scenario": "b",
                                                                   "half": "both"},
                           "p": 14.0, "best": "b"},
    # one half of a (b) movie, 44-58 deg: the lag-k fit alone says "a"; the zero-lag check with the
    # lag-bias model must say "b" (docs/drum.md)
    "6rpm-curved-b-right": {"drum": {"omega_rpm": 6.0}, "render": {"interface": "curved", "scenario": "b",
                                                                    "half": "right"},
                            "p": 14.0, "best": "b"},
    # the scenario matrix: one half of a curved movie, either half, 3 and 6 rpm, (a) and (b); the
    # verdict must be right; "undecided" is accepted only where the slope seen varies too little
    # (3 rpm right: 34-40 deg, where even the true H cannot tell them apart); quick runs skip these
    **{f"{rpm}rpm-curved-{sc}-{half}": {"drum": {"omega_rpm": float(rpm)},
                                         "render": {"interface": "curved", "scenario": sc, "half": half},
                                         "p": 14.0, "best": sc, "matrix": True,
                                         **({"accept": (sc, "undecided")} if half == "right" and rpm == 3 else {})}
       for rpm, sc, half in ((3, "a", "left"), (3, "b", "left"), (6, "a", "left"), (6, "b", "left"),
                             (3, "a", "right"), (3, "b", "right"), (6, "a", "right"))},
    # movies of the same kind from synthetic.independent (another renderer, written separately)
    "independent-3rpm-left": {"independent": {"omega_rpm": 3.0, "half": "left", "p_per_s": 13.0},
                              "p": 13.0, "best": "undecided"},
    "independent-6rpm-right": {"independent": {"omega_rpm": 6.0, "half": "right", "p_per_s": 12.0},
                               "p": 12.0, "best": "undecided"},
    # its curved interface: a circular arc of radius 600 mm (slope 13-57 deg along the layer); the
    # two cases the stage found hardest (each renders in ~1-2 min; quick runs skip them)
    "independent-arc-3rpm-left-b": {"independent": {"omega_rpm": 3.0, "half": "left", "p_per_s": 13.0,
                                                    "interface": "arc", "scenario": "b"},
                                    "p": 13.0, "best": "b", "matrix": True},
    "independent-arc-6rpm-right-a": {"independent": {"omega_rpm": 6.0, "half": "right", "p_per_s": 13.0,
                                                     "interface": "arc", "scenario": "a"},
                                     "p": 13.0, "best": "a", "matrix": True},
}


# --quick: one straight half and one curved pair of halves (the table's shape, in under a minute
# with the other pipeline.cli.bench; the other renderer's movies take ~20 s each to render)
QUICK_CASES = ("3rpm-straight-right", "6rpm-curved-b-both")


def make_movie(root: Path, name: str, n_frames: int) -> Path:
    case = CASES[name]
    out = root / name
    if "independent" in case:
        from synthetic.independent import render_independent_drum

        render_independent_drum(out, n_frames=n_frames, seed=7, **case["independent"])
        text = (out / "scene.toml").read_text()
        (out / "scene.toml").write_text(text + "\n[closure]\ngamma_dot_per_s = 34.0\n")
        return out
    doc = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468},
           "beads": {"diameter_mm": 3.0},
           "drum": {"diameter_mm": 450.0, **case["drum"]},
           "render": {"n_frames": n_frames, "seed": 7, **case["render"]}}
    render(doc, out)
    return out


def truth_of(out: Path) -> dict:
    with h5py.File(out / "truth.h5", "r") as f:
        return {k: f["truth"][k][()] for k in f["truth"]}


def central(X, X_truth):
    """Mask of the central 80 % of the layer's X range seen in X."""
    in_view = X_truth[(X_truth >= np.nanmin(X)) & (X_truth <= np.nanmax(X))]
    a, b = in_view.min(), in_view.max()
    return (X > a + 0.1 * (b - a)) & (X < b - 0.1 * (b - a))


def rms(a):
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a ** 2))) if a.size else float("nan")


def truth_along(truth: dict, name: str, X: np.ndarray) -> np.ndarray:
    """Truth ``name`` at X (linear between its finite samples, NaN outside them)."""
    ok = np.isfinite(truth[name]) & np.isfinite(truth["X_mm"])
    order = np.argsort(truth["X_mm"][ok])
    Xt, Yt = truth["X_mm"][ok][order], truth[name][ok][order]
    return np.interp(X, Xt, Yt, left=np.nan, right=np.nan)


def layer_X(truth: dict) -> np.ndarray:
    """X of the truth's interface samples (where H is defined)."""
    return np.sort(truth["X_mm"][np.isfinite(truth["H_mm"])])


def profile_errors(prof, truth) -> tuple[float, float]:
    m = central(prof.X_mm, layer_X(truth))
    dH = prof.H_mm[m] - truth_along(truth, "H_mm", prof.X_mm[m])
    dS = prof.S_mm[m] - truth_along(truth, "S_mm", prof.X_mm[m])
    return rms(dH), rms(dS)


def bench_bursts(out: Path, counts: list[int]) -> list[dict]:
    """H, S error against the number of bursts averaged, and the extraction speed (frames/s)."""
    scene = load_scene(out / "scene.toml")
    truth = truth_of(out)
    src = open_frames(scene.frames_path)
    frames = [src.get_frame(i) for i in range(len(src))]

    class Memory:  # the movie in memory: the speed of the stage without the PNG decoding
        shape, dtype = frames[0].shape, frames[0].dtype

        def __len__(self):
            return len(frames)

        def get_frame(self, i):
            return frames[i]

    geom = ViewGeometry(tuple(scene.drum.centre_px), scene.scene.pixel_size_mm, scene.drum.diameter_mm / 2,
                        scene.drum.omega_rpm * RPM, scene.scene.fps)
    rows = []
    bead_px = scene.beads.diameter_mm / scene.scene.pixel_size_mm
    block_mm = scene.interfaces.velocity_block_d * scene.beads.diameter_mm
    for n in counts:
        t0 = time.perf_counter()
        settings = ExtractSettings(bursts=n)
        prof = extract_interfaces(Memory(), geom, settings, bead_px=bead_px)
        # the stage's H: moved to the zero of the layer's velocity profile (pipeline.drum.bead_velocity)
        vel = bead_velocities(Memory(), geom, bead_px, frames_used(len(frames), settings),
                              scene.interfaces.velocity_pairs, layer_band(prof, geom, frames[0].shape))
        prof = move_interface(prof, *interface_offsets(vel, prof, math.copysign(1.0, geom.omega_rad_s), block_mm,
                                                       bead_px))
        dt = time.perf_counter() - t0
        eH, eS = profile_errors(prof, truth)
        fps = n * 25 / dt
        last = n == counts[-1]
        # more bursts shrink the random part of H and S (what the output states as its interval), not
        # a bias: where the bias dominates the RMS against the truth, only the interval shows the gain
        m = central(prof.X_mm, layer_X(truth))
        ci = float(np.nanmean(1.96 * prof.H_std_mm[m] / math.sqrt(prof.n_bursts))) if n > 1 else float("inf")
        # one setting, several errors: the rows share the setting's name (frames/s from memory in its column)
        for name, err in (("H rms mm", eH), ("S rms mm", eS), ("H ci95 mm", ci)):
            rows.append({"stage": "interfaces", "case": out.name, "setting": f"{out.name} bursts={n}", "seconds": dt,
                         "frames_per_s": fps, "error_name": name, "error": err, "default": n == 20, "final": last})
    t0 = time.perf_counter()
    for i in range(min(len(src), 100)):
        src.get_frame(i)
    dt = (time.perf_counter() - t0) / min(len(src), 100)
    rows.append({"stage": "frames", "setting": f"PNG decoding ({1 / dt:.0f} frames/s)", "seconds": dt,
                 "error_name": "", "error": float("nan"), "default": True})
    return rows


def bench_rim(out: Path) -> dict:
    scene = load_scene(out / "scene.toml")
    src = open_frames(scene.frames_path)
    t0 = time.perf_counter()
    mean, spread = frame_stats(src, 25)
    try:
        fit = find_axis(mean, spread, scene.drum.diameter_mm / 2 / scene.scene.pixel_size_mm, 3.0 / 0.468)
    except InputError as exc:  # reported, not raised: a benchmark row
        return {"stage": "rim", "case": out.name, "setting": f"{out.name} axis from the rim: refused ({str(exc)[:60]}...)",
                "seconds": time.perf_counter() - t0, "error_name": "axis error px", "error": float("nan"),
                "default": True}
    dt = time.perf_counter() - t0
    return {"stage": "rim", "case": out.name, "setting": f"{out.name} axis from the rim", "seconds": dt,
            "error_name": "axis error px", "error": math.dist(fit.centre_px, scene.drum.centre_px), "default": True}


def bench_stage(out: Path, bursts: int) -> list[dict]:
    """The whole stage: R against the truth, p against 14 /s, the scenario chosen."""
    scene = load_scene(out / "scene.toml", [f"interfaces.bursts={bursts}"])
    truth = truth_of(out)
    t0 = time.perf_counter()
    res = analyse_drum(scene)
    dt = time.perf_counter() - t0
    c = res.curv
    ok = c.valid & np.isfinite(c.R_mm)
    m = ok & central(np.where(ok, c.X_mm, np.nan), layer_X(truth))
    dR = c.R_mm[m] - truth_along(truth, "R_mm", c.X_mm[m])
    s = res.closures.scenarios
    case = CASES[out.name]
    p = s.p_b_per_s if case["best"] == "b" else s.p_a_per_s
    lag = f"lag {res.profiles.lag_frames}/{res.profiles.lag2_frames}, single-lag best {res.closures.best_single_lag}"
    extra = []
    if case.get("matrix"):  # no bursts rows for these: H and S from the stage run itself
        eH, eS = profile_errors(res.profiles, truth)
        extra = [{"stage": "drum", "case": out.name, "setting": f"{out.name} bursts={bursts}", "seconds": dt,
                  "error_name": name, "error": err, "default": bursts == 20, "final": True}
                 for name, err in (("H rms mm", eH), ("S rms mm", eS))]
    return extra + [
        {"stage": "drum", "case": out.name, "setting": f"{out.name} bursts={bursts} ({lag})", "seconds": dt,
         "error_name": "R rms mm",
         "error": rms(dR), "default": bursts == 20},
        {"stage": "drum", "case": out.name, "setting": f"{out.name} p={p:.2f} (true {case['p']}) best={s.best} "
                                     f"(expected {case['best']})", "seconds": dt,
         "error_name": "|p rel. error|", "error": abs(p / case["p"] - 1), "default": bursts == 20,
         "best_ok": s.best in case.get("accept", (case["best"],)) or (case["best"] == "undecided" and s.best != "b")},
    ]


def bench_end_to_end(out: Path) -> tuple[list[dict], list[str]]:
    """``drumflow run`` on a drum scene (a fresh process, the best of two) against decoding its PNG
    files on one core, and the run's fixed start-up (the same run on the movie's first 60 frames,
    two bursts): the speed goal, read strictly (the run within 1.5x of decoding) and as end-to-end
    runs of the slice stage are judged (plus at most one second of start-up)."""
    import shutil

    files = sorted((out / "frames").glob("*.png"))
    decode_seconds(files[:20])  # the file cache
    t_dec = min(decode_seconds(files) for _ in range(2))  # the best of two, as the run (shared machine)
    t_run = run_cli(["run", str(out / "scene.toml"), "--out", str(out / "run.h5")])
    tiny = copy_first_frames(files, 60, out.with_name(out.name + "-start-up") / "frames").parent
    shutil.copyfile(out / "scene.toml", tiny / "scene.toml")  # frames = "frames", relative to the scene
    t_start = run_cli(["run", str(tiny / "scene.toml"), "--out", str(tiny / "run.h5")])
    rows = [{"stage": "drum-e2e", "setting": f"{out.name}: decode {len(files)} PNGs (1 core)", "seconds": t_dec,
             "frames_per_s": len(files) / t_dec, "error_name": "", "error": float("nan"), "tradeoff": False},
            {"stage": "drum-e2e", "setting": f"{out.name}: drumflow run (process)", "seconds": t_run,
             "frames_per_s": len(files) / t_run, "error_name": "", "error": float("nan"), "tradeoff": False},
            {"stage": "drum-e2e", "setting": f"{out.name}: start-up (a 60-frame run)", "seconds": t_start,
             "frames_per_s": 60 / t_start, "error_name": "", "error": float("nan"), "tradeoff": False}]
    limit = 1.5 * t_dec + min(t_start, 1.0)
    note = (f"whole drum end to end ({out.name}, {len(files)} PNG frames): drumflow run {t_run:.2f} s against "
            f"decoding {t_dec:.2f} s: {t_run / t_dec:.2f}x (strictly, goal <= 1.5x: "
            f"{'ok' if t_run <= 1.5 * t_dec else 'NOT MET'}); with the start-up of a 60-frame run "
            f"({t_start:.2f} s, at most 1 s counted, as for the slice goal) the limit is {limit:.2f} s: "
            f"{'ok' if t_run <= limit else 'NOT MET'}")
    return rows, [note]


def goals(rows: list[dict]) -> list[str]:
    """The acceptance figures, checked on the rows of the stage runs."""
    out = []
    for r in rows:
        name = r["error_name"]
        if r["stage"] in ("interfaces", "drum") and name in ("H rms mm", "S rms mm") and r.get("final"):
            out.append(f"drum {r['setting'].split(' ')[0]}: {name} {r['error']:.2f} <= 0.5: "
                       f"{'ok' if r['error'] <= 0.5 else 'NOT MET'}")
        if r["stage"] == "interfaces" and name == "H rms mm" and r.get("default"):
            out.append(f"drum {r['setting']}: interfaces (extraction and velocity pass) from memory "
                       f"{r['frames_per_s']:.0f} frames/s "
                       f"(480x400; goal >= 500): {'ok' if r['frames_per_s'] >= 500 else 'NOT MET'}")
        if r["stage"] == "drum" and name == "R rms mm":
            out.append(f"drum {r['setting']}: R rms {r['error']:.2f} mm < 2: {'ok' if r['error'] < 2 else 'NOT MET'}")
        if r["stage"] == "drum" and name.startswith("|p"):
            ok = r["error"] < 0.10 and r.get("best_ok", True)
            out.append(f"drum {r['setting']}: p within 10 % and scenario: {'ok' if ok else 'NOT MET'}")
    return out


def bench_drum(quick: bool) -> tuple[list[dict], list[str]]:
    """Rows {"stage", "setting", "seconds", "error_name", "error", "default"} for the drum stage, and
    the acceptance goals checked on them."""
    n_frames = 100 if quick else 512
    counts = [1, 2, 4] if quick else [1, 2, 5, 10, 20]
    rows: list[dict] = []
    first_single = next(n for n in CASES if "both" not in n)
    e2e_notes: list[str] = []
    with tempfile.TemporaryDirectory(prefix="drumflow-bench-") as tmp:
        root = Path(tmp)
        for name in CASES:
            if quick and name not in QUICK_CASES:
                continue
            t0 = time.perf_counter()
            out = make_movie(root, name, n_frames)
            rows.append({"stage": "render", "setting": f"{name} {n_frames} frames", "seconds": time.perf_counter() - t0,
                         "error_name": "", "error": float("nan"), "default": True})
            if "both" not in name and not CASES[name].get("matrix"):
                rows += bench_bursts(out, counts)
                rows.append(bench_rim(out))
            rows += bench_stage(out, counts[-1])
            if name == first_single or name == "independent-6rpm-right":  # 3 rpm, and 6 rpm from the other renderer
                e2e_rows, notes = bench_end_to_end(out)
                rows += e2e_rows
                e2e_notes += notes
    return rows, goals(rows) + e2e_notes


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="100-frame movies (4 bursts)")
    args = ap.parse_args(argv)
    rows, notes = bench_drum(args.quick)
    print(f"{'stage':<11} {'seconds':>8}  {'error':>9} {'':<14} {'default':<7} setting")
    for r in rows:
        err = "" if not math.isfinite(r["error"]) else f"{r['error']:9.3f}"
        print(f"{r['stage']:<11} {r['seconds']:8.2f}  {err:>9} {r['error_name']:<14} {str(r.get('default', False)):<7} {r['setting']}")
    print("\ngoals:\n" + "\n".join(f"  {n}" for n in notes))


if __name__ == "__main__":
    main()
