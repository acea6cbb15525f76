"""Peer implementations measured beside drumflow: trackpy's locate + link feeding our profile code.

This is what a physicist can do today with a short script; the benchmark and the accuracy tests run
it on the same frames as drumflow and compare run time and error.
"""
from __future__ import annotations

import warnings

import numpy as np
import pandas as pd



def trackpy_locate(frame: np.ndarray, diameter_px: int = 7, invert: bool = False) -> pd.DataFrame:
    """trackpy.locate with an odd diameter a little larger than the highlight, noise features cut."""
    import trackpy as tp

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        f = tp.locate(frame, diameter_px | 1, invert=invert)
    # what a script does: drop the faint noise features (a mass cut at a third of the median)
    return f[f["mass"] > f["mass"].median() / 3]


def trackpy_windows(features: list[pd.DataFrame], window: int, min_length: int, search_px: float) -> dict[str, np.ndarray]:
    """Link per disjoint window with trackpy (nearest neighbour) and summarise tracks like drumflow.

    ``features`` is one DataFrame (columns x, y) per frame.  Windows where trackpy's linker gives up
    (``SubnetOversizeException`` even with adaptive search) contribute no tracks: that is the cost
    of the peer.
    """
    import trackpy as tp
    from trackpy.linking import SubnetOversizeException

    tp.quiet()
    parts = []
    for w0 in range(0, len(features) - min_length + 1, window):
        chunk = features[w0:w0 + window]
        df = pd.concat([f.assign(frame=w0 + k) for k, f in enumerate(chunk)], ignore_index=True)
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                linked = tp.link(df, search_px, memory=0, adaptive_stop=0.5, adaptive_step=0.9)
        except SubnetOversizeException:
            continue
        parts.append(least_squares_tracks(linked, min_length))
    if not parts:
        raise RuntimeError("trackpy linked no track")
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def least_squares_tracks(linked: pd.DataFrame, min_length: int) -> dict[str, np.ndarray]:
    """Per-track mean position and least-squares velocity (px per frame) from trackpy's output."""
    d = linked.assign(tx=linked.frame * linked.x, ty=linked.frame * linked.y, tt=linked.frame ** 2)
    g = d.groupby("particle").agg(n=("frame", "size"), t=("frame", "mean"), x=("x", "mean"), y=("y", "mean"),
                                  tx=("tx", "mean"), ty=("ty", "mean"), tt=("tt", "mean"))
    g = g[g.n >= min_length]
    var_t = g.tt - g.t ** 2
    return {"x_px": g.x.to_numpy(), "y_px": g.y.to_numpy(), "vx_px": ((g.tx - g.t * g.x) / var_t).to_numpy(),
            "vy_px": ((g.ty - g.t * g.y) / var_t).to_numpy(), "length": g.n.to_numpy(), "t_frame": g.t.to_numpy()}


def trackpy_slice(frames: list[np.ndarray], settings, diameter_px: int = 7):
    """trackpy's locate + link on ``frames``, then drumflow's orient/profile/fit: a SliceResult."""
    from pipeline.slice.slice_stage import analyse_tracking, tracking_from

    feats = [trackpy_locate(f, diameter_px, settings.binarise.invert) for f in frames]
    windows = trackpy_windows(feats, settings.link.window, settings.link.min_length, settings.link.search_px)
    points = [f[["x", "y"]].to_numpy() for f in feats]
    return analyse_tracking(tracking_from(windows, points, frames[0].shape), settings)
