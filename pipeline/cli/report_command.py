"""``drumflow report OUT.h5... --out DIR [--force]``: figures (PNG, SVG) and one HTML page.

See :mod:`pipeline.report.report_page` for the figures each kind of input gives.
"""
from __future__ import annotations

import argparse
import logging
import time

log = logging.getLogger("drumflow")


def register(sub, common) -> None:
    p = sub.add_parser(
        "report", parents=[common], help="figures and a self-contained HTML page from drumflow outputs",
        description="Read any mix of drumflow outputs (slice and drum runs, closure tables, solver runs, "
                    "porthole curves) and write into DIR every figure they allow, as PNG and SVG, in the "
                    "paper's spirit (figs. 4, 5, 8, 9, 10, 11, solver against measurements), plus "
                    "DIR/report.html with every figure embedded and the fitted parameters in tables.")
    p.add_argument("outputs", nargs="+", metavar="OUT.h5", help="drumflow outputs (HDF5)")
    p.add_argument("--out", required=True, metavar="DIR", help="folder for the figures and report.html")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.report.report_page import HTML_NAME, build_report

    started = time.perf_counter()
    written = build_report(args.outputs, args.out, force=args.force)
    figures = list(dict.fromkeys(p.stem for p in written if p.name != HTML_NAME))
    for name in figures:
        print(f"  {name}")
    page = next(p for p in written if p.name == HTML_NAME)
    print(f"{len(figures)} figures ({len(written) - 1} files) and {page} "
          f"in {time.perf_counter() - started:.1f} s")
    return 0
