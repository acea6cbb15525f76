"""The porthole curve's file (``drumflow porthole --out PATH``): group ``/porthole``.

Datasets ``rho_real``, ``rho_view``, ``k``, ``k_ci95`` (units "1"); attributes ``k`` and ``k_ci95``
(k fitted over ``rho_fit_min`` <= rho_real <= ``rho_fit_max``), ``d_mm``, ``gap_mm``, ``method``,
``rho_dense``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from closures.porthole import PortholeCurve, fit_k

from pipeline.errors import InputError
from pipeline.store.writer import write, write_fitted


def write_curve(group, curve: PortholeCurve, rho_fit: tuple[float, float] = (0.5, 0.57)) -> tuple[float, float]:
    """Write a curve into an HDF5 group (datasets with units "1"; attrs k, k_ci95 fitted over rho_fit)."""
    for name in ("rho_real", "rho_view", "k", "k_ci95"):
        write(group, name, getattr(curve, name), "1")
    k, ci = fit_k(curve, *rho_fit)
    write_fitted(group, "k", k, ci)
    group.attrs["d_mm"] = curve.d_mm
    group.attrs["gap_mm"] = curve.gap_mm
    group.attrs["method"] = curve.method
    group.attrs["rho_dense"] = curve.rho_dense
    group.attrs["rho_fit_min"] = float(rho_fit[0])
    group.attrs["rho_fit_max"] = float(rho_fit[1])
    return k, ci


def read_curve(path: str | Path) -> PortholeCurve:
    """Read the curve that ``drumflow porthole --out PATH`` wrote (group ``/porthole``)."""
    import h5py

    try:
        with h5py.File(path, "r") as f:
            g = f["porthole"]
            return PortholeCurve(rho_real=g["rho_real"][()], rho_view=g["rho_view"][()], k=g["k"][()],
                                 k_ci95=g["k_ci95"][()], method=str(g.attrs["method"]),
                                 d_mm=float(g.attrs["d_mm"]), gap_mm=float(g.attrs["gap_mm"]),
                                 rho_dense=float(g.attrs.get("rho_dense", np.nan)))
    except (OSError, KeyError) as exc:
        raise InputError(f"{path}: not a porthole curve ({exc})") from None
