"""The scenes of the demo campaign: the default elementary slice and, at each Omega, a slice at the
steady drum's centre and a half-drum movie with the curved interface of the true closure.

The true closure is the paper's (eq. 21 with p fitted in the drum, p = 14 1/s); the slice of each
Omega takes its slope and thickness from the steady drum this closure predicts
(:func:`closures.solve_steady_drum`), so the drum fits of a campaign can be checked against it.

* :data:`DEFAULT_SLICE`: the paper's elementary slice, a scene document;
* :data:`TRUE_CLOSURE`: the campaign's true closure (:class:`closures.Bonamy` parameters);
* :data:`CAMPAIGN_RPM`: the campaign's rotation speeds (rpm);
* :func:`campaign_docs`: the slice and drum scene documents of one Omega.
"""
from __future__ import annotations

__all__ = ["DEFAULT_SLICE", "TRUE_CLOSURE", "CAMPAIGN_RPM", "campaign_docs"]

DEFAULT_SLICE = {
    "scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
    "beads": {"diameter_mm": 3.0, "porthole_factor": 1.61},
    "drum": {"gap_mm": 7.0},
    "render": {"seed": 1, "n_frames": 300, "theta_deg": 35.0, "gamma_dot_per_s": 34.0, "R_mm": 12.0,
               "lambda_creep_mm": 7.6},
}
"""The paper's elementary slice as scene TOML data (gamma_dot = 34 1/s, theta = 35 deg, R = 12 mm,
lambda_creep = 7.6 mm, porthole factor 1.61), 300 frames at 1 kHz and 0.227 mm/px; a ``[render]``
table for :func:`synthetic.render_movie`."""

TRUE_CLOSURE = {"gamma_dot_per_s": 34.0, "p_per_s": 14.0, "mu": 0.4348, "eta_per_m": 10.0}
"""The campaign's true closure: :class:`closures.Bonamy` parameters (1/s, 1, 1/m)."""

CAMPAIGN_RPM = (2.0, 4.0, 6.0)
"""The rotation speeds of the demo campaign (rpm)."""


def campaign_docs(omega_rpm: float) -> tuple[dict, dict]:
    """The slice and drum scene documents of one Omega (the slice at the steady drum's centre).

    Parameters
    ----------
    omega_rpm : float
        Rotation speed (rpm, > 0).

    Returns
    -------
    slice_doc, drum_doc : dict
        Scene TOML data with a ``[render]`` table each, for :func:`synthetic.render_movie`.

    Examples
    --------
    >>> s, d = campaign_docs(4.0)
    >>> s["scene"]["kind"], d["scene"]["kind"], d["drum"]["omega_rpm"]
    ('slice', 'drum', 4.0)
    >>> 25 < s["render"]["theta_deg"] < 40
    True
    """
    from closures.models import Bonamy
    from closures.steady_drum import solve_steady_drum

    centre = solve_steady_drum(Bonamy(**TRUE_CLOSURE), omega_rpm)
    slice_doc = {
        "scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
        "beads": {"diameter_mm": 3.0}, "drum": {"gap_mm": 7.0},
        "output": {"features": False, "tracks": False},
        "render": {"seed": int(10 + omega_rpm), "n_frames": 150, "theta_deg": round(float(centre.theta_centre_deg), 3),
                   "R_mm": round(float(centre.R_centre_mm), 3), "gamma_dot_per_s": TRUE_CLOSURE["gamma_dot_per_s"],
                   "lambda_creep_mm": 7.6, "surface_row_px": 30.0, "height_px": 320, "flow_direction": -1},
    }
    drum_doc = {
        "scene": {"kind": "drum", "frames": "frames", "fps": 250.0, "pixel_size_mm": 0.468},
        "beads": {"diameter_mm": 3.0}, "drum": {"diameter_mm": 450.0, "gap_mm": 7.0, "omega_rpm": omega_rpm},
        "interfaces": {"burst_frames": 25, "bursts": 10},
        "render": {"interface": "curved", "scenario": "a", "p_per_s": TRUE_CLOSURE["p_per_s"],
                   "mu": TRUE_CLOSURE["mu"], "eta_per_m": TRUE_CLOSURE["eta_per_m"],
                   "gamma_dot_per_s": TRUE_CLOSURE["gamma_dot_per_s"], "half": "right", "n_frames": 256,
                   "seed": int(20 + omega_rpm)},
    }
    return slice_doc, drum_doc
