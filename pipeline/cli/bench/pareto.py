"""Run time against error: the table every benchmark fills, its Pareto front, CSV and plot."""
from __future__ import annotations

import csv
import math
from pathlib import Path

COLUMNS = ["stage", "setting", "seconds", "frames_per_s", "error_name", "error", "default", "pareto"]


PACKAGES = ("pipeline", "closures", "synthetic", "pipeline.cli.bench")


def compile_bytecode() -> None:
    """Write the bytecode caches (``__pycache__/*.pyc``) of drumflow's packages before anything is
    timed, as ``pip install`` does for a regular install: every timed run then loads its modules from
    bytecode, as a user's second run does and as the peers' installed packages do, even where
    ``PYTHONDONTWRITEBYTECODE`` is set (``compileall`` writes them whatever that variable says)."""
    import compileall
    import importlib

    for name in PACKAGES:
        for folder in importlib.import_module(name).__path__:
            compileall.compile_dir(folder, quiet=2)


def warm_kernels() -> None:
    """Compile drumflow's numba kernels into numba's on-disk cache before anything is timed (a no-op
    beyond loading them where the cache is warm), so that no timed run includes a first compilation."""
    from pipeline.run.scene_runner import warm_up

    warm_up({"slice", "drum"})


def mark_pareto(rows: list[dict]) -> list[dict]:
    """Mark the settings on the Pareto front of their stage: no other setting of the stage is at
    least as fast and at least as accurate on every error the stage measures, and better on one.

    A setting's rows (one per error name) share its time; errors a setting lacks do not count.
    Rows with a ``case`` (the movie they were measured on) compete only with rows of that case;
    rows with ``tradeoff`` False (verification figures) are left out.
    """
    ok = lambda v: v is not None and v == v and math.isfinite(float(v))
    settings: dict[tuple, dict] = {}
    for r in rows:
        if ok(r.get("error")) and ok(r.get("seconds")) and r.get("tradeoff", True):
            s = settings.setdefault((r["stage"], r.get("case", ""), r["setting"]),
                                    {"seconds": float(r["seconds"]), "errors": {}})
            s["errors"][r.get("error_name", "")] = float(r["error"])

    def dominates(a: dict, b: dict) -> bool:
        names = set(a["errors"]) & set(b["errors"])
        if not names:
            return False
        no_worse = a["seconds"] <= b["seconds"] and all(a["errors"][n] <= b["errors"][n] for n in names)
        better = a["seconds"] < b["seconds"] or any(a["errors"][n] < b["errors"][n] for n in names)
        return no_worse and better

    # settings compete within their stage and case (the movie a row was measured on)
    front = {key: not any(dominates(other, s) for k2, other in settings.items() if k2[:2] == key[:2] and k2 != key)
             for key, s in settings.items()}
    out = []
    for r in rows:
        r = dict(r)
        r.setdefault("frames_per_s", math.nan)
        r.setdefault("default", False)
        r["pareto"] = (front.get((r["stage"], r.get("case", ""), r["setting"]), False)
                       if r.get("tradeoff", True) else None)
        out.append(r)
    return out


def format_table(rows: list[dict]) -> str:
    lines = [f"{'stage':<10} {'setting':<34} {'seconds':>9} {'frames/s':>9} {'error':>12} {'':<16} {'':3}"]
    for r in rows:
        fps = r.get("frames_per_s", math.nan)
        fps_s = f"{fps:>9.0f}" if fps == fps else f"{'':>9}"
        err = r.get("error")
        err_s = f"{err:>12.4g}" if err is not None and err == err else f"{'n/a':>12}"
        flags = ("*" if r.get("pareto") else "-" if r.get("pareto") is None else " ") + ("D" if r.get("default") else " ")
        lines.append(f"{r['stage']:<10} {str(r['setting'])[:34]:<34} {r['seconds']:>9.4f} {fps_s} {err_s} "
                     f"{str(r.get('error_name', ''))[:16]:<16} {flags}")
    lines.append("* = on the Pareto front of its stage (no other setting is as fast and as accurate on every error, "
                 "and better on one); - = a verification figure, not a trade-off; D = the default")
    return "\n".join(lines)


def write_csv(rows: list[dict], path: Path) -> Path:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow(r)
    return path


def plot(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        sec = r.get("seconds")
        if r.get("error") is not None and r["error"] == r["error"] and sec is not None and sec == sec and sec > 0:
            groups.setdefault((r["stage"], r.get("error_name", "")), []).append(r)
    n = max(len(groups), 1)
    cols = min(3, n)
    nrows = math.ceil(n / cols)
    fig, axes = plt.subplots(nrows, cols, figsize=(4.6 * cols, 3.6 * nrows), dpi=110, squeeze=False)
    for ax, ((stage, err), rs) in zip(axes.ravel(), groups.items()):
        for r in rs:
            style = dict(marker="o", ms=6, color="C0" if r.get("pareto") else "0.6")
            if r.get("default"):
                style.update(marker="*", ms=12, color="C3")
            ax.plot(r["seconds"], max(r["error"], 1e-12), ls="none", **style)
            ax.annotate(str(r["setting"])[:18], (r["seconds"], max(r["error"], 1e-12)), fontsize=6,
                        xytext=(3, 3), textcoords="offset points")
        front = sorted((r for r in rs if r.get("pareto")), key=lambda r: r["seconds"])
        if len(front) > 1:
            ax.plot([r["seconds"] for r in front], [max(r["error"], 1e-12) for r in front], "C0-", lw=0.8)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("run time (s)")
        ax.set_ylabel(err)
        ax.set_title(stage, fontsize=9)
    for ax in axes.ravel()[len(groups):]:
        ax.axis("off")
    fig.suptitle("run time against error (blue: Pareto front, red star: default)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
