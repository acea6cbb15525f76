"""``drumflow fit``: the closure table of a campaign, from slice and drum outputs."""
from __future__ import annotations

import argparse


def register(sub, common) -> None:
    p = sub.add_parser("fit", parents=[common], help="combine slice and drum results into a closure table",
                       description="Combine slice and drum outputs of a campaign: gamma_dot against R and theta, "
                                   "lambda_creep, p for scenarios (a) and (b), F1(theta), F2, mu and eta in both "
                                   "conventions, each with its 95 % interval and, where the runs estimate one, its "
                                   "systematic (NAME_sys, combined as correlated between runs). Writes TABLE.h5 "
                                   "and the same table "
                                   "as .csv and .md files beside it.")
    p.add_argument("outputs", nargs="+", metavar="OUT.h5", help="slice and drum outputs (HDF5)")
    p.add_argument("--out", default="closures.h5", metavar="OUT.h5", help="the closure table (default closures.h5)")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from closures.table import scalar_rows, to_markdown
    from pipeline.store.closure_table import closure_table, write_table
    from pipeline.store.writer import atomic_h5, atomic_path, check_target, write_root_attrs
    from pipeline.config.schema import config_hash

    out = check_target(args.out, args.force)
    table = closure_table(args.outputs)
    with atomic_h5(out, args.force) as f:
        write_table(f, table)
        write_root_attrs(f, config_text="", config_hash=config_hash({"sources": list(table.sources)}),
                         source=";".join(table.sources), products=["closures"])
    md = to_markdown(table)
    for suffix, text in ((".md", md), (".csv", scalar_rows(table).to_csv(index=False))):
        with atomic_path(out.with_suffix(suffix), force=True) as tmp:
            tmp.write_text(text)
    runs_csv = out.with_name(out.stem + "_runs.csv")
    with atomic_path(runs_csv, force=True) as tmp:
        tmp.write_text(table.runs.to_csv(index=False))
    print(md)
    print(f"written {out}, {out.with_suffix('.csv')}, {out.with_suffix('.md')}, {runs_csv}")
    return 0
