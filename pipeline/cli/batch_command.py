"""``drumflow batch``: run many scenes (configs or campaign files), sequentially, on processes or dask."""
from __future__ import annotations

import argparse
import math
from pathlib import Path


def register(sub, common) -> None:
    p = sub.add_parser("batch", parents=[common], help="run a campaign of scenes",
                       description="Run every scene of the given configs and campaign files; one HDF5 per scene "
                                   "in --out-dir (DIR/<config stem>.h5, or DIR/<campaign stem>_<key>-<value>.h5 for a "
                                   "sweep). Scenes whose output holds the same config_hash and inputs_hash are "
                                   "skipped; failures are reported at the end and make the exit status 1. At most "
                                   "10000 scenes per batch.")
    p.add_argument("configs", nargs="+", metavar="CONFIG.toml", help="scene configs and/or campaign files")
    p.add_argument("--out-dir", default=".", metavar="DIR",
                   help="folder for the outputs, one per scene (default: the current one)")
    p.add_argument("--workers", type=int, default=0, metavar="N", help="local worker processes (default: sequential)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a dask.distributed scheduler, e.g. tcp://HOST:8786 or tls://HOST:8786")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="with --scheduler: give up the scenes not done once the cluster has had no worker for "
                        "S seconds (default 60)")
    p.add_argument("--tls-ca-file", metavar="PEM",
                   help="with a tls:// scheduler: the authority that signed the scheduler's certificate")
    p.add_argument("--tls-cert", metavar="PEM", help="with a tls:// scheduler: this client's certificate")
    p.add_argument("--tls-key", metavar="PEM", help="with a tls:// scheduler: this client's private key")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from pipeline.run.campaign import jobs_from, report, run_batch, tls_security
    from pipeline.cli.main import interrupted_by, interrupted_status, progress_enabled
    from pipeline.errors import InputError

    if args.workers < 0:
        raise InputError("--workers must be >= 0")
    if args.timeout is not None and not (math.isfinite(args.timeout) and args.timeout > 0):
        raise InputError(f"--timeout {args.timeout}: must be a positive number of seconds")
    tls = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if any(tls) and not args.scheduler:
        raise InputError("--tls-ca-file, --tls-cert and --tls-key are for a dask scheduler (--scheduler tls://HOST:PORT)")
    if args.timeout is not None and not args.scheduler:
        raise InputError("--timeout is for a dask scheduler (--scheduler ADDRESS)")
    security = tls_security(*tls) if any(tls) else None
    jobs = jobs_from(args.configs, Path(args.out_dir))
    if not jobs:
        raise InputError("no scenes to run")
    try:
        outcomes = run_batch(jobs, workers=args.workers, scheduler=args.scheduler, force=args.force,
                             progress=progress_enabled(args), timeout=args.timeout, security=security,
                             announce=True)
    except KeyboardInterrupt:
        print(f"interrupted{interrupted_by()}: finished outputs are intact, no partial file was left")
        return interrupted_status()
    print(report(outcomes))
    return 1 if any(o.status == "failed" for o in outcomes) else 0
