"""The slice packing: physically possible (no overlaps, below the densest packings), the shape of
fig. 4a, no period commensurate with the profile bins, and overlap removal that keeps heights."""
import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from synthetic.packing import (fraction_profile, free_surface_mm, half_density_height_mm, layer_fractions,
                               overlapping_pairs, ramp_top_mm, reseat, slice_packing, slip_depth,
                               structure_factor)

D, GAP, LENGTH, Z_LO, R = 3.0, 7.0, 150.0, -60.0, 12.0
HEX_2D = math.pi / (2 * math.sqrt(3))  # densest packing of discs
FCC_3D = math.pi / (3 * math.sqrt(2))  # densest packing of spheres, 0.7405


def packing(seed=0, **kw):
    args = dict(length_mm=LENGTH, z_lo_mm=Z_LO, d_mm=D, gap_mm=GAP, rho_layer=0.30, rho_bed=0.47, R_mm=R,
                surface_width_mm=3 * D)
    return slice_packing(np.random.default_rng(seed), **{**args, **kw})


@pytest.fixture(scope="module")
def pack():
    return packing()


def min_distance(c):
    tree = cKDTree(np.column_stack([c[:, 0], c[:, 1], c[:, 2] - c[:, 2].min()]),
                   boxsize=[LENGTH, 1e3, 1e3])
    dist, _ = tree.query(tree.data, k=2)
    return dist[:, 1].min()


def test_packing_is_non_overlapping_and_within_the_cell(pack):
    # truth: geometry; every centre at least d from every other, inside the gap and the box
    assert min_distance(pack) >= D * (1 - 1e-9)
    assert pack[:, 1].min() >= D / 2 - 1e-9 and pack[:, 1].max() <= GAP - D / 2 + 1e-9
    assert 0 <= pack[:, 0].min() and pack[:, 0].max() < LENGTH
    assert len(overlapping_pairs(pack, D, LENGTH)) == 0


def test_no_layer_is_denser_than_a_possible_packing(pack):
    # truth: the densest sphere packing (0.74 in 3-D) and, for the beads against the glass (one
    # sheet of discs seen face on), the densest disc packing (0.907)
    edges = np.arange(Z_LO, 6.0, D)
    rho = layer_fractions(pack[:, 2], edges, np.full(len(edges) - 1, LENGTH * D), GAP, D)
    assert np.nanmax(rho) < FCC_3D
    glass = pack[:, 1] < D / 2 + 1e-6
    discs = np.histogram(pack[glass, 2], edges)[0] * math.pi * D ** 2 / 4 / (LENGTH * D)
    assert discs.max() < HEX_2D


def test_profile_has_the_shape_of_fig_4a():
    # truth: the target profile; the packing is a random thinning of a settled packing, so each
    # layer's fraction is the target within the binomial spread (4 sigma here)
    r = 20.0  # a thick layer: several layers of the flat part
    c = np.concatenate([packing(seed, R_mm=r)[:, 2] for seed in range(3)])
    edges = np.arange(-45.0, 7.6, D / 2)
    area = np.full(len(edges) - 1, 3 * LENGTH * D / 2)
    rho = layer_fractions(c, edges, area, GAP, D)
    mid = 0.5 * (edges[1:] + edges[:-1])
    z_fine = np.linspace(edges[0], edges[-1], 4001)
    target = np.interp(mid, z_fine, fraction_profile(z_fine, rho_layer=0.30, rho_bed=0.47, R_mm=r, d_mm=D,
                                                     surface_width_mm=3 * D))
    per_bead = math.pi * D ** 3 / 6 / (area * GAP)
    sigma = np.sqrt(np.maximum(target, 0.01) / per_bead) * per_bead
    assert np.all(np.abs(rho - target) < 4 * sigma + 0.01), np.c_[mid, rho, target]
    top = ramp_top_mm(D, 3 * D)
    layer = (mid - D / 4 > -r) & (mid + D / 4 < top - 3 * D)
    assert layer.sum() >= 6
    assert 0.27 < rho[layer].mean() < 0.33  # 0.3-0.4 in the flowing layer (fig. 4a)
    assert rho[mid < -r - 3 * D].mean() > rho[layer].mean() + 0.1  # the bed is denser
    # the fraction falls from the layer's value to 0 over ~3 d at the free surface
    assert rho[mid > top + D / 2].max() == 0
    assert rho[(mid > top - 3 * D + D / 2) & (mid < top)].max() < 0.9 * rho[layer].mean()


def test_free_surface_definition_reads_zero_on_the_target():
    # truth: the analysis' definition (z = 0 lies d/2 above the half-density height) applied to
    # the target profile itself, for a sharp top and for diffuse ones
    z = np.linspace(-40, 10, 20001)
    for width in (0.0, 1.5 * D, 3 * D):
        f = fraction_profile(z, rho_layer=0.3, rho_bed=0.47, R_mm=R, d_mm=D, surface_width_mm=width)
        assert abs(half_density_height_mm(z, f, D) + D / 2) < 0.01, width
    # and on a sample of centres drawn from the sharp-topped layer
    rng = np.random.default_rng(3)
    assert abs(free_surface_mm(rng.uniform(-30, -D / 2, 20000), D)) < 0.05


def test_no_period_commensurate_with_the_bins(pack):
    # truth: a row packing has Bragg peaks (S ~ N) at its row spacing; a disordered packing's
    # height structure factor stays of order 1 at the bin width d and at the old rows' 1.1 d
    layer = pack[(pack[:, 2] > -R) & (pack[:, 2] < -D)]
    bed = pack[(pack[:, 2] < -R - 3 * D) & (pack[:, 2] > Z_LO + D)]
    for part in (layer, bed):
        s = structure_factor(part[:, 2], np.array([D, 1.1 * D, 2 * D, math.sqrt(3) / 2 * D]))
        assert s.max() < 6, s
    rows = np.repeat(-D / 2 - 1.1 * D * np.arange(4), 100)
    assert structure_factor(rows, np.array([1.1 * D]))[0] > 100  # the check can fail


def test_reseat_moves_beads_to_free_places_at_their_own_height(pack):
    # truth: the new places are free (>= d from every bead) and the heights are unchanged
    rng = np.random.default_rng(5)
    pos = pack.copy()
    layer = np.flatnonzero((pos[:, 2] > -R + D) & (pos[:, 2] < -2 * D))
    idx = rng.choice(layer, 40, replace=False)
    pos[idx, 0] = pos[idx[::-1], 0]  # scramble them into overlaps
    z_before = pos[:, 2].copy()
    ok = reseat(rng, pos, idx, D, LENGTH, (D / 2, GAP - D / 2))
    assert ok.mean() > 0.4  # free room at one height is scarce at 0.30: in a movie most pairs slip instead
    assert np.array_equal(pos[:, 2], z_before)
    placed = idx[ok]
    others = np.setdiff1d(np.arange(len(pos)), idx[~ok])
    sub = pos[others]
    assert min_distance(sub) >= D * (1 - 1e-9)
    assert np.all((pos[placed, 1] >= D / 2) & (pos[placed, 1] <= GAP - D / 2))


def test_slip_depth_passes_a_bead_behind_its_neighbour():
    # truth: geometry of a 7 mm gap: a bead at the glass and one at the back plate, centres 4 mm
    # apart across the gap, pass each other without touching
    pos = np.array([[10.0, D / 2, -5.0], [10.5, D / 2, -5.2], [30.0, 3.5, -5.0]])
    moved = slip_depth(pos, np.array([1]), D, 100.0, (D / 2, GAP - D / 2))
    assert moved.all()
    assert pos[1, 0] == 10.5 and pos[1, 2] == -5.2  # x and z kept
    assert np.linalg.norm(pos[1] - pos[0]) >= D  # clear of its neighbour: depth >= 1.5 + 2.95 mm
    assert np.isclose(pos[1, 1], 4.5)  # the nearest free depth on the grid of 0.25 mm


def test_packing_is_seeded():
    a, b, c = packing(1), packing(1), packing(2)
    assert np.array_equal(a, b) and not np.array_equal(a[:50], c[:50])
