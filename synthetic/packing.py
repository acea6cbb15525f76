"""Physically possible packings for the slice renderer: a settled, confined random packing thinned
to the volume-fraction profile of the paper's fig. 4a, and the bookkeeping that keeps it free of
overlaps while the flow shears it.

Frame: ``x`` along the flow (periodic, period ``length_mm``), ``depth`` across the gap from the
inner face of the front glass (centres in [d/2, gap - d/2]), ``z`` out of the pile (z = 0 at the
free surface).  All lengths in mm.

What "volume fraction" means here is what the slice analysis measures
(:mod:`pipeline.slice.profiles`, appendix A of the paper): the **3-D volume fraction of bead
centres in the gap**, ``rho = N (pi d^3 / 6) / (A e)`` with N the centres in a strip of area A on the
glass and e the gap.  Through the glass only the centres not hidden behind a nearer bead count,
which gives ``rho_view``; the porthole factor is ``k = rho / rho_view``.  The area fraction a camera
would see, ``N_view (pi d^2 / 4) / A``, is ``rho_view * 3 e / (2 d)``.

The packing (:func:`slice_packing`):

1. a dense confined packing by sequential deposition with rolling
   (:func:`closures.porthole.simulate_packing`, the algorithm of appendix A), packed at ~0.49 in a
   7 mm gap with 3 mm beads, its floor and its rough top cut away;
2. random thinning to the target profile (:func:`fraction_profile`): the bed at ``rho_bed``, the
   flowing layer at ``rho_layer``, and a linear fall to 0 over ``surface_width_mm`` at the free
   surface, placed so that the analysis' definition of z = 0 (d/2 above the height where the
   centre density falls to half its layer mean) reads 0 on the target (:func:`ramp_top_mm`).

The deposition is disordered: no rows, no lattice, no length commensurate with the profile bins.

Under shear the packing overlaps: two beads at different heights move at different speeds.
:func:`overlapping_pairs` finds the pairs closer than the minimum distance and :func:`reseat`
moves one bead of each pair to a free place at the **same height** (a new x and depth): the
number of centres at each height, hence the volume-fraction profile, stays exactly stationary.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from closures.porthole import simulate_packing

__all__ = ["fraction_profile", "ramp_top_mm", "free_surface_mm", "half_density_height_mm", "dense_packing", "thin_to_profile",
           "slice_packing", "overlapping_pairs", "resolve_overlaps", "slip_depth", "reseat", "layer_fractions", "structure_factor"]

BED_INTERFACE_WIDTH_D = 1.0
"""The bed's fraction changes to the layer's over one bead diameter just below z = -R: the sheared
layer is all at the layer's fraction (a denser sheared band would jam: no room to pass)."""


def bead_volume_mm3(d_mm: float) -> float:
    """Volume of one bead (mm^3)."""
    return math.pi * d_mm ** 3 / 6


def half_density_height_mm(z_mm: np.ndarray, density: np.ndarray, d_mm: float, band_mm: float | None = None) -> float:
    """Highest height where a sampled centre density falls to half its mean in the layer.

    The analysis' definition of the free surface (z = 0 lies d/2 above this height): the mean is
    taken over the band ``band_mm`` (3 d by default) ending d/2 below the crossing, found together
    with the crossing by iterating to a fixed point.  ``z_mm`` (k,) ascending, ``density`` (k,) any units.
    """
    band = band_mm or 3 * d_mm
    z, f = np.asarray(z_mm, float), np.asarray(density, float)
    z_half = z[np.flatnonzero(f > 0.2 * f.max())[-1]]
    for _ in range(20):
        previous = z_half
        sel = (z <= z_half - d_mm / 2) & (z >= z_half - band)
        level = 0.5 * f[sel].mean()
        i = np.flatnonzero(f >= level)[-1]
        z_half = z[i] if i + 1 >= len(z) else z[i] + (f[i] - level) / (f[i] - f[i + 1]) * (z[i + 1] - z[i])
        if abs(z_half - previous) < 1e-6 * d_mm:
            break
    return float(z_half)


def free_surface_mm(z_mm: np.ndarray, d_mm: float) -> float:
    """Free surface (mm) of centres at heights ``z_mm`` spread over a constant area at every height:
    d/2 above where their density, in bins of d/16 smoothed over d/4, falls to half its layer mean."""
    from scipy.ndimage import gaussian_filter1d

    step = d_mm / 16
    z = np.asarray(z_mm, float)
    edges = np.arange(z.min() - 4 * d_mm, z.max() + 4 * d_mm + step, step)
    counts = gaussian_filter1d(np.histogram(z, edges)[0].astype(float), 4.0)
    return half_density_height_mm(0.5 * (edges[1:] + edges[:-1]), counts, d_mm) + d_mm / 2


def ramp_top_mm(d_mm: float, width_mm: float) -> float:
    """Height (mm) where the surface ramp of :func:`fraction_profile` reaches 0.

    Chosen so that the free surface of the analysis' definition is z = 0 on the target profile:
    a flat layer falling linearly to 0 over ``width_mm`` has its half-density height
    d/2 below z = 0.
    """
    if width_mm <= 0:
        return -d_mm / 2
    z = np.linspace(-6 * d_mm - width_mm, 0.0, 6001)
    f = np.clip(-z / width_mm, 0.0, 1.0)  # a ramp whose top is at 0
    return -d_mm / 2 - half_density_height_mm(z, f, d_mm)


def fraction_profile(z_mm: np.ndarray, *, rho_layer: float, rho_bed: float, R_mm: float, d_mm: float,
                     surface_width_mm: float) -> np.ndarray:
    """The target volume fraction of bead centres against height (the shape of fig. 4a).

    ``rho_bed`` below the layer, ``rho_layer`` in it (the change spread over the d below z = -R),
    falling linearly to 0 over ``surface_width_mm`` at the free surface.  ``z_mm`` any shape (mm,
    from the free surface); returns the same shape (1).
    """
    z = np.asarray(z_mm, float)
    w_i = BED_INTERFACE_WIDTH_D * d_mm
    s = np.clip((z + R_mm) / w_i + 2.0, 0.0, 1.0)
    rho = rho_bed + (rho_layer - rho_bed) * s
    top = ramp_top_mm(d_mm, surface_width_mm)
    if surface_width_mm > 0:
        return rho * np.clip((top - z) / surface_width_mm, 0.0, 1.0)
    return np.where(z <= top, rho, 0.0)


def dense_packing(rng: np.random.Generator, length_mm: float, gap_mm: float, z_lo_mm: float, z_hi_mm: float,
                  d_mm: float) -> tuple[np.ndarray, float]:
    """A dense confined random packing filling ``z_lo < z < z_hi`` (periodic in x over ``length_mm``).

    Sequential deposition with rolling (:func:`closures.porthole.simulate_packing`); the first 4 d
    above its floor (layered by the floor) and its rough top are cut away.

    Returns
    -------
    centres : (n, 3) float array, columns (x, depth, z) in mm
    rho_dense : float, the packing's volume fraction (1)
    """
    span = z_hi_mm - z_lo_mm
    floor_cut = 4 * d_mm
    pile = simulate_packing(d_mm, gap_mm, length_mm, floor_cut + span + 3 * d_mm,
                            seed=int(rng.integers(2 ** 31 - 1)))
    z = pile[:, 2] - floor_cut + z_lo_mm
    keep = (z >= z_lo_mm) & (z < z_hi_mm)
    centres = np.column_stack([pile[keep, 0], pile[keep, 1], z[keep]])
    rho = keep.sum() * bead_volume_mm3(d_mm) / (length_mm * span * gap_mm)
    return centres, float(rho)


def thin_to_profile(rng: np.random.Generator, z_mm: np.ndarray, rho_dense: float, target) -> np.ndarray:
    """Random removal down to a target profile: keep each bead with probability target(z) / rho_dense.

    ``target`` is a callable rho(z); a target above ``rho_dense`` keeps every bead there.  Returns
    the (n,) boolean mask of the beads kept.
    """
    keep_p = np.clip(np.asarray(target(z_mm), float) / rho_dense, 0.0, 1.0)
    return rng.random(np.size(z_mm)) < keep_p


def slice_packing(rng: np.random.Generator, *, length_mm: float, z_lo_mm: float, d_mm: float, gap_mm: float,
                  rho_layer: float, rho_bed: float, R_mm: float, surface_width_mm: float) -> np.ndarray:
    """The slice's packing: :func:`dense_packing` from ``z_lo_mm`` to above the free surface,
    thinned to :func:`fraction_profile`.

    Returns
    -------
    (n, 3) float array of centres (x, depth, z) in mm, x in [0, length), sorted by z.
    """
    z_hi = ramp_top_mm(d_mm, surface_width_mm) + d_mm
    centres, rho_dense = dense_packing(rng, length_mm, gap_mm, z_lo_mm, z_hi, d_mm)

    def target(z):
        return fraction_profile(z, rho_layer=rho_layer, rho_bed=rho_bed, R_mm=R_mm, d_mm=d_mm,
                                surface_width_mm=surface_width_mm)

    kept = centres[thin_to_profile(rng, centres[:, 2], rho_dense, target)]
    return kept[np.argsort(kept[:, 2], kind="stable")]


def _periodic_frame(pos: np.ndarray, period_x: float, depth_range_mm: tuple[float, float] | None = None):
    """(shift, box) for a kd-tree periodic in x only: the other axes are shifted to start at 0 and
    get a box far larger than the packing (so no pair is close through them)."""
    lo = pos[:, 1:].min(0)
    hi = pos[:, 1:].max(0)
    if depth_range_mm is not None:
        lo[0], hi[0] = min(lo[0], depth_range_mm[0]), max(hi[0], depth_range_mm[1])
    far = 4 * (hi - lo + 1.0) + 1.0
    return np.array([0.0, lo[0], lo[1]]), np.array([period_x, far[0], far[1]])


def _tree_data(pos: np.ndarray, period_x: float, shift: np.ndarray) -> np.ndarray:
    return np.column_stack([np.mod(pos[:, 0], period_x), pos[:, 1] - shift[1], pos[:, 2] - shift[2]])


def overlapping_pairs(pos: np.ndarray, d_min_mm: float, period_x_mm: float) -> np.ndarray:
    """Pairs (m, 2) of beads whose centres are closer than ``d_min_mm`` (x periodic)."""
    if len(pos) < 2:
        return np.empty((0, 2), np.int64)
    shift, box = _periodic_frame(pos, period_x_mm)
    tree = cKDTree(_tree_data(pos, period_x_mm, shift), boxsize=box)
    return tree.query_pairs(d_min_mm * (1 - 1e-9), output_type="ndarray")


def _place_first_free(pos: np.ndarray, idx: np.ndarray, candidates, d_min_mm: float, period_x_mm: float,
                      depth_range_mm: tuple[float, float], rounds: int, best_effort: bool = False) -> np.ndarray:
    """Move each bead ``idx[i]`` to the first of its candidate centres at least ``d_min_mm`` from
    every other bead (including the beads moved before it).  ``candidates(todo)`` gives the (m, T, 3)
    candidates of the beads ``idx[todo]``; ``pos`` is modified in place; returns the mask of the
    beads moved.  With ``best_effort`` a bead left without a free candidate takes, in a last round,
    the candidate farthest from its nearest neighbour (and counts as not moved)."""
    done = np.zeros(idx.size, bool)
    others = np.ones(len(pos), bool)
    others[idx] = False
    if idx.size == 0 or not others.any():
        return done
    shift, box = _periodic_frame(pos, period_x_mm, depth_range_mm)
    tree = cKDTree(_tree_data(pos[others], period_x_mm, shift), boxsize=box)
    for _ in range(rounds):
        todo = np.flatnonzero(~done)
        if todo.size == 0:
            break
        cand = candidates(todo)
        m, tries = cand.shape[:2]
        flat = _tree_data(cand.reshape(-1, 3), period_x_mm, shift)
        dist, _ = tree.query(flat, distance_upper_bound=d_min_mm)
        free = ~np.isfinite(dist.reshape(m, tries))
        rows = np.flatnonzero(free.any(1))
        if rows.size == 0:
            break
        choice = flat.reshape(m, tries, 3)[rows, free[rows].argmax(1)]
        if rows.size > 1:  # beads moved together must also clear each other: of a clashing pair the second waits
            clash = cKDTree(choice, boxsize=box).query_pairs(d_min_mm, output_type="ndarray")
            keep = np.ones(rows.size, bool)
            keep[np.maximum(clash[:, 0], clash[:, 1])] = False
            rows, choice = rows[keep], choice[keep]
        j = idx[todo[rows]]
        pos[j, 0] = choice[:, 0]
        pos[j, 1] = choice[:, 1] + shift[1]
        done[todo[rows]] = True
        tree = cKDTree(np.vstack([tree.data, choice]), boxsize=box)
    todo = np.flatnonzero(~done)
    if best_effort and todo.size:
        cand = candidates(todo)
        m, tries = cand.shape[:2]
        flat = _tree_data(cand.reshape(-1, 3), period_x_mm, shift)
        dist, _ = tree.query(flat)
        choice = flat.reshape(m, tries, 3)[np.arange(m), dist.reshape(m, tries).argmax(1)]
        pos[idx[todo], 0] = choice[:, 0]
        pos[idx[todo], 1] = choice[:, 1] + shift[1]
    return done


def slip_depth(pos: np.ndarray, idx: np.ndarray, d_min_mm: float, period_x_mm: float,
               depth_range_mm: tuple[float, float], steps: int = 17) -> np.ndarray:
    """Move beads ``idx`` across the gap only (x and z unchanged) to the free depth nearest their own.

    How a bead passes a neighbour in a gap two beads wide: it slips in front of it or behind it.
    ``pos`` (n, 3) is modified in place; returns the (len(idx),) mask of the beads moved.
    """
    idx = np.asarray(idx, np.int64)
    grid = np.linspace(*depth_range_mm, steps)

    def candidates(todo):
        b = pos[idx[todo]]
        order = np.argsort(np.abs(grid[None, :] - b[:, 1:2]), axis=1)  # nearest depth first
        cand = np.repeat(b[:, None, :], steps, axis=1)
        cand[..., 1] = grid[order]
        return cand

    return _place_first_free(pos, idx, candidates, d_min_mm, period_x_mm, depth_range_mm, rounds=2)


def reseat(rng: np.random.Generator, pos: np.ndarray, idx: np.ndarray, d_min_mm: float, period_x_mm: float,
           depth_range_mm: tuple[float, float], tries: int = 256, rounds: int = 2,
           best_effort: bool = False) -> np.ndarray:
    """Move beads ``idx`` to free places at their own height: new x and depth, z unchanged.

    Each bead draws ``tries`` random (x, depth) candidates per round and takes the first one at
    least ``d_min_mm`` from every other bead (including those moved before it in the same call).
    ``pos`` (n, 3) is modified in place.  Returns the (len(idx),) boolean mask of the beads that
    found a place; the others keep their position, or with ``best_effort`` take the least crowded
    candidate.
    """
    idx = np.asarray(idx, np.int64)

    def candidates(todo):
        cand = np.empty((todo.size, tries, 3))
        cand[..., 0] = rng.uniform(0, period_x_mm, (todo.size, tries))
        cand[..., 1] = rng.uniform(*depth_range_mm, (todo.size, tries))
        cand[..., 2] = pos[idx[todo], 2][:, None]
        return cand

    return _place_first_free(pos, idx, candidates, d_min_mm, period_x_mm, depth_range_mm, rounds, best_effort)


def _clear_in_projection(tree2: cKDTree, n: int, stale: np.ndarray, own: np.ndarray, flat: np.ndarray,
                         moved_t: np.ndarray, r_mm: float) -> np.ndarray:
    """(len(flat),) True where a candidate centre, seen through the glass, lies at least ``r_mm``
    from every bead's centre (other than its own bead and the stale ones) and every moved one."""
    dist, nb = tree2.query(flat[:, [0, 2]], k=min(8, n), distance_upper_bound=r_mm)
    nb_ok = nb < n
    valid = nb_ok & (nb != own[:, None])
    valid[nb_ok] &= ~stale[nb[nb_ok]]
    clear = ~valid.any(1)
    if len(moved_t):
        moved = cKDTree(moved_t[:, [0, 2]], boxsize=tree2.boxsize)
        clear &= moved.query(flat[:, [0, 2]], k=1)[0] >= r_mm
    return clear


def _first_free(tree: cKDTree, pos_t: np.ndarray, stale: np.ndarray, own: np.ndarray, cand: np.ndarray,
                moved_t: np.ndarray, d_mm: float, box: np.ndarray,
                best_effort: bool = False, tree2: cKDTree | None = None) -> tuple[np.ndarray, np.ndarray]:
    """For candidates ``cand`` (m, T, 3) of beads ``own`` (m,) (tree coordinates), the rows that
    found a free candidate and the chosen centres.  A candidate is blocked by any bead of ``tree``
    other than its own bead and the ``stale`` ones (moved already: their tree entry is old), and by
    the beads at ``moved_t`` (their new places).  Of two choices that clash the second waits.  With
    ``best_effort`` every row takes the candidate farthest from its nearest blocking bead.  With
    ``tree2`` (the beads seen through the glass, (x, z)) a candidate must also lie d/2 clear of every
    bead in projection, so that arriving there it neither hides a bead nor is hidden."""
    m, tries = cand.shape[:2]
    flat = cand.reshape(-1, 3)
    k = min(8, len(pos_t))
    dist, nb = tree.query(flat, k=k, distance_upper_bound=np.inf if best_effort else d_mm)
    nb_ok = nb < len(pos_t)
    valid = nb_ok & (nb != np.repeat(own, tries)[:, None])
    valid[nb_ok] &= ~stale[nb[nb_ok]]
    near = np.where(valid, dist, np.inf).min(1)
    if len(moved_t):  # a tree: the beads moved in one pass grow with the overlaps of a long sheared movie
        near = np.minimum(near, cKDTree(moved_t, boxsize=box).query(flat, k=1)[0])
    if tree2 is not None:
        clear = _clear_in_projection(tree2, len(pos_t), stale, np.repeat(own, tries), flat, moved_t, d_mm / 2)
        near = np.where(clear, near, np.minimum(near, 0.5 * d_mm))
    near = near.reshape(m, tries)
    if best_effort:
        return np.arange(m), cand[np.arange(m), near.argmax(1)]
    free = near >= d_mm
    rows = np.flatnonzero(free.any(1))
    choice = cand[rows, free[rows].argmax(1)]
    if rows.size > 1:
        clash = cKDTree(choice, boxsize=box).query_pairs(d_mm, output_type="ndarray")
        keep = np.ones(rows.size, bool)
        keep[np.maximum(clash[:, 0], clash[:, 1])] = False
        rows, choice = rows[keep], choice[keep]
    return rows, choice


def resolve_overlaps(rng: np.random.Generator, pos: np.ndarray, d_min_mm: float, d_mm: float, period_x_mm: float,
                     depth_range_mm: tuple[float, float], tries: int = 128, steps: int = 17
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resolve every pair of centres closer than ``d_min_mm``, keeping every bead's height.

    Of each pair the higher bead (the packing is looser higher up), else the lower one, first
    slips across the gap to the free depth nearest its own (:func:`slip_depth`: x and z kept);
    where the gap holds no room, it is re-seated at a free place at its height (:func:`reseat`),
    one also d/2 clear of every bead as seen through the glass (arriving, it neither hides a bead
    nor is hidden, so no track is handed from one bead to another); a pair still left has its
    higher bead re-seated at the least crowded of the candidates.  Free means at least ``d_mm``
    from every bead.  One kd-tree serves the whole pass.

    Parameters
    ----------
    pos : (n, 3) centres (x in [0, period), depth, z) in mm, modified in place.

    Returns
    -------
    slipped, reseated, forced : index arrays of the beads moved each way.
    """
    empty = np.empty(0, np.int64)
    if len(pos) < 2:
        return empty, empty, empty
    shift, box = _periodic_frame(pos, period_x_mm, depth_range_mm)
    pos_t = _tree_data(pos, period_x_mm, shift)
    tree = cKDTree(pos_t, boxsize=box)
    pairs = tree.query_pairs(d_min_mm * (1 - 1e-9), output_type="ndarray")
    if len(pairs) == 0:
        return empty, empty, empty
    tree2 = cKDTree(pos_t[:, [0, 2]], boxsize=box[[0, 2]])
    upper = np.where(pos[pairs[:, 0], 2] >= pos[pairs[:, 1], 2], pairs[:, 0], pairs[:, 1])
    lower = pairs[:, 0] + pairs[:, 1] - upper
    stale = np.zeros(len(pos), bool)
    moved_t = np.empty((0, 3))
    out = {"slip": [empty], "reseat": [empty], "force": [empty]}
    lo_d, hi_d = depth_range_mm[0] - shift[1], depth_range_mm[1] - shift[1]
    grid = np.linspace(lo_d, hi_d, steps)
    for how, side in (("slip", upper), ("slip", lower), ("reseat", upper), ("reseat", lower), ("force", upper)):
        open_pair = ~(stale[upper] | stale[lower])
        todo = np.unique(side[open_pair])
        if todo.size == 0:
            continue
        base = pos_t[todo]
        if how == "slip":
            order = np.argsort(np.abs(grid[None, :] - base[:, 1:2]), axis=1)  # nearest depth first
            cand = np.repeat(base[:, None, :], steps, axis=1)
            cand[..., 1] = grid[order]
        else:
            cand = np.empty((todo.size, tries, 3))
            cand[..., 0] = rng.uniform(0, period_x_mm, (todo.size, tries))
            cand[..., 1] = rng.uniform(lo_d, hi_d, (todo.size, tries))
            cand[..., 2] = base[:, 2:3]
        rows, choice = _first_free(tree, pos_t, stale, todo, cand, moved_t, d_mm, box,
                                   best_effort=how == "force", tree2=None if how == "slip" else tree2)
        j = todo[rows]
        stale[j] = True
        moved_t = np.vstack([moved_t, choice])
        pos[j, 0] = choice[:, 0]
        pos[j, 1] = choice[:, 1] + shift[1]
        out[how].append(j)
    return tuple(np.concatenate(out[k]) for k in ("slip", "reseat", "force"))


def layer_fractions(z_mm: np.ndarray, edges_mm: np.ndarray, area_mm2: np.ndarray, gap_mm: float, d_mm: float,
                    n_frames: int = 1) -> np.ndarray:
    """Volume fraction of centres per layer: ``N pi d^3 / 6 / (n_frames area gap)`` (NaN where area is 0).

    ``z_mm`` (n,) centre heights over ``n_frames`` frames; ``edges_mm`` (m + 1,) ascending layer
    edges; ``area_mm2`` (m,) each layer's area on the glass.  Returns (m,).
    """
    counts, _ = np.histogram(z_mm, edges_mm)
    area = np.asarray(area_mm2, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(area > 0, counts * bead_volume_mm3(d_mm) / (n_frames * area * gap_mm), np.nan)


def structure_factor(z_mm: np.ndarray, wavelength_mm: np.ndarray) -> np.ndarray:
    """S(q) = |sum_j exp(i q z_j)|^2 / N of the heights, at q = 2 pi / wavelength.

    About 1 at every q for a disordered packing; of order N at the spacing of rows or a lattice.
    """
    z = np.asarray(z_mm, float)
    q = 2 * np.pi / np.asarray(wavelength_mm, float)
    phase = np.exp(1j * np.outer(q, z))
    return np.abs(phase.sum(1)) ** 2 / max(z.size, 1)
