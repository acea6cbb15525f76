"""A drum output's closure products: ``/interfaces/curvilinear`` and ``/closures``.

The layouts are listed in each writer's docstring; :func:`pipeline.store.results.load_results`
reads them back.
"""
from __future__ import annotations

import numpy as np

from closures.fitting import DrumClosures
from closures.geometry import Curvilinear

from pipeline.store.writer import write, write_fitted


def write_curvilinear(group, curv: Curvilinear, q_mm2_per_s: np.ndarray) -> None:
    """Write the ``/interfaces/curvilinear`` group of a drum output into ``group``.

    Datasets x_mm, X_mm, H_mm, theta_deg, theta_std_deg, R_mm, q_mm2_per_s, valid (one length);
    attributes
    x0_X_mm, x0_H_mm, x0_kind, omega_sign, H_noise_mm, S_noise_mm.
    """
    q = np.asarray(q_mm2_per_s, dtype=float)
    if q.shape != curv.x_mm.shape:
        raise ValueError(f"q has shape {q.shape}, the profile {curv.x_mm.shape}")
    write(group, "x_mm", curv.x_mm, "mm")
    write(group, "X_mm", curv.X_mm, "mm")
    write(group, "H_mm", curv.H_mm, "mm")
    write(group, "theta_deg", curv.theta_deg, "deg")
    write(group, "R_mm", curv.R_mm, "mm")
    write(group, "q_mm2_per_s", q, "mm^2/s")
    write(group, "theta_std_deg", curv.theta_std_deg, "deg")
    write(group, "valid", curv.valid.astype(np.uint8), "1")
    group.attrs["x0_X_mm"] = curv.x0_X_mm
    group.attrs["x0_H_mm"] = curv.x0_H_mm
    group.attrs["x0_kind"] = curv.x0_kind
    group.attrs["omega_sign"] = curv.omega_sign
    group.attrs["H_noise_mm"] = curv.H_noise_mm
    group.attrs["S_noise_mm"] = curv.S_noise_mm


def write_closures(group, dc: DrumClosures) -> None:
    """Write a :class:`DrumClosures` into the ``/closures`` group.

    Attributes: p_a_per_s, p_b_per_s, mu, eta_per_m, mu_fitted_p, eta_fitted_p_per_m with _ci95;
    rms_a_mm, rms_b_mm, best, best_reason, slope_contrast, gamma_dot_per_s, omega_rpm,
    q_agreement, L_omega_x_start_mm, L_omega_x_end_mm, L_omega_theta_deg.
    Datasets: x_mm, q_mm2_per_s, q_integrated_mm2_per_s, R_a_mm, R_b_mm, F_per_rho_mm2_per_s2,
    F_per_rho_fitted_p_mm2_per_s2; groups F1F2 and F1F2_fitted_p with theta_deg, F1_mm_per_s,
    F1_mm_per_s_ci95, F2_per_mm_per_s, F2_per_mm_per_s_ci95, n_points.
    Without a shear rate (``dc.gamma_dot_per_s`` None) the mu, eta, gamma_dot and F items are not
    written and the attribute ``needs_gamma_dot`` says, in one line, what they need.
    """
    s, m = dc.scenarios, dc.mu_eta
    write_fitted(group, "p_a_per_s", s.p_a_per_s, s.p_a_per_s_ci95)
    write_fitted(group, "p_b_per_s", s.p_b_per_s, s.p_b_per_s_ci95)
    attrs = {"rms_a_mm": s.rms_a_mm, "rms_b_mm": s.rms_b_mm, "best": s.best, "best_reason": s.reason,
             "slope_contrast": s.slope_contrast,
             "omega_rpm": dc.omega_rpm, "q_agreement": dc.q_agreement,
             "L_omega_x_start_mm": dc.slope_range.x_start_mm,
             "L_omega_x_end_mm": dc.slope_range.x_end_mm,
             "L_omega_theta_deg": dc.slope_range.theta_deg}
    if m is not None:
        write_fitted(group, "mu", m.mu, m.mu_ci95)
        write_fitted(group, "eta_per_m", m.eta_per_m, m.eta_per_m_ci95)
        write_fitted(group, "mu_fitted_p", m.mu_fitted_p, m.mu_fitted_p_ci95)
        write_fitted(group, "eta_fitted_p_per_m", m.eta_fitted_p_per_m, m.eta_fitted_p_per_m_ci95)
        attrs["n_points_mu_eta"] = m.n_points
    if dc.gamma_dot_per_s is not None:
        attrs["gamma_dot_per_s"] = dc.gamma_dot_per_s
    else:
        attrs["needs_gamma_dot"] = dc.needs_gamma_dot
    if dc.best_single_lag:
        attrs["best_single_lag"] = dc.best_single_lag
    s0 = dc.scenarios_zero_lag
    if s0 is not None:
        write_fitted(group, "p_a_zero_lag_per_s", s0.p_a_per_s, s0.p_a_per_s_ci95)
        write_fitted(group, "p_b_zero_lag_per_s", s0.p_b_per_s, s0.p_b_per_s_ci95)
        attrs.update(best_zero_lag=s0.best, rms_a_zero_lag_mm=s0.rms_a_mm, rms_b_zero_lag_mm=s0.rms_b_mm)
    s0n = dc.scenarios_zero_lag_no_reach
    if s0n is not None:  # the zero-lag fit without H's highlight-reach correction (check_zero_lag)
        attrs.update(best_zero_lag_no_reach=s0n.best, rms_a_zero_lag_no_reach_mm=s0n.rms_a_mm,
                     rms_b_zero_lag_no_reach_mm=s0n.rms_b_mm)
    for k, v in attrs.items():
        group.attrs[k] = v
    write(group, "x_mm", dc.x_mm, "mm")
    write(group, "q_mm2_per_s", dc.q_mm2_per_s, "mm^2/s")
    write(group, "q_integrated_mm2_per_s", dc.q_integrated_mm2_per_s, "mm^2/s")
    write(group, "R_a_mm", s.R_a_mm, "mm")
    write(group, "R_b_mm", s.R_b_mm, "mm")
    if dc.F_per_rho_mm2_per_s2 is not None:
        write(group, "F_per_rho_mm2_per_s2", dc.F_per_rho_mm2_per_s2, "mm^2/s^2")
        write(group, "F_per_rho_fitted_p_mm2_per_s2", dc.F_per_rho_fitted_p_mm2_per_s2, "mm^2/s^2")
    for name, f in (("F1F2", dc.F1F2), ("F1F2_fitted_p", dc.F1F2_fitted_p)):
        if f is None:
            continue
        g = group.require_group(name)
        write(g, "theta_deg", f.theta_deg, "deg")
        write(g, "F1_mm_per_s", f.F1_mm_per_s, "mm/s")
        write(g, "F1_mm_per_s_ci95", f.F1_mm_per_s_ci95, "mm/s")
        write(g, "F2_per_mm_per_s", f.F2_per_mm_per_s, "1/(mm s)")
        write(g, "F2_per_mm_per_s_ci95", f.F2_per_mm_per_s_ci95, "1/(mm s)")
        write(g, "n_points", f.n_points, "1")
