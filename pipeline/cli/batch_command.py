"""``drumflow batch``: run many scenes (configs or campaign files), sequentially, on processes or dask."""
from __future__ import annotations

import argparse
from pathlib import Path


def register(sub, common) -> None:
    p = sub.add_parser("batch", parents=[common], help="run a campaign of scenes",
                       description="Run every scene of the given configs and campaign files; one HDF5 per scene "
                                   "in --out-dir (DIR/<config stem>.h5, or DIR/<campaign stem>_<key>-<value>.h5 for a "
                                   "sweep). Scenes whose output holds the same config_hash are skipped; failures are "
                                   "reported at the end and make the exit status 1.")
    p.add_argument("configs", nargs="+", metavar="CONFIG.toml", help="scene configs and/or campaign files")
    p.add_argument("--out-dir", default=".", metavar="DIR",
                   help="folder for the outputs, one per scene (default: the current one)")
    p.add_argument("--workers", type=int, default=0, metavar="N", help="local worker processes (default: sequential)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a dask.distributed scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.run.campaign import jobs_from, report, run_batch
    from pipeline.cli.main import progress_enabled
    from pipeline.errors import InputError

    if args.workers < 0:
        raise InputError("--workers must be >= 0")
    jobs = jobs_from(args.configs, Path(args.out_dir))
    if not jobs:
        raise InputError("no scenes to run")
    try:
        outcomes = run_batch(jobs, workers=args.workers, scheduler=args.scheduler, force=args.force,
                             progress=progress_enabled(args))
    except KeyboardInterrupt:
        print("interrupted: finished outputs are intact, no partial file was left")
        return 130
    print(report(outcomes))
    return 1 if any(o.status == "failed" for o in outcomes) else 0
