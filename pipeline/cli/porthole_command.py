"""``drumflow porthole``: the porthole factor k(rho) = rho_real / rho_view from simulated packings.

Prints the k(rho) table and k fitted (rho_real = k rho_view) over the paper's packing fractions,
0.5-0.57 by default; with ``--out`` it writes ``/porthole/`` (datasets ``rho_real``, ``rho_view``,
``k``, ``k_ci95``, units "1"; attrs ``k``, ``k_ci95``, ``d_mm``, ``gap_mm``, ``method``,
``rho_dense``, ``rho_fit_min``, ``rho_fit_max``).  The file can be read back with
:func:`pipeline.store.porthole_curve.read_curve`.
"""
from __future__ import annotations

import argparse
import logging

from pipeline.config.schema import config_hash, dump_toml
from pipeline.errors import InputError
from pipeline.store.writer import atomic_h5, check_target, write_root_attrs

log = logging.getLogger("drumflow")


def register(sub, common) -> None:
    p = sub.add_parser(
        "porthole", parents=[common], help="porthole factor k(rho) from simulated confined packings",
        description="Simulate confined random packings (sequential deposition with rolling, appendix A), "
                    "count the beads seen through the glass and print k = rho_real / rho_view against rho, "
                    "with k fitted over the paper's packing fractions.")
    p.add_argument("--bead-diameter", type=float, required=True, metavar="MM", help="bead diameter d (mm)")
    p.add_argument("--gap", type=float, required=True, metavar="MM", help="gap between the plates e (mm)")
    p.add_argument("--seed", type=int, default=0, metavar="N", help="seed of the packings (default 0)")
    p.add_argument("--method", choices=("removal", "contraction"), default="removal",
                   help="how lower fractions are made: random removal (default; same d and e) or the "
                        "paper's contraction of beads and cell about fixed centres")
    p.add_argument("--fit-range", type=float, nargs=2, default=(0.5, 0.57), metavar=("LO", "HI"),
                   help="rho_real range of the linear fit (default 0.5 0.57, the paper's fractions)")
    p.add_argument("--out", metavar="OUT.h5", help="output file for the curve (default: print only)")
    p.add_argument("--force", action="store_true", help="replace existing outputs")
    p.set_defaults(func=main)


def fit_range_used(curve, lo: float, hi: float) -> tuple[float, float]:
    """The requested range, lowered to the densest point when the packings do not reach ``lo``."""
    top = float(curve.rho_real.max())
    if top < lo:
        return top, hi
    return lo, hi


def main(args: argparse.Namespace) -> int:
    from closures import porthole
    from pipeline.store.porthole_curve import write_curve

    d, e = args.bead_diameter, args.gap
    lo, hi = args.fit_range
    if not 0 < lo <= hi <= 1:
        raise InputError(f"--fit-range {lo} {hi}: need 0 < LO <= HI <= 1")
    if args.out:
        check_target(args.out, args.force)  # refuse before the simulation, not after
    curve = porthole.porthole_curve(d, e, seed=args.seed, method=args.method)
    lo_used, hi_used = fit_range_used(curve, lo, hi)
    k, ci = porthole.fit_k(curve, lo_used, hi_used)

    print(f"porthole factor k = rho_real / rho_view for d = {d:g} mm, e = {e:g} mm "
          f"({args.method}, seed {args.seed})")
    print(f"densest simulated packing: rho = {curve.rho_dense:.3f}")
    print(f"{'rho_real':>9} {'rho_view':>9} {'k':>7} {'k_ci95':>7}")
    for row in zip(curve.rho_real, curve.rho_view, curve.k, curve.k_ci95):
        print("{:9.4f} {:9.4f} {:7.3f} {:7.3f}".format(*row))
    if lo_used < lo:
        print(f"note: the densest simulated packing ({curve.rho_dense:.3f}) falls short of rho = {lo:g}; "
              f"k is quoted at rho_real >= {lo_used:.3f}")
    print(f"k = {k:.3f} +/- {ci:.3f} (95 %) for rho_real in [{lo_used:.3f}, {hi_used:.3f}] "
          f"(paper: {porthole.PAPER_K} for d = 3 mm, e = 7 mm)")

    if args.out:
        params = {"porthole": {"bead_diameter_mm": d, "gap_mm": e, "seed": args.seed, "method": args.method,
                               "fit_range": [lo, hi]}}
        with atomic_h5(args.out, args.force) as f:
            write_root_attrs(f, config_text=dump_toml(params), config_hash=config_hash(params),
                             source="simulation", products=["porthole"])
            g = f.create_group("porthole")
            write_curve(g, curve, (lo_used, hi_used))
        log.info("wrote %s", args.out)
    return 0
