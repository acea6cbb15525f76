"""Link bead centres into tracks over disjoint windows of ten frames (appendix B of the paper).

The paper's rule: follow each bead over successive frames; a bead is lost as soon as its next
position is ambiguous; keep tracks of at least five frames; the velocity of a track is the
least-squares slope of its positions.  At 6 rpm the surface moves ~5 px per frame while neighbours
can be ~7 px apart, so nearest-neighbour linking is not enough: each bead's next position is
predicted from its velocity.

* Start: a bead a in frame k with no track is linked to a candidate b in frame k+1 (within
  ``search_px``, the paper's largest displacement d/2 per frame, and not taken by a continuing
  track) only if exactly one candidate's extrapolation 2b - a finds a bead in frame k+2 within
  ``tolerance_px``.
* Continue: a track predicts ``last + last displacement`` and takes the single bead within
  ``tolerance_px`` of the prediction; none, several, or a bead claimed by two tracks ends it.
* Two starts claiming the same bead b are both refused (ambiguous).
* Fast flows (beads moving more than about half their spacing per frame) search a start around
  a + D(a) instead of a, D a coarse displacement field of the window (:func:`displacement_field`,
  an FFT cross-correlation of the frames' bead maps, or :func:`field_from_tracks` of the window
  before); the rest of the rule is unchanged (``LinkSettings.predict``, :class:`Linker`).
* Every refused decision is counted: ``n_ambiguous`` of ``n_decisions`` (a bead with at least
  one candidate), reported as ``ambiguous_fraction``.

:func:`link_window` runs the rule in one numba kernel (:mod:`pipeline.slice.link_kernels`): each frame's
beads are sorted into a grid of cells ``max(search_px, tolerance_px)`` wide, so every query scans at
most 3 x 3 cells; the cost is linear in the number of beads (~0.05 ms per frame of 400 beads).
:func:`link_window_kdtree` is the same rule vectorised over the beads of a frame with k-d trees (the
reference the tests compare against; it considers at most the 8 nearest start candidates).  Neither
can raise on dense frames: ambiguity just ends a track.  The kernel also never fails on degenerate
input: a point without a finite position is never linked, radii beyond the window's extent are
clipped to it, the grid never has more than ~16 cells per bead, and more than 64 start candidates
count as ambiguous.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np


if TYPE_CHECKING:  # scipy is imported by the k-d tree reference only: the numba linker needs none
    from scipy.spatial import cKDTree


PREDICT_MODES = ("auto", "off", "previous", "field")


@dataclass(frozen=True)
class LinkSettings:
    """The linker's settings.

    ``predict`` chooses where a bead's *first* step is looked for (continuing tracks always
    predict from their last displacement):

    * ``"off"`` / ``"previous"``: around the bead's own position, within ``search_px`` (the
      paper's linker; right while beads move less than about half their spacing per frame);
    * ``"field"``: around the bead's position plus the coarse displacement field of the window
      (:func:`displacement_field`: FFT cross-correlation of the frames' bead maps on tiles of
      ``field_tile_px``), within ``search_px``, which is then the field's uncertainty, not the
      largest displacement: fast flows (several px per frame, more than half a spacing);
    * ``"auto"``: the first window is linked without prediction; if that links well
      (:func:`links_well`: half the beads tracked, at most 10 % of the decisions ambiguous) the
      mode is ``"previous"``, else the window is linked again with the field and the mode is the
      one that linked more bead positions; decided once per :class:`Linker`, so a slow flow
      costs nothing more.
    """

    window: int = 10
    min_length: int = 5
    search_px: float = 6.6
    tolerance_px: float = 2.2
    predict: str = "previous"
    field_tile_px: int = 64


@dataclass(frozen=True)
class WindowTracks:
    """The tracks of one window.

    ``members`` is (n_tracks, window) int: the feature index of each track in each frame of the
    window, -1 where the track is absent (tracks are contiguous).  ``summary`` holds per-track
    least-squares fits: (n_tracks,) arrays ``x_px``, ``y_px`` (mean position), ``vx_px``, ``vy_px``
    (px per frame), ``length`` (frames), ``t_frame`` (mean frame index, absolute).
    ``n_ambiguous`` of ``n_decisions`` link decisions (a bead with at least one candidate) were
    refused as ambiguous.
    """

    members: np.ndarray
    summary: dict[str, np.ndarray]
    n_ambiguous: int = 0
    n_decisions: int = 0

    @property
    def ambiguous_fraction(self) -> float:
        """The fraction of link decisions refused as ambiguous (nan with no decision)."""
        return self.n_ambiguous / self.n_decisions if self.n_decisions else float("nan")


def _unique_claims(targets: np.ndarray) -> np.ndarray:
    """True where a target index (>= 0) is claimed exactly once."""
    ok = targets >= 0
    if not ok.any():
        return ok
    counts = np.bincount(targets[ok], minlength=targets.max() + 1)
    out = np.zeros(targets.size, bool)
    out[ok] = counts[targets[ok]] == 1
    return out


def _single_within(tree: cKDTree, points: np.ndarray, radius: float) -> np.ndarray:
    """Index of the only tree point within ``radius`` of each query point, else -1."""
    if len(points) == 0 or tree.n == 0:
        return np.full(len(points), -1)
    d, i = tree.query(points, k=2, distance_upper_bound=radius)
    one = np.isfinite(d[:, 0]) & ~np.isfinite(d[:, 1])
    return np.where(one, i[:, 0], -1)


def start_links(a: np.ndarray, b: np.ndarray, c_tree: cKDTree, b_free: np.ndarray,
                search_px: float, tolerance_px: float, k: int = 8, step: np.ndarray | None = None) -> np.ndarray:
    """For beads ``a`` (m, 2) of frame k, the unambiguous partner in frame k+1, else -1.

    Parameters
    ----------
    a : (m, 2) positions in frame k
    b : (nb, 2) positions in frame k+1
    c_tree : k-d tree of frame k+2
    b_free : (nb,) bool, beads of frame k+1 not yet taken by a continuing track
    step : (m, 2) predicted first displacement of each bead (the search's centre is a + step); None: 0
    """
    from scipy.spatial import cKDTree

    out = np.full(len(a), -1)
    if len(a) == 0 or len(b) == 0:
        return out
    b_tree = cKDTree(b)
    k = min(k, len(b))
    d, i = b_tree.query(a if step is None else a + step, k=k, distance_upper_bound=search_px)
    d, i = d.reshape(len(a), k), i.reshape(len(a), k)
    valid = np.isfinite(d)
    i_safe = np.where(valid, i, 0)
    valid &= b_free[i_safe]
    pred = 2 * b[i_safe] - a[:, None, :]
    dc, _ = c_tree.query(pred.reshape(-1, 2), k=1, distance_upper_bound=tolerance_px) if c_tree.n else (np.full(pred.size // 2, np.inf), None)
    hit = valid & np.isfinite(np.asarray(dc).reshape(len(a), k))
    one = hit.sum(1) == 1
    out[one] = i_safe[one, np.argmax(hit[one], 1)]
    return out


def link_window_kdtree(points: list[np.ndarray], settings: LinkSettings, first_frame: int = 0,
                       first_step: np.ndarray | None = None) -> WindowTracks:
    """Link the beads of one window of frames into tracks (the k-d tree reference of :func:`link_window`).

    Parameters
    ----------
    points : list of (n_k, 2) arrays, the (x, y) centres in each frame of the window
    settings : LinkSettings
    first_frame : absolute index of the window's first frame
    first_step : (sum n_k, 2) predicted first displacements, frames concatenated (as :func:`link_window`)

    Returns
    -------
    WindowTracks with the tracks of at least ``settings.min_length`` frames.
    """
    from scipy.spatial import cKDTree

    w = len(points)
    trees = [cKDTree(p) if len(p) else cKDTree(np.zeros((0, 2))) for p in points]
    offsets = np.concatenate([[0], np.cumsum([len(p) for p in points])])
    members = np.zeros((0, w), np.int64)
    vel = np.zeros((0, 2))
    alive = np.zeros(0, bool)
    for k in range(w - 1):
        pk, pn = points[k], points[k + 1]
        taken = np.zeros(len(pn), bool)
        # continue live tracks from their predicted positions
        live = np.flatnonzero(alive & (members[:, k] >= 0))
        if live.size:
            last = pk[members[live, k]]
            target = _single_within(trees[k + 1], last + vel[live], settings.tolerance_px)
            ok = _unique_claims(target)
            alive[live[~ok]] = False
            good = live[ok]
            members[good, k + 1] = target[ok]
            vel[good] = pn[target[ok]] - pk[members[good, k]]
            taken[target[ok]] = True
        # start new tracks from beads of frame k that no track holds
        if k + 2 < w and w - k >= settings.min_length:
            held = np.zeros(len(pk), bool)
            held[members[:, k][members[:, k] >= 0]] = True  # a bead lost to ambiguity stays lost
            free_a = np.flatnonzero(~held)
            step = None if first_step is None else np.asarray(first_step)[offsets[k]:offsets[k + 1]][free_a]
            partner = start_links(pk[free_a], pn, trees[k + 2], ~taken, settings.search_px, settings.tolerance_px,
                                  step=step)
            ok = _unique_claims(partner)
            new_a, new_b = free_a[ok], partner[ok]
            if new_a.size:
                rows = np.full((new_a.size, w), -1, np.int64)
                rows[:, k] = new_a
                rows[:, k + 1] = new_b
                members = np.vstack([members, rows])
                vel = np.vstack([vel, pn[new_b] - pk[new_a]])
                alive = np.concatenate([alive, np.ones(new_a.size, bool)])
    length = (members >= 0).sum(1)
    members = members[length >= settings.min_length]
    return WindowTracks(members, summarise(members, points, first_frame))


# ------------------------------------------------------------------------------------ numba kernel


def kernels():
    """The numba kernels (:mod:`pipeline.slice.link_kernels`), imported on first use: numba is loaded
    only by what links tracks.  Their cache files are verified first (:func:`pipeline.kernel_cache.verify`)."""
    from pipeline import kernel_cache
    from pipeline.slice import link_kernels

    return kernel_cache.verify(link_kernels)


def _columns(points: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Concatenated x, y (float64) and the (w + 1,) offsets of each frame's points."""
    sizes = [len(p) for p in points]
    off = np.zeros(len(points) + 1, np.int64)
    off[1:] = np.cumsum(sizes)
    pts = (np.concatenate([np.asarray(p, np.float64).reshape(-1, 2) for p in points]) if points
           else np.zeros((0, 2)))
    return np.ascontiguousarray(pts[:, 0]), np.ascontiguousarray(pts[:, 1]), off


def link_window(points: list[np.ndarray], settings: LinkSettings, first_frame: int = 0,
                first_step: np.ndarray | None = None, frame_times: np.ndarray | None = None) -> WindowTracks:
    """Link the beads of one window of frames into tracks (the rule of the module docstring).

    Parameters
    ----------
    points : list of (n_k, 2) arrays, the (x, y) centres (px) in each frame of the window
    settings : LinkSettings (``predict`` is applied by :class:`Linker`, not here)
    first_frame : absolute index of the window's first frame
    first_step : (sum n_k, 2) predicted first displacement (px per frame) of every bead, frames
        concatenated; None: zero (start searches around the bead itself)
    frame_times : (w,) time of each frame in mean frame intervals (absolute, like ``first_frame``:
        frame times / mean interval) for uneven intervals; None: the frame indices.  Velocities
        are then px per mean frame interval and ``t_frame`` is on that axis.

    Returns
    -------
    WindowTracks with the tracks of at least ``settings.min_length`` frames.
    """
    px, py, off = _columns(points)
    if first_step is None:
        fdx = fdy = np.zeros(px.size)
    else:
        step = np.asarray(first_step, np.float64).reshape(px.size, 2)
        fdx, fdy = np.ascontiguousarray(step[:, 0]), np.ascontiguousarray(step[:, 1])
    members, counts = kernels().link(px, py, off, float(settings.search_px), float(settings.tolerance_px),
                                     int(settings.min_length), fdx, fdy)
    return WindowTracks(members, _summary(px, py, off, members, first_frame, frame_times), int(counts[0]),
                        int(counts[1]))


# ------------------------------------------------------------------------------ displacement field


@dataclass(frozen=True)
class DisplacementField:
    """A coarse displacement field on a grid of tile centres.

    ``x_px`` (nx,), ``y_px`` (ny,) are the tile centres; ``dx_px``, ``dy_px`` (ny, nx) the
    displacement per frame (px) there; ``valid`` (ny, nx) where the correlation peak was clear
    (the others are filled from their valid neighbours).
    """

    x_px: np.ndarray
    y_px: np.ndarray
    dx_px: np.ndarray
    dy_px: np.ndarray
    valid: np.ndarray

    def at(self, x_px: np.ndarray, y_px: np.ndarray) -> np.ndarray:
        """(n, 2) displacement at points, bilinear between tile centres (constant beyond them)."""
        from scipy.ndimage import map_coordinates

        def coord(v, grid):
            if len(grid) == 1:
                return np.zeros(len(v))
            return np.interp(v, grid, np.arange(len(grid), dtype=np.float64))

        c = np.stack([coord(np.asarray(y_px, float), self.y_px), coord(np.asarray(x_px, float), self.x_px)])
        return np.stack([map_coordinates(self.dx_px, c, order=1, mode="nearest"),
                         map_coordinates(self.dy_px, c, order=1, mode="nearest")], 1)


def bead_map(points: np.ndarray, origin: tuple[float, float], shape: tuple[int, int],
             sigma_px: float = 1.0) -> np.ndarray:
    """(rows, cols) float32 image of bead centres (x, y), each a Gaussian of ``sigma_px``; pixel
    (0, 0) is at ``origin`` (x0, y0)."""
    import cv2

    img = np.zeros(shape, np.float32)
    c = np.rint(points[:, 0] - origin[0]).astype(np.int64)
    r = np.rint(points[:, 1] - origin[1]).astype(np.int64)
    ok = (c >= 0) & (r >= 0) & (c < shape[1]) & (r < shape[0])
    np.add.at(img, (r[ok], c[ok]), 1.0)
    return cv2.GaussianBlur(img, (0, 0), sigma_px)


def _tile_starts(size: int, tile: int) -> np.ndarray:
    """Starts of tiles of ``tile`` px overlapping by half, covering [0, size)."""
    if size <= tile:
        return np.zeros(1, np.int64)
    n = int(np.ceil((size - tile) / (tile / 2))) + 1
    return np.round(np.linspace(0, size - tile, n)).astype(np.int64)


MAX_FIELD_PIXELS = 2 ** 26
"""The largest area (px^2) a window's beads may span for :func:`displacement_field` to map them
(64 Mpx: any camera frame); beyond it the field is zero."""


def displacement_field(points: list[np.ndarray], tile_px: int = 64, pairs: int = 2,
                       min_beads: int = 4) -> DisplacementField:
    """The coarse displacement per frame of a window's beads, independent of any linking.

    The bead centres of frames k and k+1 are drawn as Gaussian spots (:func:`bead_map`); on
    tiles of ``tile_px`` (overlapping by half) the FFT cross-correlation of the two maps, summed
    over the first ``pairs`` pairs of frames (a steady flow over a window), peaks at the tiles'
    displacement (sub-pixel by a parabola through the peak).  A tile is valid when it holds at
    least ``min_beads`` beads and its peak is at least 1.3 x the highest value outside the
    peak's 3 x 3 neighbourhood; invalid tiles take the median of the valid ones around them
    (all valid tiles if none near).  Displacements up to ``tile_px / 2`` are measured.  Beads
    spread over more than :data:`MAX_FIELD_PIXELS` give a zero field.

    Parameters
    ----------
    points : list of (n_k, 2) arrays of centres (x, y) px, the frames of a window (at least 2)
    tile_px : tile size (px, even)
    pairs : frame pairs whose correlations are summed
    min_beads : fewest beads in a tile for it to be valid

    Returns
    -------
    DisplacementField (zero everywhere when no tile is valid)
    """
    tile = max(8, int(tile_px) // 2 * 2)
    allp = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in points]) if points else np.zeros((0, 2))
    allp = allp[np.isfinite(allp).all(1)]
    if len(points) < 2 or len(allp) == 0:
        z = np.zeros((1, 1))
        return DisplacementField(np.zeros(1), np.zeros(1), z, z.copy(), np.zeros((1, 1), bool))
    x0, y0 = np.floor(allp.min(0)) - 2
    span = allp.max(0) - allp.min(0)
    if span[0] * span[1] > MAX_FIELD_PIXELS:  # not a camera frame: no field (start searches around the bead)
        z = np.zeros((1, 1))
        return DisplacementField(np.zeros(1), np.zeros(1), z, z.copy(), np.zeros((1, 1), bool))
    cols = max(int(np.ceil(allp[:, 0].max() - x0)) + 3, tile)
    rows = max(int(np.ceil(allp[:, 1].max() - y0)) + 3, tile)
    sx, sy = _tile_starts(cols, tile), _tile_starts(rows, tile)
    from scipy import fft

    def tiles_fft(k):
        img = bead_map(np.asarray(points[k], float).reshape(-1, 2), (x0, y0), (rows, cols))
        t = np.stack([np.stack([img[r:r + tile, c:c + tile] for c in sx]) for r in sy])
        return fft.rfft2(t - t.mean((2, 3), keepdims=True))

    n_pairs = min(pairs, len(points) - 1)
    spectra = [tiles_fft(k) for k in range(n_pairs + 1)]
    cross = sum(np.conj(spectra[k]) * spectra[k + 1] for k in range(n_pairs))  # the sum of the pairs' correlations
    corr = fft.irfft2(cross, s=(tile, tile))
    # beads of the first frame per tile, from the integral image of their pixels
    p0 = np.asarray(points[0], float).reshape(-1, 2)
    p0 = p0[np.isfinite(p0).all(1)]
    hist = np.zeros((rows + 1, cols + 1))
    np.add.at(hist, (np.clip(np.rint(p0[:, 1] - y0).astype(np.int64), 0, rows - 1) + 1,
                     np.clip(np.rint(p0[:, 0] - x0).astype(np.int64), 0, cols - 1) + 1), 1.0)
    integral = hist.cumsum(0).cumsum(1)
    r0, c0 = sy[:, None], sx[None, :]
    count = integral[r0 + tile, c0 + tile] - integral[r0, c0 + tile] - integral[r0 + tile, c0] + integral[r0, c0]
    corr = np.fft.fftshift(corr, axes=(2, 3))
    flat = corr.reshape(len(sy), len(sx), -1)
    peak = flat.argmax(-1)
    pr, pc = np.unravel_index(peak, (tile, tile))
    dx = np.zeros((len(sy), len(sx)))
    dy = np.zeros((len(sy), len(sx)))
    valid = np.zeros((len(sy), len(sx)), bool)
    for i in range(len(sy)):
        for j in range(len(sx)):
            cm = corr[i, j]
            r, c = int(pr[i, j]), int(pc[i, j])
            top = cm[r, c]
            rest = cm.copy()
            rest[max(r - 1, 0):r + 2, max(c - 1, 0):c + 2] = -np.inf
            second = rest.max()
            ok = count[i, j] >= min_beads and top > 0 and 0 < r < tile - 1 and 0 < c < tile - 1
            valid[i, j] = ok and top >= 1.3 * max(second, 0.0)
            dx[i, j] = c - tile // 2 + (_parabola(cm[r, c - 1], top, cm[r, c + 1]) if ok else 0.0)
            dy[i, j] = r - tile // 2 + (_parabola(cm[r - 1, c], top, cm[r + 1, c]) if ok else 0.0)
    dx, dy = _fill_invalid(dx, valid), _fill_invalid(dy, valid)
    return DisplacementField(x0 + sx + (tile - 1) / 2, y0 + sy + (tile - 1) / 2, dx, dy, valid)


def _parabola(left: float, mid: float, right: float) -> float:
    """Sub-pixel offset of a peak from three samples (0 where they are flat)."""
    den = left - 2 * mid + right
    return float(np.clip(0.5 * (left - right) / den, -0.5, 0.5)) if den < 0 else 0.0


def _fill_invalid(v: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``v`` with invalid cells set to the median of their valid 8-neighbours, else of all valid cells."""
    if valid.all():
        return v
    if not valid.any():
        return np.zeros_like(v)
    out = v.copy()
    glob = float(np.median(v[valid]))
    for i, j in zip(*np.nonzero(~valid)):
        sl = (slice(max(i - 1, 0), i + 2), slice(max(j - 1, 0), j + 2))
        near = v[sl][valid[sl]]
        out[i, j] = float(np.median(near)) if near.size else glob
    return out


def field_from_tracks(summary: dict[str, np.ndarray], points: np.ndarray, tile_px: int = 64,
                      min_tracks: int = 3, min_covered: float = 0.75) -> DisplacementField | None:
    """The displacement field from the tracks of the window before (per-tile median of their
    least-squares velocities on tiles of ``tile_px``), where they cover the beads ``points`` (n, 2)
    of this one: None unless at least ``min_covered`` of the tiles holding beads hold
    ``min_tracks`` tracks (then :func:`displacement_field` measures it afresh).  Costs a few
    per-tile medians instead of the FFTs."""
    x, y = summary["x_px"], summary["y_px"]
    ok = np.isfinite(summary["vx_px"]) & np.isfinite(summary["vy_px"])
    if ok.sum() < min_tracks or len(points) == 0:
        return None
    x0, y0 = np.floor(min(x[ok].min(), points[:, 0].min())), np.floor(min(y[ok].min(), points[:, 1].min()))
    nx = int((max(x[ok].max(), points[:, 0].max()) - x0) // tile_px) + 1
    ny = int((max(y[ok].max(), points[:, 1].max()) - y0) // tile_px) + 1
    cell = ((y[ok] - y0) // tile_px).astype(np.int64) * nx + ((x[ok] - x0) // tile_px).astype(np.int64)
    beads = np.bincount(((points[:, 1] - y0) // tile_px).astype(np.int64) * nx
                        + ((points[:, 0] - x0) // tile_px).astype(np.int64), minlength=nx * ny)
    n = np.bincount(cell, minlength=nx * ny)
    occupied = beads > 0
    if (n[occupied] >= min_tracks).mean() < min_covered:
        return None
    order = np.argsort(cell, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(n)])
    vx, vy = summary["vx_px"][ok][order], summary["vy_px"][ok][order]
    dx, dy = np.zeros(nx * ny), np.zeros(nx * ny)
    valid = n >= min_tracks
    for c in np.flatnonzero(valid):
        dx[c] = np.median(vx[bounds[c]:bounds[c + 1]])
        dy[c] = np.median(vy[bounds[c]:bounds[c + 1]])
    valid = valid.reshape(ny, nx)
    dx, dy = _fill_invalid(dx.reshape(ny, nx), valid), _fill_invalid(dy.reshape(ny, nx), valid)
    return DisplacementField(x0 + (np.arange(nx) + 0.5) * tile_px, y0 + (np.arange(ny) + 0.5) * tile_px, dx, dy, valid)


def links_well(wt: WindowTracks, points: list[np.ndarray], min_tracked: float = 0.5,
               max_ambiguous: float = 0.1) -> bool:
    """Whether the linker without prediction did well on a window: at least ``min_tracked`` of the
    first frame's beads on a track and at most ``max_ambiguous`` of its decisions ambiguous (a
    slow flow; ``"auto"`` then needs no displacement field)."""
    n0 = len(points[0])
    tracked = (wt.members[:, 0] >= 0).sum() / n0 if n0 else 0.0
    amb = wt.ambiguous_fraction
    return bool(tracked >= min_tracked and (amb != amb or amb <= max_ambiguous))


class Linker:
    """Links successive windows with ``settings.predict`` resolved (``"auto"`` decided on the
    first window with beads and kept, :class:`LinkSettings`); counts the ambiguous link
    decisions over all windows.

    Calling it on a window's points is :func:`link_window` with the predicted first steps.
    """

    def __init__(self, settings: LinkSettings):
        if settings.predict not in PREDICT_MODES:
            raise ValueError(f"link predict must be one of {', '.join(PREDICT_MODES)}, got {settings.predict!r}")
        self.settings = settings
        self.mode = {"off": "previous"}.get(settings.predict, settings.predict)
        self.n_ambiguous = 0
        self.n_decisions = 0
        self._previous: dict[str, np.ndarray] | None = None  # the last window's track summary

    @property
    def ambiguous_fraction(self) -> float:
        """Ambiguous link decisions / all link decisions so far (nan before any)."""
        return self.n_ambiguous / self.n_decisions if self.n_decisions else float("nan")

    def __call__(self, points: list[np.ndarray], first_frame: int = 0,
                 frame_times: np.ndarray | None = None) -> WindowTracks:
        if self.mode == "auto" and len(points) >= 2 and sum(len(p) for p in points):
            wt = link_window(points, self.settings, first_frame, None, frame_times)
            if links_well(wt, points):
                self.mode = "previous"
            else:
                with_field = link_window(points, self.settings, first_frame, self._field_steps(points), frame_times)
                better = (with_field.members >= 0).sum() > (wt.members >= 0).sum()
                self.mode = "field" if better else "previous"
                wt = with_field if better else wt
        elif self.mode == "field" and len(points) >= 2 and sum(len(p) for p in points):
            wt = link_window(points, self.settings, first_frame, self._field_steps(points), frame_times)
        else:
            wt = link_window(points, self.settings, first_frame, None, frame_times)
        self.n_ambiguous += wt.n_ambiguous
        self.n_decisions += wt.n_decisions
        if self.mode == "field":
            self._previous = wt.summary if len(wt.members) else None
        return wt

    def _field_steps(self, points: list[np.ndarray]) -> np.ndarray:
        """(sum n_k, 2) predicted first steps: the field of the last window's tracks where they
        cover this window's beads, else :func:`displacement_field` of this window."""
        field = None
        if self._previous is not None:  # a steady flow: the last window's tracks
            field = field_from_tracks(self._previous, np.asarray(points[0], float).reshape(-1, 2),
                                      self.settings.field_tile_px)
        if field is None:
            field = displacement_field(points, self.settings.field_tile_px)
        allp = np.concatenate([np.asarray(p, float).reshape(-1, 2) for p in points])
        return field.at(allp[:, 0], allp[:, 1])


def _summary(px, py, off, members, first_frame: int, frame_times: np.ndarray | None = None) -> dict[str, np.ndarray]:
    tk = (np.arange(off.size - 1, dtype=np.float64) if frame_times is None
          else np.ascontiguousarray(frame_times, np.float64) - first_frame)
    s = kernels().summarise(px, py, off, members, tk)
    return {"x_px": s[0], "y_px": s[1], "vx_px": s[2], "vy_px": s[3], "length": s[4].astype(np.int64),
            "t_frame": s[5] + first_frame}


def summarise(members: np.ndarray, points: list[np.ndarray], first_frame: int) -> dict[str, np.ndarray]:
    """Least-squares position and velocity of each track (px, px per frame).

    Parameters
    ----------
    members : (n_tracks, w) int, the feature index of each track in each frame, -1 where absent
    points : list of w (n_k, 2) arrays of centres (x, y)
    first_frame : absolute index of the first frame

    Returns
    -------
    dict of (n_tracks,) arrays: ``x_px``, ``y_px`` (mean position), ``vx_px``, ``vy_px`` (least-squares
    slope, px per frame), ``length`` (frames), ``t_frame`` (mean frame index, absolute).
    """
    px, py, off = _columns(points)
    return _summary(px, py, off, np.ascontiguousarray(members, np.int64), first_frame)
