"""Closure models: validation, numpy laws against the numba kernels, and every model's exchange
against its exact solution (closed forms, and scipy's ODE integrator as an independent oracle)."""
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from closures.exceptions import ClosureError
from closures.models import G_MM_PER_S2, MODELS, Bonamy, Taberlet, loop_kernel
from pipeline.config.closure import make_model
from pipeline.errors import ConfigError

DEG = math.pi / 180


def law(model, which, R, th):
    R, th = np.broadcast_arrays(np.asarray(R, float), np.asarray(th, float))
    out = np.empty(R.size)
    loop_kernel(which, model.kind, model.kernel_params(), R.ravel().copy(), th.ravel().copy(), out)
    return out.reshape(R.shape)


def ode_solution(model, R0, th, t):
    """R(t) of dR/dt = Gamma(theta, R) by scipy (rtol 1e-12), stopped at R = 0."""
    def stop(_, y):
        return y[0]
    stop.terminal = True
    sol = solve_ivp(lambda _, y: [float(model.exchange(th, y[0]))], (0.0, t), [R0], method="DOP853",
                    rtol=1e-12, atol=1e-12, events=stop)
    return 0.0 if sol.status == 1 else float(sol.y[0, -1])


def test_make_model_defaults_and_p():
    m = make_model("bonamy", {})
    assert m.gamma_dot_per_s == 34.0 and m.p == 17.0 and m.eta_per_m == 10.0
    assert make_model("bonamy", {"p_per_s": 14.0}).p == 14.0
    assert make_model("bonamy", {"model": "bonamy", "mu": 0.4}).mu == 0.4
    assert set(MODELS) == {"bonamy", "coulomb", "rajchenbach", "taberlet", "bcre", "boutreux"}


@pytest.mark.parametrize("name, table, key", [
    ("granite", {}, "closure.model"),
    ("bonamy", {"muu": 0.4}, "closure.muu"),
    ("bonamy", {"mu": -0.1}, "closure.mu"),
    ("bonamy", {"gamma_dot_per_s": 0}, "closure.gamma_dot_per_s"),
    ("bonamy", {"eta_per_m": "ten"}, "closure.eta_per_m"),
    ("coulomb", {"eta_per_m": 10.0}, "closure.eta_per_m"),
    ("taberlet", {"gap_mm": -7.0}, "closure.gap_mm"),
])
def test_make_model_refuses_bad_keys(name, table, key):
    with pytest.raises(ConfigError, match=key.replace(".", r"\.")):
        make_model(name, table)


@pytest.mark.parametrize("cls, kw, key", [
    (Bonamy, {"mu": -0.1}, "closure.mu"),
    (Bonamy, {"gamma_dot_per_s": 0.0}, "closure.gamma_dot_per_s"),
    (Bonamy, {"eta_per_m": math.nan}, "closure.eta_per_m"),
    (Bonamy, {"theta_d_deg": math.inf}, "closure.theta_d_deg"),
    (Bonamy, {"p_per_s": -1.0}, "closure.p_per_s"),
    (Taberlet, {"gap_mm": -7.0}, "closure.gap_mm"),
])
def test_models_built_in_python_refuse_bad_values(cls, kw, key):
    with pytest.raises(ClosureError, match=key.replace(".", r"\.")):
        cls(**kw)


def test_make_model_refuses_nan():
    with pytest.raises(ConfigError, match=r"closure\.mu = nan"):
        make_model("bonamy", {"mu": math.nan})


@pytest.mark.parametrize("name", sorted(MODELS))
def test_numpy_laws_match_kernels(name):
    m = make_model(name, {})
    R = np.linspace(0.0, 60.0, 31)[:, None]
    th = np.radians(np.linspace(-30.0, 85.0, 47))[None, :]
    for which, f in ((0, m.flux(R, th)), (1, m.wave_speed(R, th)), (2, m.exchange(th, R))):
        np.testing.assert_allclose(law(m, which, R, th), np.broadcast_to(f, (31, 47)), rtol=1e-13, atol=1e-10)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_wave_speed_is_dq_dR_and_flux_inverts(name):
    m = make_model(name, {})
    R = np.linspace(1.0, 50.0, 25)
    th = np.radians(35.0)
    h = 1e-5
    np.testing.assert_allclose(m.wave_speed(R, th), (m.flux(R + h, th) - m.flux(R - h, th)) / (2 * h), rtol=1e-8)
    assert np.all(m.wave_speed(R, th) >= 0)
    np.testing.assert_allclose(m.thickness_from_flux(m.flux(R, th), th), R, rtol=1e-13)


def test_selected_thickness_paper_values():
    m = make_model("bonamy", {})
    assert m.F2_per_mm_s * 1e3 == pytest.approx(113.3, abs=0.1)  # notes: ~113 1/(m s)
    assert float(m.selected_thickness(30 * DEG)) == pytest.approx(17.7, abs=0.05)


@pytest.mark.parametrize("R0", [1.0, 5.0, 17.0, 30.0, 80.0])
def test_bonamy_tanh_and_coth_laws(R0):
    """Uniform layer above repose: R = k tanh(lam t + atanh(R0/k)) (R0 < k), k coth(...) (R0 > k)."""
    m = make_model("bonamy", {})
    th = 30 * DEG
    F1, F2 = float(m.F1(th)), m.F2_per_mm_s
    k, lam = math.sqrt(F1 / F2), math.sqrt(F1 * F2)
    t = np.array([0.0, 0.01, 0.1, 0.5, 1.0, 3.0])
    if R0 < k:
        exact = k * np.tanh(lam * t + math.atanh(R0 / k))
    else:
        exact = k / np.tanh(lam * t + math.atanh(k / R0))  # acoth(R0/k) = atanh(k/R0)
    got = np.array([m.exchange_step(R0, th, ti) for ti in t])
    np.testing.assert_allclose(got, exact, rtol=1e-12)
    assert got[-1] == pytest.approx(ode_solution(m, R0, th, 3.0), rel=1e-9)


def test_bonamy_finite_time_stop_below_repose():
    """Below repose: R = k tan(atan(R0/k) - lam t), exactly 0 from t* = atan(R0/k)/lam on."""
    m = make_model("bonamy", {})
    th = 20 * DEG
    R0 = 8.0
    F1, F2 = float(m.F1(th)), m.F2_per_mm_s
    assert F1 < 0
    k, lam = math.sqrt(-F1 / F2), math.sqrt(-F1 * F2)
    t_stop = math.atan(R0 / k) / lam
    for t in (0.1 * t_stop, 0.5 * t_stop, 0.99 * t_stop):
        assert m.exchange_step(R0, th, t) == pytest.approx(k * math.tan(math.atan(R0 / k) - lam * t), rel=1e-10)
    assert m.exchange_step(R0, th, t_stop * (1 + 1e-12)) == 0.0
    assert m.exchange_step(R0, th, 10 * t_stop) == 0.0
    assert m.exchange_step(0.0, th, 1.0) == 0.0  # a dry bed below repose stays dry


@pytest.mark.parametrize("name", sorted(MODELS))
@pytest.mark.parametrize("theta_deg, R0", [(35.0, 2.0), (35.0, 40.0), (29.0, 6.0), (15.0, 6.0)])
def test_every_model_exchange_against_ode(name, theta_deg, R0):
    """The exact per-cell update equals scipy's solution of dR/dt = Gamma(theta, R) (no cutoff here:
    the slopes are above theta_d, or the layer deposits)."""
    m = make_model(name, {})
    th = theta_deg * DEG
    for t in (0.003, 0.05, 0.4):
        assert m.exchange_step(R0, th, t) == pytest.approx(ode_solution(m, R0, th, t), rel=1e-8, abs=1e-10)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_exchange_step_is_a_semigroup(name):
    """Exact solutions compose: 100 steps of dt equal one step of 100 dt."""
    m = make_model(name, {})
    for theta_deg, R0 in ((40.0, 3.0), (35.0, 30.0), (18.0, 10.0)):
        R = R0
        for _ in range(100):
            R = m.exchange_step(R, theta_deg * DEG, 0.002)
        assert R == pytest.approx(m.exchange_step(R0, theta_deg * DEG, 0.2), rel=1e-10, abs=1e-12)


def test_closed_forms_of_the_alternative_models():
    th = 35 * DEG
    c = make_model("coulomb", {})
    F1 = G_MM_PER_S2 / 34.0 * (math.sin(th) - 0.435 * math.cos(th))
    assert c.exchange_step(2.0, th, 0.1) == pytest.approx(2.0 + F1 * 0.1, rel=1e-14)
    assert c.exchange_step(2.0, 10 * DEG, 1.0) == 0.0  # stops: R0 + F1 t < 0
    b = make_model("bcre", {})
    assert b.exchange_step(2.0, th, 0.01) == pytest.approx(2.0 * math.exp(105.0 * (th - 23.5 * DEG) * 0.01), rel=1e-13)
    assert b.exchange_step(0.0, th, 1.0) == 0.0  # BCRE: a dry bed stays dry
    bo = make_model("boutreux", {})
    assert bo.exchange_step(2.0, th, 0.01) == pytest.approx(2.0 + 314.6 * (th - 23.5 * DEG) * 0.01, rel=1e-13)
    assert bo.exchange_step(2.0, 10 * DEG, 1.0) == 0.0
    tb = make_model("taberlet", {})
    R_inf = 7.0 / 0.056 * (math.tan(th) - 0.435)
    assert float(tb.selected_thickness(th)) == pytest.approx(R_inf)
    G = G_MM_PER_S2 / 34.0 * 0.056 / 7.0 * math.cos(th)
    assert tb.exchange_step(5.0, th, 0.3) == pytest.approx(R_inf + (5.0 - R_inf) * math.exp(-G * 0.3), rel=1e-12)
    assert tb.exchange_step(5.0, th, 1e3) == pytest.approx(R_inf, rel=1e-12)
    assert float(tb.selected_thickness(30 * DEG)) == pytest.approx(17.7, abs=0.1)
    r = make_model("rajchenbach", {})
    gd = 34.0 * math.sqrt(math.sin(th) / math.sin(40 * DEG))
    F1r = G_MM_PER_S2 / gd * (math.sin(th) - 0.435 * math.cos(th))
    F2r = 10e-3 * gd / 3
    k, lam = math.sqrt(F1r / F2r), math.sqrt(F1r * F2r)
    assert r.exchange_step(3.0, th, 0.7) == pytest.approx(k * math.tanh(lam * 0.7 + math.atanh(3.0 / k)), rel=1e-12)
    assert float(r.flux(10.0, th)) == pytest.approx(17.0 * math.sqrt(math.sin(th) / math.sin(40 * DEG)) * 100.0)


@pytest.mark.parametrize("name", sorted(MODELS))
def test_no_erosion_rule(name):
    """Below theta_d a layer thinner than the cutoff does not erode; deposition is always allowed."""
    m = make_model(name, {})
    th = 25.5 * DEG  # between repose (23.5) and theta_d (27.5): eroding for every model
    assert float(m.exchange(th, 1.0)) > 0
    assert m.exchange_step(1.0, th, 0.5) == 1.0
    assert m.exchange_step(0.0, th, 0.5) == 0.0
    assert m.exchange_step(4.0, th, 0.05) > 4.0  # thicker than the cutoff: erodes
    assert m.exchange_step(1.0, 20 * DEG, 0.01) < 1.0  # below repose: deposits
    if name != "bcre":  # BCRE cannot erode from R = 0 by construction
        assert m.exchange_step(1.0, 30 * DEG, 0.05) > 1.0  # above theta_d: erodes
        assert m.exchange_step(0.0, 30 * DEG, 0.05) > 0.0


def test_model_keys_round_trip():
    for name, cls in MODELS.items():
        m = make_model(name, {})
        keys = m.keys
        assert keys["model"] == name
        assert make_model(name, keys) == m
