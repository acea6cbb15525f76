"""``python -m pipeline.cli.bench [--quick] [--out DIR] [--only STAGE ...]``: the same as ``drumflow bench``."""
from __future__ import annotations

import argparse
import importlib
import math
import sys
import time
from pathlib import Path

from pipeline.cli.bench.pareto import compile_bytecode, format_table, mark_pareto, plot, write_csv, warm_kernels

# (module, function) per benchmark; a bench returns rows, or (rows, goal lines)
BENCHES = {
    "slice": ("pipeline.cli.bench.slice_bench", "bench_slice"),
    "locate": ("pipeline.cli.bench.locate_bench", "bench_locate"),
    "drum": ("pipeline.cli.bench.drum_bench", "bench_drum"),
    "solver": ("pipeline.cli.bench.solver_bench", "bench_solver"),
    "end-to-end": ("pipeline.cli.bench.end_to_end", "bench_e2e"),
    "memory": ("pipeline.cli.bench.end_to_end", "bench_memory"),
    "coverage": ("pipeline.cli.bench.coverage", "bench_coverage"),
}


def run(quick: bool, out: Path, only: list[str] | None = None) -> int:
    out.mkdir(parents=True, exist_ok=True)
    compile_bytecode()
    warm_kernels()
    rows, notes, failed = [], [], []
    for name, (mod, fn) in BENCHES.items():
        if only and name not in only:
            continue
        t0 = time.perf_counter()
        try:
            result = getattr(importlib.import_module(mod), fn)(quick)
        except (ImportError, AttributeError) as exc:
            failed.append(f"{name}: not available ({exc})")
            continue
        got, more = result if isinstance(result, tuple) else (result, [])
        rows += got
        notes += more
        print(f"[{name}: {time.perf_counter() - t0:.1f} s]", file=sys.stderr)
    rows = mark_pareto(rows)
    for r in rows:
        r.setdefault("seconds", math.nan)
    print(format_table(rows))
    if notes:
        print("\ngoals:")
        print("\n".join(f"  {n}" for n in notes))
    off_front = sorted({f"{r['stage']}: {r['setting']}" for r in rows if r.get("default") and r.get("pareto") is False
                        and r.get("error") == r.get("error") and r.get("seconds") == r.get("seconds")})
    if off_front:
        print("\ndefaults NOT on the Pareto front: " + "; ".join(off_front))
    else:
        print("\nevery default is on the Pareto front of its stage")
    for f in failed:
        print(f"skipped {f}")
    csv_path = write_csv(rows, out / "bench.csv")
    png = plot(rows, out / "bench.png")
    (out / "bench.txt").write_text(format_table(rows) + "\n\ngoals:\n" + "\n".join(notes) + "\n")
    print(f"\nwritten {csv_path}, {png}, {out / 'bench.txt'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m pipeline.cli.bench")
    p.add_argument("--quick", action="store_true", help="small movies: under two minutes")
    p.add_argument("--out", default="bench_out", help="folder for bench.csv, bench.png, bench.txt")
    p.add_argument("--only", nargs="*", choices=list(BENCHES), help="run only these pipeline.cli.bench")
    a = p.parse_args(argv)
    return run(a.quick, Path(a.out), a.only)


if __name__ == "__main__":
    sys.exit(main())
