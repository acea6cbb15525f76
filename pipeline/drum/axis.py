"""Section V of the paper, first step: the drum's axis and rim in a view, from the movie.

The interface H(X) and free surface S(X) (:mod:`pipeline.drum.interfaces`) need the axis twice:
the static bed turns rigidly with the drum about it, so frames are turned back about the axis to
compensate the bed's rotation before they are compared; and the gravity frame in which H and S are
given (X right, Z up, mm) has its origin on it.  The axis is either given (``[drum] centre_px``)
and checked here against the rim seen in the movie (:func:`check_axis`), or found from the rim
(:func:`find_axis`).

The rim is a circle of the drum's known inner radius L.  Two cues place it: it is an edge of the
time-averaged image (the wall and the world outside differ from the drum's inside), and it bounds
everything that moves (the turning bed and the flowing layer; the empty drum and the world outside
do not move).  Edge points of both vote for centres one radius away (a Hough transform with the
radius known); the best candidate is sharpened on the wall's inner edge along rays
(:func:`refine_on_rim_edge`), where the wall is seen as one edge (a step) or two (a band, fitted
as concentric circles by :func:`fit_concentric_circles`).  A rim fits when its edge points span an
arc of at least 15 deg with an rms distance under :data:`MAX_RIM_RMS_PX` to the circle.

:class:`ViewGeometry` holds where the drum is in one view (axis, pixel size, radius, rotation
rate, frame rate): what the extraction of H and S takes.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from pipeline.errors import InputError

MAX_RIM_RMS_PX = 1.0  # a rim edge fits its circle to better than this (a clean step fits to ~0.2 px)


@dataclass(frozen=True)
class ViewGeometry:
    """Where the drum is in one view.

    centre_px : (col, row) of the drum axis (pixel centres; may lie outside the frame).
    pixel_size_mm : mm per pixel; radius_mm : the drum's inner radius L.
    omega_rad_s : signed rotation rate (> 0: counter-clockwise as seen, the right side rises).
    fps : frame rate (Hz).
    """
    centre_px: tuple[float, float]
    pixel_size_mm: float
    radius_mm: float
    omega_rad_s: float
    fps: float

    @property
    def radius_px(self) -> float:
        return self.radius_mm / self.pixel_size_mm


# --------------------------------------------------------------------------------------------
# the axis from the rim


@dataclass(frozen=True)
class RimFit:
    """The axis found from the rim: centre (col, row), rms distance of the rim's edge points to the
    circle (px), their number and the arc they span (deg)."""
    centre_px: tuple[float, float]
    rms_px: float
    n_points: int
    arc_deg: float


def frame_stats(src, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Mean and standard deviation over time of the first ``n`` frames (float32, one pass)."""
    n = min(n, len(src))
    acc = np.zeros(src.shape, np.float64)
    acc2 = np.zeros(src.shape, np.float64)
    for i in range(n):
        f = src.get_frame(i).astype(np.float64)
        acc += f
        acc2 += f * f
    mean = acc / n
    return mean.astype(np.float32), np.sqrt(np.maximum(acc2 / n - mean * mean, 0.0)).astype(np.float32)


def moving_mask(std_img: np.ndarray, bead_px: float) -> np.ndarray:
    """Where the uncompensated movie changes (the turning bed and the layer), as one closed region.

    Everything inside the drum that holds beads moves (the bed turns, the layer flows); the empty
    drum and the world outside the rim do not.  Threshold: Otsu on the temporal spread.
    """
    s = cv2.GaussianBlur(std_img, (0, 0), 0.5 * bead_px)
    s8 = np.clip(s * (255.0 / max(float(s.max()), 1e-9)), 0, 255).astype(np.uint8)
    _, m = cv2.threshold(s8, 0, 1, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
    size = int(round(2 * bead_px)) | 1
    m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)))
    return m.astype(bool)


def still_spread(std_img: np.ndarray, moving: np.ndarray) -> float:
    """The temporal spread of still pixels (the camera's noise): its median outside the moving
    region ``moving`` (:func:`moving_mask`), or the 5th percentile of all if everything moves."""
    return float(np.median(std_img[~moving]) if (~moving).any() else np.percentile(std_img, 5.0))


def region_boundary(mask: np.ndarray, bead_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Boundary pixels of a region (not on the frame border) and the unit normals pointing into it."""
    inner = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    inner[0, :] = inner[-1, :] = inner[:, 0] = inner[:, -1] = False
    border = int(math.ceil(bead_px))
    inner[:border, :] = inner[-border:, :] = False
    inner[:, :border] = inner[:, -border:] = False
    smooth = cv2.GaussianBlur(mask.astype(np.float32), (0, 0), 2.0 * bead_px)
    gx = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3)
    rows, cols = np.nonzero(inner)
    g = np.maximum(np.hypot(gx[rows, cols], gy[rows, cols]), 1e-9)
    return cols.astype(float), rows.astype(float), gx[rows, cols] / g, gy[rows, cols] / g


def mean_edges(mean_img: np.ndarray, bead_px: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Thin (Canny) edges of the mean image blurred over a bead: (cols, rows, unit gradient gx, gy)."""
    img = cv2.GaussianBlur(mean_img.astype(np.float32), (0, 0), bead_px)
    gx = cv2.Sobel(img, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(img, cv2.CV_32F, 0, 1, ksize=3)
    mag = np.hypot(gx, gy)
    lo_v, hi_v = float(img.min()), float(img.max())
    scale = 255.0 / max(hi_v - lo_v, 1e-9)
    img8 = np.clip((img - lo_v) * scale, 0, 255).astype(np.uint8)
    t = float(np.percentile(mag, 95.0)) * scale
    if t <= 0:
        return (np.zeros(0),) * 4
    edges = cv2.Canny(img8, 0.5 * t, t, L2gradient=True)
    border = int(math.ceil(2 * bead_px))
    edges[:border, :] = edges[-border:, :] = 0
    edges[:, :border] = edges[:, -border:] = 0
    rows, cols = np.nonzero(edges)
    m = np.maximum(mag[rows, cols], 1e-9)
    return cols.astype(float), rows.astype(float), gx[rows, cols] / m, gy[rows, cols] / m


def find_axis(mean_img: np.ndarray, std_img: np.ndarray, radius_px: float, bead_px: float,
              where: str = "", moving: np.ndarray | None = None) -> RimFit:
    """The drum axis from the rim, a circle of the drum's known radius.

    Two cues: the rim is an edge of the time-averaged image (the wall and the world outside differ
    from the drum's inside), and it bounds everything that moves (the turning bed, the layer).
    Edge points of the mean image (both ways along their gradient) and of the moving region (along
    its inward normal) vote for centres one radius away (a Hough transform with the radius known).
    Each of the strongest candidates that leaves no more than 1 % of the moving pixels outside its
    circle is sharpened on the rim's inner edge (:func:`refine_on_rim_edge`: the wall's edges
    beyond what moves, one step or the two edges of a band); the one whose circle the
    most rays see as an edge is the rim.  It fits if those edge points span an arc of at least
    15 deg with an rms distance under 1 px.

    ``moving``: :func:`moving_mask` of ``std_img`` when the caller already has it.

    Raises
    ------
    InputError
        If no circle of the drum's radius fits the rim.
    """
    rows_n, cols_n = std_img.shape
    mask = moving_mask(std_img, bead_px) if moving is None else moving
    if mask.mean() < 0.01:
        raise InputError(f"{where}: nothing moves in the first frames: no drum to find; give drum.centre_px")
    still_std = still_spread(std_img, mask)
    pad = int(math.ceil(radius_px)) + 2
    acc = np.zeros((rows_n + 2 * pad, cols_n + 2 * pad), np.float32)

    def vote(cols, rows, ux, uy, sgn):
        cc = np.rint(cols + sgn * radius_px * ux).astype(int) + pad
        rr = np.rint(rows + sgn * radius_px * uy).astype(int) + pad
        ok = (cc >= 0) & (cc < acc.shape[1]) & (rr >= 0) & (rr < acc.shape[0])
        np.add.at(acc, (rr[ok], cc[ok]), 1.0)

    bc, br, bx, by = region_boundary(mask, bead_px)
    vote(bc, br, bx, by, 1.0)
    ec, er, ex, ey = mean_edges(mean_img, bead_px)
    vote(ec, er, ex, ey, 1.0)
    vote(ec, er, ex, ey, -1.0)
    acc = cv2.GaussianBlur(acc, (0, 0), 6.0)  # normals are good to a degree or so: ~8 px at the centre
    mr, mc = np.nonzero(mask[::2, ::2])
    mr, mc = 2 * mr, 2 * mc
    best = None
    for _ in range(8):  # the strongest few vote peaks
        r0, c0 = np.unravel_index(np.argmax(acc), acc.shape)
        if acc[r0, c0] <= 0:
            break
        acc[max(r0 - 25, 0):r0 + 26, max(c0 - 25, 0):c0 + 26] = 0
        centre = np.array([c0 - pad, r0 - pad], float)
        if np.mean(np.hypot(mc - centre[0], mr - centre[1]) > radius_px + 3 * bead_px) > 0.01:
            continue
        refined = refine_on_rim_edge(mean_img, std_img, centre, radius_px, bead_px, band_px=15.0,
                                     still_std=still_std)
        if refined is None:
            continue
        c, cols, rows = refined
        if np.mean(np.hypot(mc - c[0], mr - c[1]) > radius_px + bead_px) > 0.01:
            continue
        fit = rim_fit(c, cols, rows, radius_px)
        if best is None or fit.n_points > best.n_points:
            best = fit
    if best is None:
        raise InputError(f"{where}: no circle of the drum's diameter ({2 * radius_px:.0f} px) fits the rim "
                         "around the moving beads: the drum rim does not fit; give drum.centre_px")
    if not rim_fits(best):
        centre = best.centre_px
        raise InputError(
            f"{where}: the drum rim does not fit a circle of the drum's diameter "
            f"(best centre [{centre[0]:.1f}, {centre[1]:.1f}] px: rms {best.rms_px:.1f} px over a "
            f"{best.arc_deg:.0f} deg arc with {best.n_points} points); give drum.centre_px")
    return best


RIM_NEAR_PX = 3.0  # edge points farther than this from the circle are not the rim's


def rim_fit(centre, cols: np.ndarray, rows: np.ndarray, radius_px: float) -> RimFit:
    """The rim circle of ``radius_px`` about ``centre`` against the edge points within
    :data:`RIM_NEAR_PX` of it: their rms distance (px), number and the arc they span (deg)."""
    near = np.abs(np.hypot(cols - centre[0], rows - centre[1]) - radius_px) < RIM_NEAR_PX
    cols, rows = cols[near], rows[near]
    n = int(cols.size)
    res = np.hypot(cols - centre[0], rows - centre[1]) - radius_px
    rms = float(np.sqrt(np.mean(res ** 2))) if n else float("inf")
    ang = np.sort(np.arctan2(rows - centre[1], cols - centre[0]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi])) if n else np.array([2 * np.pi])
    return RimFit((float(centre[0]), float(centre[1])), rms, n, float(np.degrees(2 * np.pi - gaps.max())))


def rim_fits(fit: RimFit) -> bool:
    """Whether edge points make a rim: rms under MAX_RIM_RMS_PX over an arc of 15 deg, 30 points."""
    return fit.rms_px <= MAX_RIM_RMS_PX and fit.arc_deg >= 15.0 and fit.n_points >= 30


RIM_GAP_PX = 2.0  # an edge closer than this beyond the drum's content blurs into the content's own edge


def fit_concentric_circles(sets, radius_px: float, centre, rounds: int = 4):
    """Centre of concentric circles through point sets: the first at ``radius_px``, each other at
    ``radius_px + w_j`` with w_j free (a wall seen as a band: its inner and outer edges).

    Gauss-Newton least squares on the radial residuals; after each solve the points of every set
    more than 3 robust sigmas (at least 1 px) off their circle are dropped and the fit repeated.

    Parameters
    ----------
    sets : list of (cols, rows) arrays (px), one per circle, the inner edge first.
    radius_px : the first circle's radius; centre : starting (col, row).

    Returns
    -------
    (centre (2,), offsets w (len(sets),) with w[0] = 0, keep masks per set)
    """
    c = np.array(centre, float)
    m = len(sets)
    w = np.zeros(m)
    keep = [np.ones(cols.size, bool) for cols, _ in sets]
    for _ in range(rounds):
        for _ in range(20):
            J, res = [], []
            for j, ((cols, rows), k) in enumerate(zip(sets, keep)):
                dx, dy = cols[k] - c[0], rows[k] - c[1]
                dist = np.hypot(dx, dy)
                offs = np.zeros((dist.size, m - 1))
                if j > 0:
                    offs[:, j - 1] = -1.0
                J.append(np.column_stack([-dx / dist, -dy / dist, offs]))
                res.append(dist - radius_px - w[j])
            step, *_ = np.linalg.lstsq(np.concatenate(J), -np.concatenate(res), rcond=None)
            c += step[:2]
            w[1:] += step[2:]
            if np.hypot(*step[:2]) < 1e-4:
                break
        for j, (cols, rows) in enumerate(sets):
            dev = np.abs(np.hypot(cols - c[0], rows - c[1]) - radius_px - w[j])
            keep[j] = dev < max(1.0, 3.0 * 1.4826 * float(np.median(dev[keep[j]])))
    return c, w, keep


def rim_edges_along_rays(img: np.ndarray, spread: np.ndarray, still_std: float, centre, radius_px: float,
                         band_px: float):
    """Edge candidates of the wall along rays from ``centre``, one rising and one falling per ray.

    Rays every 0.25 deg where the circle is in the frame, sampled every 0.5 px within ``band_px``
    of the circle on the blurred mean image ``img`` and temporal spread ``spread``.  The drum's
    content ends at the outermost sample that moves (spread above 3 ``still_std``); the wall lies
    beyond it, so per polarity the edge is the strongest local maximum of the signed radial change
    beyond the content (to a tenth of a pixel by a parabola).  Weak rays (under half the median
    strength of their polarity) are dropped.

    Returns
    -------
    list of two (cols, rows, strength, isolated) tuples, rising then falling (outward), where
    ``isolated`` marks edges at least :data:`RIM_GAP_PX` beyond the content's end; None if fewer
    than 20 rays are in the frame.
    """
    rows_n, cols_n = img.shape
    c = np.asarray(centre, float)
    phi = np.radians(np.arange(0.0, 360.0, 0.25))
    ex, ey = c[0] + radius_px * np.cos(phi), c[1] + radius_px * np.sin(phi)
    phi = phi[(ex > 3) & (ex < cols_n - 4) & (ey > 3) & (ey < rows_n - 4)]  # the rim may hug the frame edge
    if phi.size < 20:
        return None
    dr = np.arange(-band_px, band_px + 0.01, 0.5)
    rad = radius_px + dr
    mx = (c[0] + np.outer(np.cos(phi), rad)).astype(np.float32)
    my = (c[1] + np.outer(np.sin(phi), rad)).astype(np.float32)
    prof = cv2.remap(img, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    moving = cv2.remap(spread, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE) > 3.0 * still_std
    last = np.where(moving.any(axis=1), rad[dr.size - 1 - np.argmax(moving[:, ::-1], axis=1)], -np.inf)
    grad = np.gradient(prof, axis=1)
    grad[(mx < 1) | (mx > cols_n - 2) | (my < 1) | (my > rows_n - 2)] = 0.0  # no edge outside the frame
    i = np.arange(phi.size)
    out = []
    for sign in (1.0, -1.0):
        d = sign * grad
        peak = np.zeros(d.shape, bool)
        peak[:, 1:-1] = (d[:, 1:-1] >= d[:, :-2]) & (d[:, 1:-1] > d[:, 2:]) & (d[:, 1:-1] > 0)
        peak &= rad[None, :] > last[:, None]
        k = np.clip(np.argmax(np.where(peak, d, 0.0), axis=1), 1, dr.size - 2)
        y0, y1, y2 = d[i, k - 1], d[i, k], d[i, k + 1]
        seen = peak[i, k]
        den = y0 - 2 * y1 + y2
        r_edge = rad[k] + 0.5 * np.where(den < 0, 0.5 * (y0 - y2) / np.where(den < 0, den, -1.0), 0.0)
        strong = seen & (y1 > 0.5 * np.median(y1[seen])) if seen.any() else seen
        p, r = phi[strong], r_edge[strong]
        out.append((c[0] + r * np.cos(p), c[1] + r * np.sin(p), y1[strong], r - last[strong] >= RIM_GAP_PX))
    return out


def refine_on_rim_edge(mean_img: np.ndarray, std_img: np.ndarray, centre: np.ndarray, radius_px: float,
                       bead_px: float, band_px: float = 10.0, still_std: float | None = None):
    """Sharpen an approximate axis on the rim's inner edge in the mean image (the wall does not move).

    The wall is seen beyond the drum's content (what moves) as one edge (a step from the drum's
    inside to the wall) or two (a band: the wall's inner edge, then its outer edge against the world
    outside), of either polarity.  Along rays (:func:`rim_edges_along_rays`) the strongest rising
    and the strongest falling change beyond the content are taken.  A polarity's edges are the
    wall's if they line up: a circle of the known radius fits them (robustly) to under
    ``MAX_RIM_RMS_PX`` rms, keeping over half of at least 20 rays, and they are at least a quarter as
    strong as the strongest such set.  One such set: it is the inner edge, at radius L.  Two: they
    are the band's two edges, fitted together as concentric circles (:func:`fit_concentric_circles`),
    the inner one at L and the outer at L + w (w free, >= 0 decides which is inner: the wall's inner
    edge is the one nearest the drum's content).  The inner edge is then taken only on rays where
    it is isolated (:data:`RIM_GAP_PX` beyond the content's end; closer, the content's own edge
    blurs into it and pushes it out), the outer edge on all rays.  Twice, the band halving.

    Parameters
    ----------
    mean_img, std_img : (rows, cols) mean and temporal spread of the first frames (grey levels).
    centre : approximate axis (col, row) px; radius_px : the drum's inner radius L (px).
    still_std : the spread of still pixels (camera noise); default the median spread outside
        :func:`moving_mask`.

    Returns
    -------
    (centre, cols, rows): the centre and the rim's edge points, outer-edge points moved in by w onto
    the inner circle; None if no edge set lines up.
    """
    img = cv2.GaussianBlur(mean_img.astype(np.float32), (0, 0), 1.0)
    spread = cv2.GaussianBlur(std_img.astype(np.float32), (0, 0), 1.0)
    if still_std is None:
        still_std = still_spread(std_img, moving_mask(std_img, bead_px))
    c = np.array(centre, float)
    result = None
    for band in (band_px, band_px / 2):
        cands = rim_edges_along_rays(img, spread, still_std, c, radius_px, band)
        if cands is None:
            return None
        lined_up = []
        for cols, rows, strength, isolated in cands:
            if cols.size < 20:
                continue
            cc, _, (keep,) = fit_concentric_circles([(cols, rows)], radius_px, c)
            dev = np.hypot(cols[keep] - cc[0], rows[keep] - cc[1]) - radius_px
            if keep.sum() >= 20 and keep.mean() > 0.5 and np.sqrt(np.mean(dev ** 2)) < MAX_RIM_RMS_PX:
                lined_up.append((cols, rows, float(np.median(strength)), isolated))
        if not lined_up:
            return None
        lined_up = [s for s in lined_up if s[2] >= 0.25 * max(t[2] for t in lined_up)]
        if len(lined_up) == 2:
            _, w, _ = fit_concentric_circles([s[:2] for s in lined_up], radius_px, c)
            inner, outer = lined_up if w[1] >= 0 else lined_up[::-1]
            iso = inner[3] if inner[3].sum() >= 20 else np.ones(inner[0].size, bool)
            sets = [(inner[0][iso], inner[1][iso]), outer[:2]]
        else:
            sets = [lined_up[0][:2]]
        c, w, keep = fit_concentric_circles(sets, radius_px, c)
        if sum(int(k.sum()) for k in keep) < 20:
            return None
        cols, rows = [], []
        for (sc, sr), k, wj in zip(sets, keep, w):
            dx, dy = sc[k] - c[0], sr[k] - c[1]
            f = 1.0 - wj / np.hypot(dx, dy)
            cols.append(c[0] + f * dx)
            rows.append(c[1] + f * dy)
        result = (c, np.concatenate(cols), np.concatenate(rows))
    return result


def check_axis(mean_img: np.ndarray, std_img: np.ndarray, geom: ViewGeometry, bead_px: float,
               where: str) -> None:
    """Refuse a given axis that cannot be right: the frame outside the drum, or a rim seen elsewhere."""
    rows_n, cols_n = mean_img.shape
    rr, cc = np.mgrid[0:rows_n, 0:cols_n]
    inside = np.hypot(cc - geom.centre_px[0], rr - geom.centre_px[1]) < geom.radius_px
    if inside.mean() < 0.05:
        raise InputError(f"{where}: drum.centre_px = {list(geom.centre_px)} puts the frame outside the drum "
                         f"(radius {geom.radius_px:.0f} px)")
    tol = max(3 * bead_px, 10.0)
    # the cheap check first: the rim's edge found next to the given circle, and sharpening onto it
    # moves the centre by less than the tolerance (no search over the frame needed)
    mask = moving_mask(std_img, bead_px)
    if mask.any() and not mask.all():
        refined = refine_on_rim_edge(mean_img, std_img, np.array(geom.centre_px, float), geom.radius_px,
                                     bead_px, band_px=15.0, still_std=still_spread(std_img, mask))
        if refined is not None:
            c, cols, rows = refined
            if rim_fits(rim_fit(c, cols, rows, geom.radius_px)) and \
                    math.hypot(c[0] - geom.centre_px[0], c[1] - geom.centre_px[1]) <= tol:
                return
    try:
        fit = find_axis(mean_img, std_img, geom.radius_px, bead_px, where, moving=mask)
    except InputError:
        return  # no rim in view: nothing to check against
    off = math.hypot(fit.centre_px[0] - geom.centre_px[0], fit.centre_px[1] - geom.centre_px[1])
    if off > tol:
        raise InputError(f"{where}: drum.centre_px = {list(geom.centre_px)} does not match the rim seen "
                         f"around [{fit.centre_px[0]:.1f}, {fit.centre_px[1]:.1f}] ({off:.0f} px away)")
