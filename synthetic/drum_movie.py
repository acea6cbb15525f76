"""Synthetic half-drum movies: a static bed turning with the drum, a flowing layer streaming downhill.

The scene is the paper's section V set-up filmed by halves (480 x 400 px at 0.468 mm/px, 250 Hz,
512 frames).  Everything is built in the gravity frame: origin on
the drum axis, X to the right, Z up, millimetres; for omega > 0 the drum turns counter-clockwise
(its right side rises) and the layer flows down to the left from its top point P on the right wall.
A negative omega mirrors the scene (X -> -X).

The model
---------
* The interface H(X) is either a straight chord at distance ``r0_mm`` below the axis with slope
  ``theta_deg``, or the curved interface of the steady slope law
  (:func:`closures.steady_drum.solve_steady_drum` with the "bonamy" closure model).
* The flow rate is the exact integral of the steady mass balance (eq. 6),
  q = (|Omega|/2)(L^2 - X^2 - H^2), and the thickness normal to the interface follows from the
  chosen closure: q = p R^2 (scenario a) or q = p R^2 sqrt(sin theta) (scenario b).
* Inside the layer the velocity along the interface is linear in the height h above it,
  v_x = 2 P(x) h with P = p (a) or p sqrt(sin theta) (b), so that R <v> = q.  Continuity then
  fixes the normal velocity, v_h = |Omega| w(x) - P'(x) h^2, w = X cos theta + H sin theta: the bed
  feeds the layer at |Omega| w where w > 0 and takes it back where w < 0, and the free surface
  h = R(x) is a streamline.  The field is divergence-free in (x, h), so a uniform bead density
  stays uniform.  Positions are advanced with a midpoint (RK2) rule, a few sub-steps per frame.
* Bed beads sit on a jittered triangular lattice fixed in the drum and turn rigidly with it.  A bed
  bead carried above the interface joins the layer where it is; a layer bead carried below it joins
  the bed (:class:`DrumBeads`): one density, nothing appears or vanishes at the interface.

Each bead is drawn as a small Gaussian highlight (``highlight_sigma_px``) over a faint glow on a dark
background inside the drum's disc; outside the disc the drum's frame is a uniform grey, so the rim
is visible.  Frames are rendered and written one at a time (memory does not grow with the movie).
"""
from __future__ import annotations

import logging
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

import h5py

from closures.params import check_params, param

from synthetic.movie import RenderError
from synthetic.movie import MovieScene, from_table, write_dataset, write_scene_toml
from synthetic.spots import camera, draw_spots

log = logging.getLogger("drumflow")

RPM = 2.0 * math.pi / 60.0  # rad/s per rpm
THETA_FLOOR_B_DEG = 3.0  # law (b) is singular at theta <= 0: sin(theta) is floored at sin(3 deg)


@dataclass(frozen=True, kw_only=True)
class DrumRender:
    """The ``[render]`` table of a drum scene: the model and the camera.

    The parameters are keyword-only; their names are the ``[render]`` keys, and a value out of
    range raises :class:`~synthetic.movie.RenderError`.  Lengths in the drum are in mm, in the
    image in px; grey levels are those of an 8-bit frame.

    Parameters
    ----------
    interface : {"straight", "curved"}
        A straight chord, or the curved interface of the steady slope law; default "straight".
    scenario : {"a", "b"}
        The closure of the thickness: a (q = p R^2) or b (q = p R^2 sqrt(sin theta)); default "a".
    p_per_s : float
        Closure coefficient p (1/s), > 0; default 14.
    theta_deg : float
        Slope of the straight chord (deg), in (0, 80); default 31.
    r0_mm : float
        Distance of the straight chord below the axis (mm), >= 0; default 5.
    fill : float
        Fill fraction of the drum for the curved interface (1), in (0, 1); default 0.5.
    mu : float
        Basal friction coefficient of the slope law (1), >= 0; default 0.4348 (tan 23.5 deg).
    eta_per_m : float
        Sidewall friction coefficient eta of the slope law (1/m), >= 0; default 10.
    gamma_dot_per_s : float
        Shear rate of the slope law (1/s), > 0; written to ``[closure]`` of the scene; default 34.
    half : {"left", "right", "both"}
        The half filmed; "both" renders two views; default "right".
    width_px, height_px : int
        Frame size (px), >= 16; default 480 x 400.
    n_frames : int
        Number of frames, >= 2; default 512.
    seed : int
        Random seed (packing, injection, noise), >= 0; default 0.
    left_centre_px, right_centre_px : tuple of float or None
        Drum axis in the left and right views, [COL, ROW] (px); None frames the layer.
    highlight_sigma_px : float
        Gaussian width of a bead highlight (px), in (0, 1.6]; default 1.
    brightness : float
        Peak grey level of a highlight, in (0, 255]; default 170.
    glow : float
        Amplitude of the faint bead body relative to the highlight (1), in [0, 1]; default 0.12.
    noise_grey : float
        Camera read noise RMS (grey levels), >= 0; default 2.
    background_grey : float
        Grey level of the empty drum, in [0, 255]; default 6.
    rim_grey : float
        Grey level outside the drum's disc (its frame), in [0, 255]; default 60.
    substeps : int
        RK2 sub-steps per frame for the flowing beads, >= 1; default 4.

    Examples
    --------
    >>> DrumRender(interface="curved").scenario
    'a'
    """
    interface: str = param("straight", doc="straight (a chord) or curved (the steady slope law)",
                         choices=("straight", "curved"))
    scenario: str = param("a", doc="closure of the thickness: a (q = p R^2) or b (q = p R^2 sqrt(sin theta))",
                        choices=("a", "b"))
    p_per_s: float = param(14.0, doc="closure coefficient p (s^-1)", gt=0)
    theta_deg: float = param(31.0, doc="slope of the straight chord (deg)", gt=0, lt=80)
    r0_mm: float = param(5.0, doc="distance of the straight chord below the axis (mm)", min=0)
    fill: float = param(0.5, doc="fill fraction of the drum for the curved interface", gt=0, lt=1)
    mu: float = param(0.4348, doc="basal friction coefficient of the slope law (tan 23.5 deg)", min=0)
    eta_per_m: float = param(10.0, doc="side-wall friction coefficient eta of the slope law (m^-1)", min=0)
    gamma_dot_per_s: float = param(34.0, doc="shear rate of the slope law; written to [closure] of the scene",
                                 gt=0)
    half: str = param("right", doc="the half filmed: left, right or both (two views)",
                    choices=("left", "right", "both"))
    width_px: int = param(480, doc="frame width (px)", min=16)
    height_px: int = param(400, doc="frame height (px)", min=16)
    n_frames: int = param(512, doc="number of frames", min=2)
    seed: int = param(0, doc="random seed (packing, injection, noise)", min=0)
    left_centre_px: tuple[float, float] | None = param(None, doc="drum axis in the left view [COL, ROW]; default frames the layer")
    right_centre_px: tuple[float, float] | None = param(None, doc="drum axis in the right view [COL, ROW]; default frames the layer")
    highlight_sigma_px: float = param(1.0, doc="Gaussian width of a bead highlight (px)", gt=0, max=1.6)
    brightness: float = param(170.0, doc="peak grey level of a highlight", gt=0, max=255)
    glow: float = param(0.12, doc="amplitude of the faint bead body relative to the highlight", min=0, max=1)
    noise_grey: float = param(2.0, doc="camera read noise (grey levels, rms)", min=0)
    background_grey: float = param(6.0, doc="grey level of the empty drum", min=0, max=255)
    rim_grey: float = param(60.0, doc="grey level outside the drum's disc (its frame)", min=0, max=255)
    substeps: int = param(4, doc="RK2 sub-steps per frame for the flowing beads", min=1)

    def __post_init__(self):
        check_params(self, "render", RenderError)


@dataclass(frozen=True)
class DrumTruth:
    """The model's profiles from P (top, x = 0) to Q, gravity frame, mm; S is the surface above X.

    Made by :func:`model_truth`; every array has shape (n,), n the number of samples along the
    interface, ordered from P downhill.  X is mirrored (X -> -X) for omega < 0.

    Attributes
    ----------
    X_mm : np.ndarray, shape (n,)
        Abscissa of the interface point, origin on the drum axis, X to the right (mm).
    H_mm : np.ndarray, shape (n,)
        Height of the interface point, Z up (mm).
    S_mm : np.ndarray, shape (n,)
        Height of the free surface above each X (mm); NaN where the surface does not reach it.
    x_mm : np.ndarray, shape (n,)
        Curvilinear coordinate along the interface, 0 at P, growing downhill (mm).
    R_mm : np.ndarray, shape (n,)
        Layer thickness normal to the interface (mm).
    theta_deg : np.ndarray, shape (n,)
        Downhill slope of the interface (deg, > 0 where the layer flows down, for either sign of
        omega).
    q_mm2_per_s : np.ndarray, shape (n,)
        Flow rate per unit width, (|Omega|/2)(L^2 - X^2 - H^2) (mm^2/s).

    Examples
    --------
    >>> t = model_truth(DrumRender(), 4.0, 450.0, n_points=101)
    >>> t.X_mm.shape, bool(t.R_mm.max() > 0)
    ((101,), True)
    """
    X_mm: np.ndarray
    H_mm: np.ndarray
    S_mm: np.ndarray
    x_mm: np.ndarray
    R_mm: np.ndarray
    theta_deg: np.ndarray
    q_mm2_per_s: np.ndarray


# --------------------------------------------------------------------------------------------
# the model's profiles


def straight_interface(theta_deg: float, r0_mm: float, radius_mm: float, n: int = 2001):
    """A chord at distance ``r0_mm`` below the axis with slope ``theta_deg``, sampled from P to Q.

    Returns
    -------
    X_mm, H_mm, x_mm : (n,) arrays; x = 0 at the upper wall point P, growing downhill.
    """
    if r0_mm >= radius_mm:
        raise RenderError(f"render.r0_mm = {r0_mm} must be smaller than the drum radius {radius_mm} mm")
    th = math.radians(theta_deg)
    half_chord = math.sqrt(radius_mm ** 2 - r0_mm ** 2)
    s = np.linspace(half_chord, -half_chord, n)  # distance from the chord's midpoint, uphill positive
    X = r0_mm * math.sin(th) + s * math.cos(th)
    H = -r0_mm * math.cos(th) + s * math.sin(th)
    return X, H, half_chord - s


def exact_flow_rate(X_mm: np.ndarray, H_mm: np.ndarray, omega_rad_s: float, radius_mm: float) -> np.ndarray:
    """q = (|Omega|/2)(L^2 - X^2 - H^2) (mm^2/s): eq. 6 integrated from P on the wall."""
    return 0.5 * abs(omega_rad_s) * np.maximum(radius_mm ** 2 - X_mm ** 2 - H_mm ** 2, 0.0)


def closure_P(theta_rad: np.ndarray, p_per_s: float, scenario: str) -> np.ndarray:
    """P(x) in q = P R^2: p (scenario a) or p sqrt(sin theta) (b, sin floored at THETA_FLOOR_B_DEG)."""
    if scenario == "a":
        return np.full_like(theta_rad, p_per_s)
    floor = math.sin(math.radians(THETA_FLOOR_B_DEG))
    return p_per_s * np.sqrt(np.maximum(np.sin(theta_rad), floor))


def surface_above(X_mm: np.ndarray, H_mm: np.ndarray, R_mm: np.ndarray, theta_rad: np.ndarray,
                  X_eval: np.ndarray) -> np.ndarray:
    """The free surface height above each ``X_eval``: the upper envelope of the curve interface + R n.

    The free surface is the interface point moved by R along the normal n = (-sin theta, cos theta).
    Near the lower end it bends back (several heights for one X); the layer's top there is the
    highest of them, which is what a camera sees.  Piecewise-linear on the sampled curve.
    """
    Xf = X_mm - R_mm * np.sin(theta_rad)
    Zf = H_mm + R_mm * np.cos(theta_rad)
    out = np.full(X_eval.shape, -np.inf)
    x0, x1, z0, z1 = Xf[:-1], Xf[1:], Zf[:-1], Zf[1:]
    lo, hi = np.minimum(x0, x1), np.maximum(x0, x1)
    order = np.argsort(X_eval)
    xs = X_eval[order]
    for k in range(len(x0)):  # each segment covers a contiguous run of the sorted grid
        i0, i1 = np.searchsorted(xs, lo[k]), np.searchsorted(xs, hi[k], side="right")
        if i1 <= i0:
            continue
        dx = x1[k] - x0[k]
        t = 0.0 if dx == 0 else (xs[i0:i1] - x0[k]) / dx
        z = z0[k] + t * (z1[k] - z0[k]) if dx != 0 else np.full(i1 - i0, max(z0[k], z1[k]))
        seg = out[order[i0:i1]]
        out[order[i0:i1]] = np.maximum(seg, z)
    out[~np.isfinite(out)] = np.nan
    return out


def model_truth(r: DrumRender, omega_rpm: float, diameter_mm: float, n_points: int = 2001) -> DrumTruth:
    """The model's interface, thickness and free surface in the frame of physics.md.

    For omega < 0 the scene is mirrored (X -> -X); ``theta_deg`` keeps the canonical sign (the
    downhill slope of the layer, > 0 where it flows down).

    Parameters
    ----------
    r : DrumRender
        The model: interface, scenario, p and, for the curved interface, the slope law.
    omega_rpm : float
        Rotation speed (rpm, signed: > 0 the right side rises; < 0 mirrors the scene).
    diameter_mm : float
        Drum diameter (mm).
    n_points : int
        Samples along the interface.

    Returns
    -------
    DrumTruth
        The profiles X, H, S, x, R (mm), theta (deg) and q (mm^2/s) from P to Q, each of shape
        (n_points,).

    Raises
    ------
    RenderError
        If the straight chord lies outside the drum (``r0_mm`` >= the radius).

    Examples
    --------
    >>> import numpy as np
    >>> t = model_truth(DrumRender(theta_deg=31.0), 4.0, 450.0, n_points=101)
    >>> bool(np.allclose(t.theta_deg, 31.0))  # a straight chord
    True
    """
    L = diameter_mm / 2.0
    omega = omega_rpm * RPM
    if r.interface == "straight":
        X, H, x = straight_interface(r.theta_deg, r.r0_mm, L, n_points)
    else:
        steady = steady_interface(r, abs(omega_rpm), diameter_mm, n_points)
        X, H, x = steady
    th = theta_along(X, H)
    q = exact_flow_rate(X, H, omega, L)
    R = np.sqrt(q / closure_P(th, r.p_per_s, r.scenario))
    S = surface_above(X, H, R, th, X)
    if omega_rpm < 0:  # the mirror image: the layer flows to the right from P on the left wall
        X = -X
    return DrumTruth(X_mm=X, H_mm=H, S_mm=S, x_mm=x, R_mm=R, theta_deg=np.degrees(th), q_mm2_per_s=q)


def theta_along(X_mm: np.ndarray, H_mm: np.ndarray) -> np.ndarray:
    """Slope atan(dH/dX) (rad) of a dense curve sampled from P to Q in the canonical frame (X decreasing).

    Second-order centred differences of X and H along the samples (one-sided at the ends).
    """
    return np.arctan2(-np.gradient(H_mm), -np.gradient(X_mm))


def steady_interface(r: DrumRender, omega_rpm: float, diameter_mm: float, n_points: int):
    """The curved steady interface of the forward model (scenario a, the paper's closure).

    Uses :func:`closures.steady_drum.solve_steady_drum`; returns X_mm, H_mm, x_mm from P to Q.
    """
    from closures.models import Bonamy
    from closures.steady_drum import solve_steady_drum

    model = Bonamy(mu=r.mu, eta_per_m=r.eta_per_m, gamma_dot_per_s=r.gamma_dot_per_s, p_per_s=r.p_per_s)
    sd = solve_steady_drum(model, omega_rpm, diameter_mm, r.fill, n_points)
    X, H, x = (np.asarray(a, float) for a in (sd.X_mm, sd.H_mm, sd.x_mm))
    return X, H, x - x[0]


# --------------------------------------------------------------------------------------------
# beads


class LayerFlow:
    """Kinematics of the flowing layer on a dense grid along the interface (canonical frame, omega > 0).

    Parameters
    ----------
    X, H, x, R, theta_rad : (n,) the model's profiles from P to Q, canonical frame (flow to the left).
    p_per_s, scenario : the closure; omega_abs : |Omega| (rad/s).
    """

    def __init__(self, X, H, x, R, theta_rad, p_per_s, scenario, omega_abs):
        self.x_grid = x
        self.X, self.H, self.R, self.th = X, H, R, theta_rad
        self.P = closure_P(theta_rad, p_per_s, scenario)
        self.dP = np.gradient(self.P, x)
        self.w = X * np.cos(theta_rad) + H * np.sin(theta_rad)
        self.omega = omega_abs
        area = np.concatenate([[0.0], np.cumsum(0.5 * (R[1:] + R[:-1]) * np.diff(x))])
        self.area_cdf = area

    def interp(self, arr, x):
        return np.interp(x, self.x_grid, arr)

    def velocity(self, x, h):
        """(dx/dt, dh/dt) in mm/s: v_x = 2 P h, v_h = |Omega| w - P' h^2."""
        P = self.interp(self.P, x)
        return 2.0 * P * h, self.omega * self.interp(self.w, x) - self.interp(self.dP, x) * h * h

    def step(self, x, h, dt, n_sub):
        """Midpoint (RK2) steps of the bead positions over ``dt`` seconds."""
        tau = dt / n_sub
        for _ in range(n_sub):
            vx, vh = self.velocity(x, h)
            vx2, vh2 = self.velocity(x + 0.5 * tau * vx, h + 0.5 * tau * vh)
            x = x + tau * vx2
            h = h + tau * vh2
        return x, np.minimum(h, self.interp(self.R, x))

    def sample_uniform(self, n, rng):
        """``n`` positions uniform over the layer's area."""
        x = np.interp(rng.uniform(0, self.area_cdf[-1], n), self.area_cdf, self.x_grid)
        return x, rng.uniform(0, 1, n) * self.interp(self.R, x)

    def to_gravity(self, x, h):
        """Curvilinear (x, h) -> gravity-frame (X, Z) in mm (canonical frame)."""
        th = self.interp(self.th, x)
        return self.interp(self.X, x) - h * np.sin(th), self.interp(self.H, x) + h * np.cos(th)

    def to_curvilinear(self, X, Z):
        """Gravity-frame (X, Z) -> (x, h): the nearest interface sample, then along its tangent and normal."""
        from scipy.spatial import cKDTree

        if not hasattr(self, "_tree"):
            self._tree = cKDTree(np.column_stack([self.X, self.H]))
        _, i = self._tree.query(np.column_stack([X, Z]))
        dX, dZ = X - self.X[i], Z - self.H[i]
        c, s = np.cos(self.th[i]), np.sin(self.th[i])
        return self.x_grid[i] - (dX * c + dZ * s), -dX * s + dZ * c


class DrumBeads:
    """Every bead of the drum: the bed's in the drum frame, the layer's in (x, h); canonical frame.

    The two exchange beads as the physics does: a bed bead the rotation carries above the interface
    (where the bed feeds the layer) becomes a layer bead at its place, and a layer bead carried
    below it (where the layer deposits) becomes a bed bead at its place, turning with the drum from
    then on.  One bead density throughout, so nothing appears or vanishes at the interface.

    Parameters
    ----------
    flow : LayerFlow; H_of : interface height above X (canonical); radius_mm : L;
    bed_xz : (X0, Z0) of the bed beads at t = 0 (drum frame = gravity frame at t = 0);
    looks : callable n -> (amplitude, sigma) arrays; bead_area_mm2 : area per bead (mm^2).
    """

    def __init__(self, flow: LayerFlow, H_of, radius_mm: float, bed_xz, looks, bead_area_mm2: float,
                 rng: np.random.Generator):
        self.flow, self.H_of, self.L, self.looks = flow, H_of, radius_mm, looks
        X0, Z0 = bed_xz
        keep = Z0 < H_of(X0)  # the beads above the interface at t = 0 are replaced by the layer's
        self.bX0, self.bZ0 = X0[keep], Z0[keep]
        self.b_amp, self.b_sig = looks(self.bX0.size)
        n0 = rng.poisson(flow.area_cdf[-1] / bead_area_mm2)
        self.lx, self.lh = flow.sample_uniform(n0, rng)
        self.l_amp, self.l_sig = looks(n0)

    def bed_at(self, angle: float) -> tuple[np.ndarray, np.ndarray]:
        """Bed positions (gravity frame, canonical) after the drum turned by ``angle`` (rad, CCW)."""
        c, s = math.cos(angle), math.sin(angle)
        return self.bX0 * c - self.bZ0 * s, self.bX0 * s + self.bZ0 * c

    def positions(self, angle: float):
        """(X, Z, amplitude, sigma) of every bead at drum angle ``angle`` (canonical frame, mm)."""
        bX, bZ = self.bed_at(angle)
        lX, lZ = self.flow.to_gravity(self.lx, self.lh)
        return (np.concatenate([bX, lX]), np.concatenate([bZ, lZ]),
                np.concatenate([self.b_amp, self.l_amp]), np.concatenate([self.b_sig, self.l_sig]))

    def advance(self, angle: float, dt: float, substeps: int) -> None:
        """Move the layer by ``dt`` and exchange beads with the bed, which is now at ``angle``."""
        x, h = self.flow.step(self.lx, self.lh, dt, substeps)
        out = (h < 0) | (x < 0) | (x > self.flow.x_grid[-1])
        if out.any():  # deposited: into the bed, fixed in the drum from now on
            X, Z = self.flow.to_gravity(x[out], h[out])
            c, s = math.cos(angle), math.sin(angle)
            self.bX0 = np.concatenate([self.bX0, X * c + Z * s])
            self.bZ0 = np.concatenate([self.bZ0, -X * s + Z * c])
            self.b_amp = np.concatenate([self.b_amp, self.l_amp[out]])
            self.b_sig = np.concatenate([self.b_sig, self.l_sig[out]])
        x, h, amp, sig = x[~out], h[~out], self.l_amp[~out], self.l_sig[~out]
        bX, bZ = self.bed_at(angle)
        up = bZ >= self.H_of(bX)
        if up.any():  # eroded: the bed beads now above the interface join the layer where they are
            ex, eh = self.flow.to_curvilinear(bX[up], bZ[up])
            eh = np.clip(eh, 0.0, self.flow.interp(self.flow.R, ex))
            x, h = np.concatenate([x, ex]), np.concatenate([h, eh])
            amp, sig = np.concatenate([amp, self.b_amp[up]]), np.concatenate([sig, self.b_sig[up]])
            keep = ~up
            self.bX0, self.bZ0 = self.bX0[keep], self.bZ0[keep]
            self.b_amp, self.b_sig = self.b_amp[keep], self.b_sig[keep]
        self.lx, self.lh, self.l_amp, self.l_sig = x, h, amp, sig


def bed_lattice(radius_mm: float, spacing_mm: float, rng: np.random.Generator):
    """A jittered triangular lattice filling the disc (drum frame at t = 0), mm."""
    dz = spacing_mm * math.sqrt(3) / 2
    rows = np.arange(-radius_mm, radius_mm + dz, dz)
    cols = np.arange(-radius_mm, radius_mm + spacing_mm, spacing_mm)
    X, Z = np.meshgrid(cols, rows)
    X = X + 0.5 * spacing_mm * (np.arange(len(rows)) % 2)[:, None]
    X, Z = X.ravel(), Z.ravel()
    X = X + rng.uniform(-0.15, 0.15, X.size) * spacing_mm
    Z = Z + rng.uniform(-0.15, 0.15, Z.size) * spacing_mm
    keep = X ** 2 + Z ** 2 < (radius_mm - 0.5 * spacing_mm) ** 2
    return X[keep], Z[keep]


def bead_looks(n: int, r: DrumRender, rng: np.random.Generator):
    """Per-bead highlight amplitude and width (beads at different depths look different)."""
    return r.brightness * rng.uniform(0.55, 1.0, n), r.highlight_sigma_px * rng.uniform(0.85, 1.15, n)


def interface_height_fn(truth: DrumTruth):
    """Z of the interface above X, extended by +inf beyond P's side and -inf beyond Q's side."""
    order = np.argsort(truth.X_mm)
    Xs, Hs = truth.X_mm[order], truth.H_mm[order]
    p_on_right = truth.X_mm[0] > truth.X_mm[-1]

    def height(X):
        out = np.interp(X, Xs, Hs)
        out[X > Xs[-1]] = np.inf if p_on_right else -np.inf
        out[X < Xs[0]] = -np.inf if p_on_right else np.inf
        return out

    return height


# --------------------------------------------------------------------------------------------
# views and frames


@dataclass(frozen=True)
class View:
    name: str
    centre_px: tuple[float, float]
    frames_dir: Path


def default_centre(truth: DrumTruth, side: str, shape: tuple[int, int], px_mm: float,
                   radius_mm: float) -> tuple[float, float]:
    """An axis position that frames the layer in this half, the rim just in view at the side."""
    rows, cols = shape
    if side == "right":
        cx = 4.0
        X_lo, X_hi = -4.0 * px_mm, (cols - 1 - 4.0) * px_mm
    else:
        cx = cols - 1 - 4.0
        X_lo, X_hi = -(cols - 1 - 4.0) * px_mm, 4.0 * px_mm
    inside = (truth.X_mm >= X_lo) & (truth.X_mm <= X_hi)
    z_lo = np.nanmin(truth.H_mm[inside]) if inside.any() else -radius_mm / 4
    z_hi = np.nanmax(truth.S_mm[inside]) if inside.any() else radius_mm / 4
    z_mid = 0.5 * (z_lo + z_hi)
    cy = (rows - 1) / 2 + z_mid / px_mm
    return float(cx), float(round(cy, 1))


# what the truth's H and S are (docs/conventions.md, "H and S are lines of bead centres"): the bed's
# centres turn with the drum below H, the layer's centres fill H < n < H + R along the normal
DEFINITIONS = {
    "H_definition": "H: boundary between the centres of the beads turning with the drum and of the flowing beads",
    "S_definition": "S: top of the flowing beads' centres, H + R along the normal (q = P R^2); their tops are d/2 higher",
}


def write_truth(path: Path, truth: DrumTruth, attrs: dict) -> None:
    """``truth.h5``: /truth/X_mm, H_mm, S_mm, x_mm, R_mm, theta_deg, q_mm2_per_s and the parameters."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            g = f.create_group("truth")
            for name, units in (("X_mm", "mm"), ("H_mm", "mm"), ("S_mm", "mm"), ("x_mm", "mm"),
                                ("R_mm", "mm"), ("theta_deg", "deg"), ("q_mm2_per_s", "mm^2/s")):
                write_dataset(g, name, getattr(truth, name), units)
            for k, v in attrs.items():
                if v is None:
                    continue
                g.attrs[k] = np.asarray(v) if isinstance(v, (list, tuple)) else v
        tmp.replace(path)
    finally:
        if tmp.exists():
            tmp.unlink()


def render(doc: dict, out_dir: Path, *, force: bool = False, progress: bool = False) -> Path:
    """Render a half-drum movie (or both halves) and its ground truth.

    Parameters
    ----------
    doc : dict
        Scene TOML data with ``[scene] kind = "drum"``, ``[beads]``, ``[drum]`` (omega_rpm required)
        and a ``[render]`` table (:class:`DrumRender`).
    out_dir : Path
        Receives ``frames/frame_00000.png ...`` (or ``left/frames``, ``right/frames`` for
        ``half = "both"``), ``scene.toml`` (this scene pointing at the frames, ``centre_px`` filled
        in, ``[closure] gamma_dot_per_s`` from the model) and ``truth.h5``.
    force : bool
        Replace frames already in the output folders.
    progress : bool
        Show a progress bar.

    Returns
    -------
    Path
        ``out_dir/scene.toml``, ready for ``drumflow run``.

    Raises
    ------
    RenderError
        If the scene is not a drum, lacks a required key or ``drum.omega_rpm`` (or it is 0), a
        ``[render]`` value is unknown or out of range, or frames exist and ``force`` is False.

    Examples
    --------
    >>> import tempfile
    >>> doc = {"scene": {"kind": "drum", "fps": 250.0, "pixel_size_mm": 0.468}, "beads": {"diameter_mm": 3.0},
    ...        "drum": {"omega_rpm": 4.0}, "render": {"n_frames": 2, "width_px": 64, "height_px": 48}}
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     render(doc, Path(tmp)).name
    'scene.toml'
    """
    out_dir = Path(out_dir)
    scene = MovieScene.from_doc(doc)
    if scene.kind != "drum":
        raise RenderError("render: scene.kind must be \"drum\" for the drum renderer")
    r = from_table(DrumRender, doc.get("render"), "render")
    if scene.omega_rpm is None or scene.omega_rpm == 0:
        raise RenderError("render: drum.omega_rpm (not 0) is required to render a drum")
    omega_rpm = scene.omega_rpm
    omega = omega_rpm * RPM
    L = scene.drum_diameter_mm / 2
    px = scene.pixel_size_mm
    dt = 1.0 / scene.fps
    d = scene.diameter_mm
    shape = (r.height_px, r.width_px)
    rng = np.random.default_rng(r.seed)

    truth = model_truth(r, omega_rpm, scene.drum_diameter_mm)
    sign = 1.0 if omega_rpm > 0 else -1.0
    th_c = np.radians(truth.theta_deg)  # the slope is stored as in the canonical frame (> 0 downhill)
    flow = LayerFlow(truth.X_mm * sign, truth.H_mm, truth.x_mm, truth.R_mm, th_c, r.p_per_s,
                     r.scenario, abs(omega))

    sides = ["left", "right"] if r.half == "both" else [r.half]
    views = []
    for side in sides:
        given = getattr(r, f"{side}_centre_px")
        if r.half != "both" and scene.centre_px is not None:
            given = scene.centre_px
        centre = tuple(map(float, given)) if given is not None else default_centre(truth, side, shape, px, L)
        frames_dir = out_dir / "frames" if r.half != "both" else out_dir / side / "frames"
        views.append(View(side, centre, frames_dir))
    for v in views:
        v.frames_dir.mkdir(parents=True, exist_ok=True)
        old = sorted(v.frames_dir.glob("frame_*.png"))
        if old and not force:
            raise RenderError(f"{v.frames_dir}: frames exist (use --force to replace them)")
        for p in old:
            p.unlink()

    H_c = interface_height_fn(DrumTruth(**{**truth.__dict__, "X_mm": truth.X_mm * sign}))
    bead_area = d * d * math.sqrt(3) / 2
    beads = DrumBeads(flow, H_c, L, bed_lattice(L, d, rng), lambda n: bead_looks(n, r, rng), bead_area, rng)

    backgrounds = {}
    rr, cc = np.mgrid[0:shape[0], 0:shape[1]]
    for v in views:
        dist = np.hypot(cc - v.centre_px[0], rr - v.centre_px[1]) * px
        backgrounds[v.name] = np.where(dist < L, r.background_grey, r.rim_grey).astype(np.float64)
    gain = np.ones(shape)
    png = [cv2.IMWRITE_PNG_COMPRESSION, 1]

    it = range(r.n_frames)
    if progress:
        from tqdm import tqdm
        it = tqdm(it, desc="render drum", unit="frame")
    for i in it:
        Xc, Z, amp, sig = beads.positions(abs(omega) * i * dt)
        X = sign * Xc
        for v in views:
            col = v.centre_px[0] + X / px
            row = v.centre_px[1] - Z / px
            seen = (col > -6) & (col < shape[1] + 6) & (row > -6) & (row < shape[0] + 6)
            c, rw, am, sg = col[seen], row[seen], amp[seen], sig[seen]
            signal = draw_spots(shape, c, rw, am, sg)
            if r.glow > 0:
                signal += draw_spots(shape, c, rw, am * r.glow, np.full(c.size, 0.3 * d / px))
            img = camera(signal + backgrounds[v.name], gain, 0.0, r.noise_grey, rng)
            cv2.imwrite(str(v.frames_dir / f"frame_{i:05d}.png"), img, png)
        beads.advance(abs(omega) * (i + 1) * dt, dt, r.substeps)

    out_doc = {k: v for k, v in doc.items() if k != "views"}
    out_doc["scene"] = dict(doc["scene"])
    out_doc["drum"] = dict(doc.get("drum", {}))
    out_doc.setdefault("closure", {})
    out_doc["closure"] = {"gamma_dot_per_s": r.gamma_dot_per_s}
    if r.half == "both":
        out_doc["scene"].pop("frames", None)
        out_doc["drum"].pop("centre_px", None)
        out_doc["views"] = [{"frames": f"{v.name}/frames", "centre_px": list(v.centre_px)} for v in views]
    else:
        out_doc["scene"]["frames"] = "frames"
        out_doc["drum"]["centre_px"] = list(views[0].centre_px)
    write_scene_toml(out_dir / "scene.toml", out_doc, "rendered by synthetic.drum_movie; truth in truth.h5")
    attrs = {k: v for k, v in asdict(r).items()}
    attrs.update(omega_rpm=omega_rpm, diameter_mm=scene.drum_diameter_mm, pixel_size_mm=px,
                 fps=scene.fps, bead_diameter_mm=d, theta_floor_b_deg=THETA_FLOOR_B_DEG,
                 **DEFINITIONS)
    for v in views:
        attrs[f"{v.name}_centre_px"] = list(v.centre_px)
    write_truth(out_dir / "truth.h5", truth, attrs)
    log.debug("rendered %d frames of %s to %s", r.n_frames, "+".join(sides), out_dir)
    return out_dir / "scene.toml"
