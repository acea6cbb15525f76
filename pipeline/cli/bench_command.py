"""``drumflow bench``: run time against error for every stage, beside trackpy (see pipeline.cli.bench/)."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(sub, common) -> None:
    p = sub.add_parser("bench", parents=[common], help="benchmark run time against error",
                       description="Render synthetic movies, then for each stage and each setting that trades time "
                                   "for accuracy print run time against error (Pareto front marked), with trackpy "
                                   "as the reference; write bench.csv, bench.png and bench.txt into DIR.")
    p.add_argument("--quick", action="store_true", help="small movies (under two minutes)")
    p.add_argument("--out", default="bench_out", metavar="DIR",
                   help="folder for bench.csv, bench.png, bench.txt (default bench_out)")
    p.add_argument("--only", nargs="+", metavar="STAGE",
                   help="run only these benchmarks: slice, locate, drum, solver, end-to-end, memory, coverage")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.cli.bench.__main__ import BENCHES, run
    from pipeline.errors import InputError

    unknown = [o for o in args.only or [] if o not in BENCHES]
    if unknown:
        raise InputError(f"--only {unknown[0]}: unknown benchmark (known: {', '.join(BENCHES)})")
    return run(args.quick, Path(args.out), args.only)
