"""The steady drum forward model against the exact results of the notes: the q integral, the centre
relation, the forward-model and straight-chord tables, the fill fraction, cataracting."""
import math

import numpy as np
import pytest

from closures.models import G_MM_PER_S2, MODELS
from closures.steady_drum import (CataractingError, evaluate_interface, mass_balance_flux, slope_law,
                                  solve_steady_drum)
from closures.exceptions import ClosureError


def make_model(name, table=None):
    """A closure model built directly in Python (the ``[closure]`` TOML path is tested in test_models)."""
    return MODELS[name](**{k: v for k, v in (table or {}).items() if k != "model"})

MU = math.tan(math.radians(23.5))
L = 225.0


def paper(p=14.0, **kw):
    return make_model("bonamy", {"p_per_s": p, "mu": MU, **kw})


@pytest.fixture(scope="module")
def drums():
    m = paper()
    return {rpm: solve_steady_drum(m, rpm) for rpm in (1.0, 2.0, 4.0, 6.0)}


@pytest.mark.parametrize("rpm, theta_c, R_c", [(1, 27.4, 13.7), (2, 31.3, 19.4), (4, 38.9, 27.2), (6, 46.5, 33.0)])
def test_forward_model_table_of_the_notes(drums, rpm, theta_c, R_c):
    d = drums[float(rpm)]
    assert d.theta_centre_deg == pytest.approx(theta_c, abs=0.1)
    assert d.R_centre_mm == pytest.approx(R_c, abs=0.06)


def test_six_rpm_profile(drums):
    d = drums[6.0]
    r = np.hypot(d.X_mm, d.H_mm)
    assert d.X_P_mm > 0 and r[0] == pytest.approx(L, abs=1e-9) and r[-1] == pytest.approx(L, abs=1e-8)
    assert np.all(r[1:-1] < L)
    assert d.theta_deg[0] == pytest.approx(56.0, abs=0.6)  # notes: ~56 deg near P
    assert d.theta_deg[-1] == pytest.approx(-2.0, abs=0.5)  # ... ~-2 deg at Q
    assert np.all(np.diff(d.X_mm) < 0) and np.all(np.diff(d.x_mm) > 0)
    assert d.R_mm[0] == 0.0 and d.R_mm[-1] < 0.05 and np.all(d.q_mm2_per_s >= 0)
    assert d.fill == pytest.approx(0.5, abs=1e-10)
    assert np.all(d.S_mm >= d.H_mm - 1e-9)
    assert (d.w_mm[0] > 0) and (d.w_mm[-1] < 0)


@pytest.mark.parametrize("rpm", [1.0, 6.0])
def test_q_against_the_exact_integral(drums, rpm):
    """Integrating eq. 6 numerically along the solved interface gives the exact
    q = (|Omega|/2)(L^2 - X^2 - H^2) the model used."""
    d = drums[rpm]
    q_num = mass_balance_flux(d.x_mm, d.X_mm, d.H_mm, np.radians(d.theta_deg), rpm)
    assert np.max(np.abs(q_num - d.q_mm2_per_s)) < 1e-6 * np.max(d.q_mm2_per_s)
    assert abs(q_num[-1]) < 1e-6 * np.max(d.q_mm2_per_s)  # q = 0 again at Q


@pytest.mark.parametrize("rpm", [1.0, 2.0, 4.0, 6.0])
def test_centre_relation(drums, rpm):
    """At the centre (w = 0): F1(theta_c) = F2 R_c^2 and R_c^2 = |Omega| (L^2 - r_c^2) / (2 p)."""
    d = drums[rpm]
    m = paper()
    th = math.radians(d.theta_centre_deg)
    omega = rpm * math.pi / 30
    assert d.R_centre_mm ** 2 == pytest.approx(omega * (L ** 2 - d.r_centre_mm ** 2) / (2 * 14.0), rel=1e-5)
    lhs = math.sin(th - math.atan(MU)) * math.sqrt(1 + MU ** 2)
    assert lhs == pytest.approx(10e-3 * 34.0 ** 2 * d.R_centre_mm ** 2 / (3 * G_MM_PER_S2), rel=1e-4)
    assert float(m.F1(th)) == pytest.approx(m.F2_per_mm_s * d.R_centre_mm ** 2, rel=1e-4)


@pytest.mark.parametrize("p, table", [
    (14.0, [27.4, 31.3, 35.3, 39.3, 43.4, 47.7]),
    (17.0, [26.7, 29.9, 33.2, 36.5, 39.8, 43.2]),
])
def test_straight_chord_table(p, table):
    """A straight interface through the axis (r0 = 0): the slope law at its centre gives the notes'
    table, and q, R are the semi-ellipse of the exact integral."""
    m = paper(p)
    for rpm, theta_c in zip(range(1, 7), table):
        assert float(slope_law(m, rpm, 0.0, 0.0)) == pytest.approx(theta_c, abs=0.06)
    s = np.linspace(L, -L, 2001)  # a chord at 35 deg, s uphill positive, from P to Q
    a = math.radians(35.0)
    prof = evaluate_interface(m, 6.0, s * math.cos(a), s * math.sin(a))
    omega = 6 * math.pi / 30
    np.testing.assert_allclose(prof.q_mm2_per_s, 0.5 * omega * (L ** 2 - s ** 2), atol=1e-9)
    np.testing.assert_allclose(prof.R_mm, np.sqrt(omega * (L ** 2 - s ** 2) / (2 * p)), atol=1e-9)
    np.testing.assert_allclose(prof.theta_deg, 35.0, atol=1e-9)
    np.testing.assert_allclose(mass_balance_flux(prof.x_mm, prof.X_mm, prof.H_mm, np.radians(prof.theta_deg), 6.0),
                               prof.q_mm2_per_s, atol=1e-6)
    if p == 14.0:  # notes: R_max ~ 13.8, 23.8, 33.7 mm at 1, 3, 6 rpm
        for rpm, Rmax in ((1, 13.8), (3, 23.8), (6, 33.7)):
            assert L * math.sqrt(rpm * math.pi / 30 / (2 * p)) == pytest.approx(Rmax, abs=0.05)
            prof = evaluate_interface(m, rpm, s * math.cos(a), s * math.sin(a))
            assert prof.R_mm.max() == pytest.approx(Rmax, abs=0.05)


def test_fill_fraction_by_counting_pixels(drums):
    """The filled area (bed and layer) counted on a 0.25 mm raster equals the requested fraction."""
    d = drums[4.0]
    X, Z = np.meshgrid(np.arange(-L, L, 0.25) + 0.125, np.arange(-L, L, 0.25) + 0.125)
    inside = X ** 2 + Z ** 2 < L ** 2
    order = np.argsort(d.X_mm)
    S = np.interp(X, d.X_mm[order], d.S_mm[order])
    # outside the interface's X range the beads fill the drum up to the wall on the lower side only
    below = (Z < S) & (X >= d.X_mm[-1]) & (X <= d.X_mm[0])
    below |= (X < d.X_mm[-1]) & (Z < d.H_mm[-1]) | (X > d.X_mm[0]) & (Z < d.H_mm[0])
    frac = np.count_nonzero(inside & below) / np.count_nonzero(inside)
    assert frac == pytest.approx(0.5, abs=1e-3)


def test_fill_moves_the_interface():
    m = paper()
    low, high = solve_steady_drum(m, 3.0, fill=0.35), solve_steady_drum(m, 3.0, fill=0.65)
    assert low.fill == pytest.approx(0.35, abs=1e-10) and high.fill == pytest.approx(0.65, abs=1e-10)
    assert high.H_centre_mm > low.H_centre_mm + 50


def test_cataracting_is_a_clear_error():
    with pytest.raises(CataractingError, match="cataract"):
        solve_steady_drum(paper(), 20.0)


def test_couplings_agree_for_the_papers_closure():
    m = make_model("bonamy", {"mu": MU})  # p = gamma_dot / 2
    a = solve_steady_drum(m, 3.0, n_points=501)
    b = solve_steady_drum(m, 3.0, n_points=501, coupling="mass")
    np.testing.assert_allclose(a.H_mm, b.H_mm, atol=1e-9)
    c = solve_steady_drum(paper(), 3.0, n_points=501, coupling="mass")  # p = 14: kappa 1 vs 34/28
    assert abs(c.theta_deg[0] - solve_steady_drum(paper(), 3.0, n_points=501).theta_deg[0]) > 0.5


def test_rajchenbach_gives_a_different_R_for_the_same_interface(drums):
    """Scenario (b) decides R from q differently: same interface and q, another R."""
    d = drums[6.0]
    a = evaluate_interface(paper(), 6.0, d.X_mm, d.H_mm)
    b = evaluate_interface(make_model("rajchenbach", {"p_per_s": 14.0, "mu": MU}), 6.0, d.X_mm, d.H_mm)
    np.testing.assert_allclose(a.q_mm2_per_s, b.q_mm2_per_s)
    np.testing.assert_allclose(a.R_mm[1:-1], d.R_mm[1:-1], rtol=1e-5)
    flat = np.abs(a.theta_deg) < 10
    assert np.all(b.R_mm[flat & (a.R_mm > 5)] > 1.3 * a.R_mm[flat & (a.R_mm > 5)])


@pytest.mark.parametrize("name", ["coulomb", "taberlet", "rajchenbach", "boutreux"])
def test_alternative_models_obey_their_centre_relation(name):
    """Gamma(theta_c, R_c) = 0 at the centre, for each model's own exchange law."""
    m = make_model(name, {})
    d = solve_steady_drum(m, 3.0, n_points=801)
    th = math.radians(d.theta_centre_deg)
    assert abs(float(m.exchange(th, d.R_centre_mm))) < 1e-3
    assert d.fill == pytest.approx(0.5, abs=1e-9)
    if name == "coulomb":
        assert d.theta_centre_deg == pytest.approx(math.degrees(math.atan(0.435)), abs=1e-3)
    if name == "boutreux":
        assert d.theta_centre_deg == pytest.approx(23.5, abs=1e-3)
    if name == "taberlet":
        assert d.R_centre_mm == pytest.approx(float(m.selected_thickness(th)), rel=1e-3)


def test_bcre_has_no_steady_drum():
    with pytest.raises(CataractingError, match="bcre"):
        solve_steady_drum(make_model("bcre", {}), 3.0)


@pytest.mark.parametrize("kw, key", [
    ({"omega_rpm": 0.0}, "drum.omega_rpm"), ({"omega_rpm": -1.0}, "drum.omega_rpm"),
    ({"omega_rpm": 1.0, "fill": 1.2}, "drum.fill"), ({"omega_rpm": 1.0, "diameter_mm": -3.0}, "drum.diameter_mm"),
    ({"omega_rpm": 1.0, "n_points": 5}, "drum.n_points"), ({"omega_rpm": 1.0, "coupling": "magic"}, "drum.coupling"),
])
def test_bad_arguments(kw, key):
    with pytest.raises(ClosureError, match=key.replace(".", r"\.")):
        solve_steady_drum(paper(), **kw)
