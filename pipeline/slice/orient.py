"""Orient: the flow angle theta from the mean velocity, and the rotation into flow coordinates.

Image coordinates (x_px the column, y_px the row, y down) become physical coordinates
(X right, Y up, mm); for a flow to the left (``flow_direction`` -1) X is mirrored, so that in flow
coordinates the flow always runs along +x and z points out of the pile:

    x = X' cos(theta) - Y sin(theta),    z = X' sin(theta) + Y cos(theta),    X' = flow_direction * X.

theta is reported positive (the slope the layer flows down).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Orientation:
    theta_deg: float
    theta_deg_ci95: float
    flow_direction: int     # +1: flow towards increasing column; -1 the other way


def orientation(vx_px: np.ndarray, vy_px: np.ndarray, weight: np.ndarray) -> Orientation:
    """theta from the mean velocity of all beads in all frames.

    Parameters
    ----------
    vx_px, vy_px : (n,) track velocities in image coordinates (px per frame; y down)
    weight : (n,) frames per track (a track is its bead in that many frames)
    """
    w = np.asarray(weight, float)
    if w.sum() <= 0:
        raise ValueError("no tracks to orient")
    mx = np.average(vx_px, weights=w)
    my = np.average(vy_px, weights=w)
    s = 1 if mx >= 0 else -1
    theta = math.atan2(my, abs(mx))
    # the direction's uncertainty: the standard error of the velocity component normal to the
    # mean velocity (the spread along it, from layer to layer, does not turn the direction)
    speed = math.hypot(mx, my)
    if speed == 0:
        raise ValueError("the beads do not move on average: no flow direction")
    perp = (-my * vx_px + mx * vy_px) / speed
    neff = w.sum() ** 2 / (w * w).sum()
    se = math.sqrt(np.average((perp - np.average(perp, weights=w)) ** 2, weights=w) / neff) / speed
    return Orientation(math.degrees(theta), math.degrees(1.96 * se), s)


def to_flow(x_px: np.ndarray, y_px: np.ndarray, o: Orientation, pixel_size_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Positions in flow coordinates (x along the flow, z out of the pile; mm, origin at pixel (0, 0))."""
    th = math.radians(o.theta_deg)
    X = o.flow_direction * np.asarray(x_px, float) * pixel_size_mm
    Y = -np.asarray(y_px, float) * pixel_size_mm
    return X * math.cos(th) - Y * math.sin(th), X * math.sin(th) + Y * math.cos(th)


def velocity_to_flow(vx_px: np.ndarray, vy_px: np.ndarray, o: Orientation, pixel_size_mm: float,
                     fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (px per frame, image axes) to flow coordinates (mm/s)."""
    return to_flow(vx_px * fps, vy_px * fps, o, pixel_size_mm)


def view_polygon(shape: tuple[int, int], margin_px: float, o: Orientation, pixel_size_mm: float) -> np.ndarray:
    """The part of the frame where beads can be found, in flow coordinates: (4, 2) corners (x, z)."""
    rows, cols = shape
    lo, hix, hiy = margin_px - 0.5, cols - 0.5 - margin_px, rows - 0.5 - margin_px
    cx = np.array([lo, hix, hix, lo])
    cy = np.array([lo, lo, hiy, hiy])
    x, z = to_flow(cx, cy, o, pixel_size_mm)
    return np.stack([x, z], 1)
