"""Tests of closures/porthole.py: the packing, the visibility rule and k(rho)."""
from __future__ import annotations

import math

import h5py
import numpy as np
import pytest
from scipy.optimize import nnls
from scipy.spatial import cKDTree

from closures import porthole as ph
from closures.exceptions import ClosureError
from pipeline.errors import InputError
from pipeline.store.porthole_curve import read_curve, write_curve

D, E = 3.0, 7.0  # the paper's beads and gap (mm)


@pytest.fixture(scope="module")
def small_packing():
    """A 45 x 45 mm periodic packing of 3 mm beads in a 7 mm gap, in deposition order."""
    width, height = 45.0, 45.0
    return ph.simulate_packing(D, E, width, height, seed=1), width, height


@pytest.fixture(scope="module")
def paper_curve():
    """k(rho) by removal for d = 3 mm, e = 7 mm with the default packings."""
    return ph.porthole_curve(D, E, seed=0)


def occluder_counts(centres: np.ndarray, d: float, period: float) -> np.ndarray:
    """For each bead, how many beads nearer the glass cover its centre's projection (brute force)."""
    x, y, z = centres.T
    dx = x[:, None] - x[None, :]
    dx -= period * np.round(dx / period)
    covered = (dx ** 2 + (z[:, None] - z[None, :]) ** 2 < (d / 2) ** 2) & (y[None, :] < y[:, None])
    return covered.sum(axis=1)


# ------------------------------------------------------------------------------------------ packing

def test_packing_is_non_overlapping_and_inside_the_cell(small_packing):
    c, width, _ = small_packing
    assert len(c) > 300
    assert c[:, 0].min() >= 0 and c[:, 0].max() < width
    assert c[:, 1].min() >= D / 2 - 1e-12 and c[:, 1].max() <= E - D / 2 + 1e-12
    assert c[:, 2].min() >= D / 2 - 1e-12
    tree = cKDTree(c, boxsize=[width, 1e6, 1e6])  # periodic in x only
    dist, _ = tree.query(c, k=2)
    assert dist[:, 1].min() >= D * (1 - 1e-9)


def test_every_bead_rests_stably_on_earlier_beads_walls_or_floor(small_packing):
    """Frictionless balance: gravity must lie in the cone of the contact normals (NNLS residual 0)."""
    c, width, _ = small_packing
    tree = cKDTree(c, boxsize=[width, 1e6, 1e6])
    n_floor = n_three = 0
    for i, p in enumerate(c):
        if p[2] - D / 2 < 1e-9:
            n_floor += 1
            continue
        normals = []
        for j in tree.query_ball_point(p, D * (1 + 1e-7)):
            if j < i:  # supports were there when bead i came to rest
                v = p - c[j]
                v[0] -= width * round(v[0] / width)
                normals.append(v / np.linalg.norm(v))
        if p[1] - D / 2 < 1e-9:
            normals.append([0.0, 1.0, 0.0])
        if E - D / 2 - p[1] < 1e-9:
            normals.append([0.0, -1.0, 0.0])
        assert len(normals) >= 2, f"bead {i} has {len(normals)} supports"
        _, residual = nnls(np.array(normals).T, np.array([0.0, 0.0, 1.0]))
        assert residual < 1e-6, f"bead {i} is not in equilibrium"
        n_three += len(normals) >= 3
    assert n_floor > 0 and n_three > 0.9 * (len(c) - n_floor)


def test_every_column_is_filled_to_the_height(small_packing):
    c, width, height = small_packing
    nx = int(width // D)
    col = np.minimum((c[:, 0] / (width / nx)).astype(int), nx - 1)
    top = np.full(nx, -np.inf)
    np.maximum.at(top, col, c[:, 2])
    assert top.min() >= height


def test_packing_is_reproducible_from_its_seed():
    a = ph.simulate_packing(D, E, 30.0, 20.0, seed=4)
    b = ph.simulate_packing(D, E, 30.0, 20.0, seed=4)
    c = ph.simulate_packing(D, E, 30.0, 20.0, seed=5)
    np.testing.assert_array_equal(a, b)
    assert len(a) != len(c) or not np.array_equal(a, c)


def test_confined_bulk_fraction_is_the_papers_half():
    """Appendix A: deposition confined to e = 7/3 d gives 'volume fraction 0.5'."""
    c = ph.simulate_packing(D, E, 90.0, 90.0, seed=2)
    rho = ph.packing_fraction(c, D, E, 90.0, 4 * D, 90.0 - 2 * D)
    assert 0.48 <= rho <= 0.51


def test_unconfined_core_matches_visscher_bolsterli():
    """Far from the walls, sequential deposition with rolling packs at 0.582 (Visscher & Bolsterli 1972)."""
    d, gap, width, height = 1.0, 10.0, 24.0, 30.0
    c = ph.simulate_packing(d, gap, width, height, seed=5)
    core = (c[:, 1] > 3 * d) & (c[:, 1] < gap - 3 * d) & (c[:, 2] > 5 * d) & (c[:, 2] < height - 3 * d)
    rho = core.sum() * ph.bead_volume_mm3(d) / (width * (gap - 6 * d) * (height - 8 * d))
    assert abs(rho - 0.582) < 0.012


@pytest.mark.parametrize("kw", [dict(d_mm=0.0, gap_mm=7.0), dict(d_mm=3.0, gap_mm=2.9),
                                dict(d_mm=3.0, gap_mm=7.0, width_mm=20.0), dict(d_mm=3.0, gap_mm=7.0, height_mm=1.0)])
def test_packing_refuses_impossible_cells(kw):
    args = dict(width_mm=60.0, height_mm=30.0) | kw
    with pytest.raises(ClosureError):
        ph.simulate_packing(seed=0, **args)


# ------------------------------------------------------------------------------------------ visible

def test_bead_straight_behind_another_is_hidden():
    c = np.array([[10.0, 1.5, 10.0], [10.0, 5.5, 10.0]])
    np.testing.assert_array_equal(ph.visible(c, D, E), [True, False])
    np.testing.assert_array_equal(ph.visible(c[::-1], D, E), [False, True])


def test_hiding_needs_the_centre_strictly_inside_the_projected_disc():
    r = D / 2
    at_edge = np.array([[10.0, 1.5, 10.0], [10.0 + r, 5.5, 10.0]])  # projected distance exactly r
    just_in = at_edge + np.array([[0, 0, 0], [-1e-9, 0, 0]])
    np.testing.assert_array_equal(ph.visible(at_edge, D, E), [True, True])
    np.testing.assert_array_equal(ph.visible(just_in, D, E), [True, False])


def test_a_hidden_bead_still_hides_the_bead_behind_it():
    gap = 20.0
    c = np.array([[0.0, 1.5, 0.0], [1.2, 4.6, 0.0], [2.4, 7.7, 0.0], [2.4, 12.0, 4.0]])
    # bead 2 is 1.2 from bead 1 (< 1.5) and 2.4 from bead 0; bead 3 is clear of all in projection
    np.testing.assert_array_equal(ph.visible(c, D, gap), [True, False, False, True])


def test_hiding_needs_a_strictly_nearer_bead():
    """The rule alone (these two would overlap in space): equal depth never hides."""
    c = np.array([[0.0, 3.5, 0.0], [1.0, 3.5, 0.0]])
    np.testing.assert_array_equal(ph.visible(c, D, E), [True, True])
    c[1, 1] += 1e-12
    np.testing.assert_array_equal(ph.visible(c, D, E), [True, False])


def test_visibility_wraps_across_a_periodic_cell():
    c = np.array([[0.2, 1.5, 5.0], [29.8, 5.5, 5.0]])
    np.testing.assert_array_equal(ph.visible(c, D, E), [True, True])
    np.testing.assert_array_equal(ph.visible(c, D, E, period_x_mm=30.0), [True, False])


def test_visible_refuses_centres_outside_the_gap():
    with pytest.raises(ClosureError):
        ph.visible(np.array([[0.0, 1.0, 0.0]]), D, E)
    with pytest.raises(ClosureError):
        ph.visible(np.zeros((3, 2)), D, E)


# ------------------------------------------------------------------------------------ lower fractions

def test_contraction_keeps_centres_and_wall_contacts():
    c = np.array([[1.0, 1.5, 2.0], [5.0, 5.5, 2.0], [9.0, 3.0, 2.0]])
    out, d2, e2 = ph.contract_packing(c, D, E, 0.5)
    assert d2 == pytest.approx(1.5) and e2 == pytest.approx(5.5)
    np.testing.assert_allclose(out[:, [0, 2]], c[:, [0, 2]])
    np.testing.assert_allclose(out[:, 1], [d2 / 2, e2 - d2 / 2, 3.0 - 0.75])


def test_contraction_curve_hits_its_target_fractions_exactly():
    targets = (0.1, 0.3)
    cv = ph.porthole_curve(D, E, targets, seed=3, method="contraction", width_mm=45.0, height_mm=45.0,
                           n_packings=1, n_boot=50)
    np.testing.assert_allclose(cv.rho_real[:2], targets, rtol=1e-9)
    assert cv.rho_real[-1] == pytest.approx(cv.rho_dense)


def test_removal_matches_the_occluder_oracle():
    """Keeping each bead with probability f, a bead with m occluders in the dense packing stays visible
    iff all m are removed, probability (1 - f)^m: so k = 1 / <(1 - f)^m> over the window's beads."""
    width, height, seed = 60.0, 60.0, 11
    targets = (0.15, 0.3, 0.45)
    cv = ph.porthole_curve(D, E, targets, seed=seed, width_mm=width, height_mm=height, n_packings=2)
    z_lo, z_hi = 4 * D, height - 2 * D
    m = []
    for i in range(2):
        c = ph.simulate_packing(D, E, width, height, seed + i)
        inwin = (c[:, 2] >= z_lo) & (c[:, 2] < z_hi)
        m.append(occluder_counts(c, D, width)[inwin])
    m = np.concatenate(m)
    assert cv.k[-1] == pytest.approx(len(m) / np.count_nonzero(m == 0), rel=1e-12)  # dense: exact
    for i, target in enumerate(targets):
        keep = target / cv.rho_dense
        k_oracle = 1.0 / np.mean((1 - keep) ** m)
        assert abs(cv.k[i] - k_oracle) <= max(2 * cv.k_ci95[i], 0.01), (target, cv.k[i], k_oracle)


@pytest.mark.parametrize("method,tol", [("removal", 0.01), ("contraction", 0.05)])
def test_k_tends_to_one_in_dilute_packings(method, tol):
    cv = ph.porthole_curve(D, E, (0.01, 0.05, 0.2), seed=0, method=method, width_mm=60.0, height_mm=60.0,
                           n_packings=2, n_boot=100)
    assert abs(cv.k[0] - 1) < tol
    assert np.all(np.diff(cv.k) > 0)  # more beads, more to hide behind


# ------------------------------------------------------------------------------------------ k(rho)

def test_k_at_the_densest_packing_is_within_ten_percent_of_the_papers(paper_curve):
    """The paper quotes 1.61 over its fractions; the faithful simulation reaches rho ~ 0.494 and gives
    k = 1.51 +/- 0.01 there (6 % lower: see docs/porthole.md)."""
    cv = paper_curve
    assert 0.485 <= cv.rho_dense <= 0.505
    k, ci = ph.fit_k(cv, cv.rho_real.max(), 0.57)
    assert abs(k / ph.PAPER_K - 1) < 0.10
    assert abs(k - 1.51) < 0.02 and 0 < ci < 0.03
    assert np.all(np.diff(cv.k) > 0) and np.all(np.diff(cv.rho_view) > 0)
    assert cv.rho_real[0] == pytest.approx(0.10, abs=0.01)


def synthetic_curve(k_values, ci=0.01) -> ph.PortholeCurve:
    rho_view = np.array([0.1, 0.2, 0.3, 0.35])
    k = np.asarray(k_values, float)
    return ph.PortholeCurve(rho_real=k * rho_view, rho_view=rho_view, k=k, k_ci95=np.full(4, ci),
                            method="removal", d_mm=D, gap_mm=E)


def test_fit_k_recovers_an_exact_line():
    k, ci = ph.fit_k(synthetic_curve([1.6] * 4, ci=0.02), 0.0, 1.0)
    assert k == pytest.approx(1.6, rel=1e-12) and ci == pytest.approx(0.02, rel=1e-12)


def test_fit_k_is_the_least_squares_slope_and_widens_with_scatter():
    cv = synthetic_curve([1.1, 1.2, 1.4, 1.5])
    k, ci = ph.fit_k(cv, 0.0, 1.0)
    assert k == pytest.approx(np.sum(cv.rho_real * cv.rho_view) / np.sum(cv.rho_view ** 2), rel=1e-12)
    assert ci > 0.05
    k2, _ = ph.fit_k(cv, 0.4, 0.6)  # the two densest points only
    assert 1.4 < k2 < 1.5


def test_fit_k_refuses_a_range_without_points():
    with pytest.raises(ClosureError, match="0.8"):
        ph.fit_k(synthetic_curve([1.6] * 4), 0.8, 0.9)


def test_k_of_rho_view_interpolates_through_one_at_zero():
    cv = synthetic_curve([1.1, 1.2, 1.4, 1.5])
    np.testing.assert_allclose(ph.k_of_rho_view(cv.rho_view, cv), cv.k)
    assert ph.k_of_rho_view(0.0, cv) == 1.0
    assert ph.k_of_rho_view(0.05, cv) == pytest.approx(1.05)
    assert ph.k_of_rho_view(0.25, cv) == pytest.approx(1.3)
    assert ph.k_of_rho_view(0.9, cv) == pytest.approx(1.5)  # held at the densest point
    out = ph.k_of_rho_view(np.array([np.nan, 0.1]), cv)
    assert np.isnan(out[0]) and out[1] == pytest.approx(1.1)
    with pytest.raises(ClosureError):
        ph.k_of_rho_view(-0.1, cv)


def test_k_of_rho_view_corrects_a_measured_fraction(paper_curve):
    """Applied to rho_view measured in the simulation, k(rho_view) gives back rho_real."""
    cv = paper_curve
    mid = cv.rho_view[len(cv.k) // 2]
    assert ph.k_of_rho_view(mid, cv) * mid == pytest.approx(cv.rho_real[len(cv.k) // 2], rel=1e-12)


def test_curve_survives_an_hdf5_round_trip(tmp_path, paper_curve):
    path = tmp_path / "k.h5"
    with h5py.File(path, "w") as f:
        k, ci = write_curve(f.create_group("porthole"), paper_curve, (0.45, 0.57))
    back = read_curve(path)
    for name in ("rho_real", "rho_view", "k", "k_ci95"):
        np.testing.assert_array_equal(getattr(back, name), getattr(paper_curve, name))
    assert (back.method, back.d_mm, back.gap_mm) == ("removal", D, E)
    with h5py.File(path) as f:
        assert f["porthole"].attrs["k"] == k and f["porthole"].attrs["k_ci95"] == ci
        assert all(f["porthole"][n].attrs["units"] == "1" for n in ("rho_real", "rho_view", "k", "k_ci95"))
    with pytest.raises(InputError):
        read_curve(tmp_path / "missing.h5")
    assert math.isfinite(k)
