"""Figures in the paper's spirit, drawn with matplotlib (Agg backend: no screen needed).

:func:`velocity_profile_figure` writes the fig. 4 velocity profile to a file (the demo uses it);
:func:`velocity_profile_plot` returns the same figure, and the helpers below (:func:`new_figure`,
:func:`drum_outline`, :func:`save_figure`) are shared with :mod:`pipeline.report.report_page`.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

FORMATS = ("png", "svg")
"""The formats :func:`save_figure` writes by default: a bitmap to look at and a vector file to print."""


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def new_figure(ncols: int = 1, *, width: float = 5.5, height: float = 4.5, dpi: int = 120):
    """A matplotlib Figure (no pyplot state) with ``ncols`` axes side by side, constrained layout.

    Returns
    -------
    (fig, axes) : Figure and a list of ``ncols`` Axes
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width * ncols, height), dpi=dpi, layout="constrained")
    axes = fig.subplots(1, ncols, squeeze=False)[0]
    return fig, list(axes)


def save_figure(fig, stem: str | Path, formats: tuple[str, ...] = FORMATS) -> list[Path]:
    """Write ``fig`` as ``stem.png``, ``stem.svg`` ...; each file appears complete or not at all.

    Each file is drawn into a temporary file beside it and renamed onto it (an existing file of
    that name is replaced).  The first format's layout is kept for the others, so ``fig``'s layout
    engine is off after the call.  Returns the paths written, in the order of ``formats``.
    """
    stem = Path(stem)
    written = []
    for fmt in formats:
        path = stem.with_name(f"{stem.name}.{fmt}")
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        try:
            fig.savefig(tmp, format=fmt)
            os.replace(tmp, path)
        finally:
            if tmp.exists():
                tmp.unlink()
        written.append(path)
        # the first save placed the axes (constrained layout); the other formats keep that placement
        # instead of solving the layout again, which costs more than drawing the figure
        fig.set_layout_engine("none")
    return written


def drum_outline(ax, radius_mm: float, label: str | None = None) -> None:
    """The drum's wall, a dashed circle of radius ``radius_mm`` about the axis (0, 0) (mm), and equal axes."""
    phi = np.linspace(0.0, 2.0 * np.pi, 721)
    ax.plot(radius_mm * np.cos(phi), radius_mm * np.sin(phi), "--", color="0.5", lw=0.8,
            label=label or f"drum wall (D0 = {2 * radius_mm:g} mm)")
    ax.plot([0.0], [0.0], "+", color="0.5", ms=6, label="_axis")
    ax.set_aspect("equal", adjustable="datalim")


def creep_model(z_mm, fit: dict) -> np.ndarray:
    """The fitted profile: gamma_dot (z + R) + v_creep above z = -R, v_creep exp((z + R)/lambda) below (mm/s)."""
    g, R, vc, lam = fit["gamma_dot_per_s"], fit["R_mm"], fit["v_creep_mm_per_s"], fit["lambda_creep_mm"]
    z = np.asarray(z_mm, float)
    return np.where(z >= -R, g * (z + R) + vc, vc * np.exp((z + R) / lam))


def draw_velocity_profile(ax, z_mm, vx, ci99, *, fit: dict | None = None,
                          truth: tuple[np.ndarray, np.ndarray] | None = None,
                          creep_floor_mm_per_s: float | None = None, z_mean_mm: np.ndarray | None = None):
    """Draw fig. 4 into ``ax``: v_x(z) with its 99 % interval, the fit, and a semi-log inset of the creep.

    Parameters
    ----------
    z_mm, vx, ci99 : (n,) arrays
        Layer centres below the free surface (mm, <= 0), mean v_x (mm/s) and its 99 % half-width.
    fit : dict, optional
        gamma_dot_per_s, R_mm, v_creep_mm_per_s, lambda_creep_mm of the fitted profile.
    truth : (z_mm, vx) arrays, optional
        The model a synthetic movie was rendered from.
    creep_floor_mm_per_s : float, optional
        The movie's velocity measurement floor, drawn in the inset (creep below it is noise).
    z_mean_mm : (n,) array, optional
        The mean height of the track windows in each layer (``/slice/profile/z_mean_mm``, mm).
        A layer's mean v_x is the velocity at that height, not at the layer's centre (the beads
        are not spread evenly over a layer one d wide), so the points are drawn there; layers
        without one fall back to their centre.

    Returns
    -------
    The inset Axes.
    """
    z, v, ci = (np.asarray(a, float) for a in (z_mm, vx, ci99))
    if z_mean_mm is not None:
        zm = np.asarray(z_mean_mm, float)
        z = np.where(np.isfinite(zm), zm, z)
    ok = np.isfinite(v) & np.isfinite(z)
    ax.errorbar(v[ok], z[ok], xerr=np.where(np.isfinite(ci[ok]), ci[ok], 0.0), fmt="o", ms=4, capsize=2,
                label="measured (99 % interval)")
    if truth is not None:
        ax.plot(truth[1], truth[0], "k:", lw=1, label="model used to render")
    zz = model = None
    if fit:
        zz = np.linspace(np.nanmin(z[ok]) if ok.any() else -3 * fit["R_mm"], 0, 400)
        model = creep_model(zz, fit)
        ax.plot(model, zz, "r-", lw=1.2, label=f"fit: gamma_dot = {fit['gamma_dot_per_s']:.1f} 1/s, "
                f"R = {fit['R_mm']:.1f} mm, lambda = {fit['lambda_creep_mm']:.1f} mm")
    ax.axhline(0, color="0.7", lw=0.8, label="_surface")
    ax.set_xlabel("v_x (mm/s)")
    ax.set_ylabel("z (mm)  [0 = free surface]")
    ins = ax.inset_axes([0.55, 0.42, 0.4, 0.3])
    pos = ok & (v > 0)
    ins.semilogx(v[pos], z[pos], "o", ms=2.5)
    if fit:
        ins.semilogx(model[model > 0], zz[model > 0], "r-", lw=0.8)
    if creep_floor_mm_per_s is not None and np.isfinite(creep_floor_mm_per_s) and creep_floor_mm_per_s > 0:
        ins.axvline(creep_floor_mm_per_s, color="0.4", ls="--", lw=0.8)
        ax.plot([], [], "--", color="0.4", lw=0.8,
                label=f"inset: measurement floor {creep_floor_mm_per_s:.2g} mm/s")
    ins.set_xlabel("v_x (mm/s), log", fontsize=6)
    ins.set_ylabel("z (mm)", fontsize=6)
    ins.tick_params(labelsize=6)
    ins.set_title("creep (semi-log)", fontsize=6)
    ax.legend(fontsize=7, loc="lower right")
    return ins


def velocity_profile_plot(z_mm, vx, ci99, *, fit: dict | None = None,
                          truth: tuple[np.ndarray, np.ndarray] | None = None, title: str = "",
                          creep_floor_mm_per_s: float | None = None, z_mean_mm: np.ndarray | None = None):
    """The fig. 4 velocity profile as a Figure (see :func:`draw_velocity_profile` for the arguments)."""
    fig, (ax,) = new_figure()
    draw_velocity_profile(ax, z_mm, vx, ci99, fit=fit, truth=truth, creep_floor_mm_per_s=creep_floor_mm_per_s,
                          z_mean_mm=z_mean_mm)
    ax.set_title(title or "Velocity profile across the layer")
    return fig


def velocity_profile_figure(path: str | Path, z_mm, vx, ci99, *, fit: dict | None = None,
                            truth: tuple[np.ndarray, np.ndarray] | None = None, title: str = "",
                            z_mean_mm: np.ndarray | None = None) -> Path:
    """v_x(z) with its 99 % interval, the fitted line and creep, and a semi-log inset of the creep (fig. 4).

    ``fit`` has gamma_dot_per_s, R_mm, v_creep_mm_per_s, lambda_creep_mm; ``truth`` is (z_mm, vx) of the model;
    ``z_mean_mm`` the layers' mean track heights, where the points are drawn (see :func:`draw_velocity_profile`).
    Writes ``path`` (format from its suffix) and returns it.
    """
    from matplotlib import rc_context

    with rc_context({"text.parse_math": False}):  # a title is drawn as written: "$" is no mathtext
        fig = velocity_profile_plot(z_mm, vx, ci99, fit=fit, truth=truth, title=title, z_mean_mm=z_mean_mm)
        path = Path(path)
        fig.savefig(path)
    return path
