"""drumflow's Python API in the conventions of trackpy: frames in, DataFrames out.

The functions here are thin: they call the pipeline's own stages (the same code ``drumflow run``
and ``drumflow locate`` run, with the same defaults) and translate their results into the tables
trackpy and pims users know.

* :func:`locate` one frame and :func:`batch` a movie: one row per bead, trackpy's columns
  ``y``, ``x`` (px; ``x`` is the column, ``y`` the row, the centre of the top-left pixel is
  (0, 0)), ``mass``, ``size``, plus ``area_px`` (and ``frame`` from :func:`batch`);
* :func:`link` those features into tracks: the same table with a ``particle`` column, which
  ``trackpy.compute_drift``, ``trackpy.filter_stubs``, ``trackpy.imsd`` and ``trackpy.emsd`` take
  as they take trackpy's own;
* :func:`run_scene` a whole scene config to its :class:`~pipeline.store.results.Results` (the
  velocity profile, the fitted shear rate, ...).

pandas is imported when a function first needs it, so that ``import pipeline`` stays quick.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING, Iterable

import numpy as np

if TYPE_CHECKING:
    import pandas as pd

    from pipeline.config.scene import Scene
    from pipeline.store.results import Results

__all__ = ["locate", "batch", "link", "prepare", "load_scene", "run_scene", "load_results"]

FEATURE_COLUMNS = ("y", "x", "mass", "size", "area_px")


def _settings(diameter: float, invert: bool, method: str, threshold, background: int, min_area: int,
              max_area: int, noise_size: float):
    """The binarise and locate settings of :func:`locate` (the defaults of every caller:
    :func:`pipeline.slice.slice_stage.frame_settings`)."""
    from pipeline.slice.slice_stage import frame_settings

    if not (isinstance(diameter, (int, float, np.integer, np.floating)) and diameter > 0):
        raise ValueError(f"diameter must be a positive number of pixels, got {diameter!r}")
    if isinstance(threshold, str):
        if threshold not in ("auto", "otsu", "adaptive"):
            raise ValueError(f"threshold must be 'auto', 'otsu', 'adaptive' or a grey level, got {threshold!r}")
        kind, level = threshold, None
    else:
        kind, level = "fixed", float(threshold)
    return frame_settings(float(diameter), invert=invert, method=method, threshold_method=kind, threshold=level,
                          background_px=int(background), min_area_px=int(min_area), max_area_px=int(max_area),
                          noise_px=float(noise_size))


def _resolve_auto(frames, diameter, invert, method: str):
    """``diameter`` / ``invert`` / ``method`` with "auto" decided from the frames
    (:func:`pipeline.slice.autoparams.guess_parameters`); returns them and the record of the choice
    (None when nothing was "auto")."""
    if not (isinstance(diameter, str) or isinstance(invert, str)):
        return diameter, invert, method, None
    from pipeline.slice.autoparams import guess_parameters

    for name, value in (("diameter", diameter), ("invert", invert)):
        if isinstance(value, str) and value != "auto":
            raise ValueError(f"{name} must be 'auto' or a value, got {value!r}")
    g = guess_parameters(frames)
    diameter = g.size_px if diameter == "auto" else diameter
    invert = g.invert if invert == "auto" else invert
    method = g.method if method == "auto" else method
    return diameter, invert, method, {"size_px": float(diameter), "invert": bool(invert), "method": method,
                                      "reasons": g.reasons}


def _dense_columns(df: "pd.DataFrame") -> None:
    """The dense estimator's ``resolved`` codes as names and the bead ``class`` from ``diameter_px``
    (the class diameters in ``df.attrs["class_diameters_px"]``), in place."""
    import pandas as pd

    from pipeline.slice.separate import RESOLVED_NAMES, classify_sizes

    names = [RESOLVED_NAMES[k] for k in sorted(RESOLVED_NAMES)]
    df["resolved"] = pd.Categorical.from_codes(df["resolved"].to_numpy(np.int64), names)
    klass, diameters = classify_sizes(df["diameter_px"].to_numpy())
    df["class"] = klass
    df.attrs["class_diameters_px"] = list(diameters)


def _table(feats, minmass: float | None) -> "pd.DataFrame":
    import pandas as pd

    area = np.asarray(feats.area_px)
    df = pd.DataFrame({"y": np.asarray(feats.y_px, np.float64), "x": np.asarray(feats.x_px, np.float64),
                       "mass": np.asarray(feats.mass, np.float64),
                       "size": np.sqrt(area / (2 * math.pi)).astype(np.float64),
                       "area_px": area.astype(np.int64)})
    if feats.diameter_px is not None:  # the dense estimator: codes here, names and classes per table
        df["diameter_px"] = np.asarray(feats.diameter_px, np.float64)
        df["resolved"] = np.asarray(feats.resolved, np.int64)
    if minmass is not None:
        df = df[df["mass"] >= minmass].reset_index(drop=True)
    return df


def locate(frame: np.ndarray, diameter: float, *, invert: bool = False, method: str = "auto",
           threshold: float | str = "auto", minmass: float | None = None, background: int = 0,
           min_area: int = 0, max_area: int = 0, noise_size: float = 1.0) -> "pd.DataFrame":
    """Locate the bright (or, with ``invert``, dark) particles of one frame to sub-pixel precision.

    The frame is binarised (background removed by a top-hat, then a threshold) and each blob's
    centre refined by the estimator ``method`` names: the same code and the same defaults as
    ``drumflow locate`` and a scene run, so that all three find the same particles.

    Parameters
    ----------
    frame : (rows, cols) array
        One grey frame (uint8, uint16 or float); (rows, cols, 3) RGB is converted to grey.
    diameter : float
        Typical particle (highlight) diameter (px), as trackpy's ``diameter`` (need not be odd).
        It sets every size the defaults derive from: the background filter (3 x diameter), the
        smallest and largest blob kept (diameter^2 / 10 and 4 x diameter^2 px) and, with
        ``method="auto"``, the estimator.  ``"auto"``: guessed from the frame
        (:func:`pipeline.slice.autoparams.guess_parameters`), with the estimator.
    invert : bool or "auto"
        Dark particles on a bright background; ``"auto"``: decided from the frame.
    method : {"auto", "gaussian", "disc", "dense", "grey", "binary", "trackpy"}
        Centroid estimator.  ``"auto"`` (the default of the CLI and of scenes) is ``"gaussian"``
        below 8 px, a Gaussian-weighted centre of mass for compact highlights, ``"disc"``
        from 8 px, the centre of mass in a disc of the band-passed signal for large, blurry
        particles, and ``"dense"`` from 15 px, discs separated where they touch and located by
        their free edges (see :mod:`pipeline.slice.locate` and :mod:`pipeline.slice.separate`).
    threshold : {"auto", "otsu", "adaptive"} or float
        Binarisation: ``"auto"`` (Otsu's level lowered to keep dim particles), ``"otsu"``,
        ``"adaptive"`` (local mean), or a fixed grey level above the background.
    minmass : float, optional
        Drop features of smaller ``mass`` (grey level x px), as trackpy's ``minmass``.
    background : int
        Diameter of the background (top-hat) filter (px); 0: 3 x ``diameter``.
    min_area, max_area : int
        Smallest and largest blob kept (px); 0: from ``diameter`` (``"disc"`` applies only the
        smallest).
    noise_size : float
        ``"disc"``: width (sigma, px) of the Gaussian noise filter of the band-pass, as trackpy's.

    Returns
    -------
    pandas.DataFrame
        One row per particle (particles cut by the frame's border are dropped), columns:

        - ``y``, ``x`` : float, the centre (px): row and column, the centre of the top-left
          pixel at (0, 0) (trackpy's and OpenCV's convention);
        - ``mass`` : float, the summed background-removed grey level (grey level x px;
          ``"disc"``: weighted over the disc, of the band-passed signal);
        - ``size`` : float, ``sqrt(area_px / 2 pi)`` (px): the radius of gyration of a uniform
          disc of the blob's area (trackpy's ``size`` weights by brightness instead);
        - ``area_px`` : int, the binary blob's area (px; ``"disc"``: of the blob the particle was
          found in, which may hold several; ``"dense"``: of the fitted circle);
        - ``"dense"`` only: ``diameter_px`` (float, px, the fitted circle's), ``resolved``
          (``"isolated"``: alone in its binary blob, ``"split"``: cut out of a merged blob) and
          ``class`` (int: 0, or with two bead sizes 0 the smaller and 1 the larger; their median
          diameters in ``attrs["class_diameters_px"]``).

        ``attrs["parameters"]`` holds the ``size_px``, ``invert`` and ``method`` used (and, when
        any was ``"auto"``, the guess's ``reasons``).

    See Also
    --------
    batch : every frame of a movie.
    link : features to tracks.

    Examples
    --------
    Three Gaussian highlights (5 px across) on a dark background:

    >>> import numpy as np
    >>> import pipeline
    >>> yy, xx = np.mgrid[0:60, 0:80]
    >>> frame = np.full((60, 80), 20.0)
    >>> for x, y in [(20.3, 30.6), (50.0, 20.2), (60.7, 45.1)]:
    ...     frame += 150 * np.exp(-((xx - x) ** 2 + (yy - y) ** 2) / (2 * 1.35 ** 2))
    >>> f = pipeline.locate(frame.astype(np.uint8), 5)
    >>> list(f.columns)
    ['y', 'x', 'mass', 'size', 'area_px']
    >>> f.sort_values("x")[["x", "y"]].round(1).to_numpy().tolist()
    [[20.3, 30.6], [50.0, 20.2], [60.7, 45.1]]
    """
    from pipeline.frames.array import rgb_to_grey
    from pipeline.slice.slice_stage import locate_image

    img = rgb_to_grey(np.asarray(frame))
    diameter, invert, method, chosen = _resolve_auto(img, diameter, invert, method)
    bs, ls = _settings(diameter, invert, method, threshold, background, min_area, max_area, noise_size)
    df = _table(locate_image(img, bs, ls), minmass)
    if "resolved" in df:
        _dense_columns(df)
    df.attrs["parameters"] = chosen or {"size_px": float(diameter), "invert": bool(invert), "method": ls.method}
    return df


def batch(frames, diameter: float, *, invert: bool = False, method: str = "auto", threshold: float | str = "auto",
          minmass: float | None = None, background: int = 0, min_area: int = 0, max_area: int = 0,
          noise_size: float = 1.0) -> "pd.DataFrame":
    """Locate the particles of every frame of a movie (:func:`locate` frame by frame).

    Parameters
    ----------
    frames : path, FrameSource, (n, rows, cols) array or sequence of frames
        Anything :func:`pipeline.open_frames` opens.  A sub-sequence (``frames[100:200]``) keeps
        its frames' numbers in the whole movie.
    diameter, invert, method, threshold, minmass, background, min_area, max_area, noise_size
        As for :func:`locate`.

    Returns
    -------
    pandas.DataFrame
        The columns of :func:`locate` and ``frame`` (int: the frame's index in the movie), in
        frame order.

    Examples
    --------
    One highlight moving 2 px per frame to the right:

    >>> import numpy as np
    >>> import pipeline
    >>> yy, xx = np.mgrid[0:40, 0:60]
    >>> movie = np.stack([20 + 150 * np.exp(-((xx - 10 - 2 * k) ** 2 + (yy - 20) ** 2) / (2 * 1.35 ** 2))
    ...                   for k in range(5)]).astype(np.uint8)
    >>> f = pipeline.batch(movie, 5)
    >>> f[["frame", "x"]].round(1).to_numpy().tolist()
    [[0.0, 10.0], [1.0, 12.0], [2.0, 14.0], [3.0, 16.0], [4.0, 18.0]]
    """
    import pandas as pd

    from pipeline.frames import open_frames
    from pipeline.slice.slice_stage import locate_image

    source = open_frames(frames)
    chosen = None
    if isinstance(diameter, str) or isinstance(invert, str):
        from pipeline.slice.autoparams import MAX_FRAMES

        first = [source.get_frame(i) for i in range(min(len(source), MAX_FRAMES))]
        diameter, invert, method, chosen = _resolve_auto(first, diameter, invert, method)
    bs, ls = _settings(diameter, invert, method, threshold, background, min_area, max_area, noise_size)
    numbers = getattr(source, "frame_numbers", None) or range(len(source))
    roi = getattr(source, "roi", None)  # prepared frames (:func:`prepare`): features outside are dropped
    parts = []
    for k, img in zip(numbers, source):
        df = _table(locate_image(img, bs, ls), minmass)
        if roi is not None:
            from pipeline.slice.prepare import inside

            df = df[inside(roi, df["x"].to_numpy(), df["y"].to_numpy())].reset_index(drop=True)
        df["frame"] = np.int64(k)
        parts.append(df)
    if not parts:
        out = pd.DataFrame({c: pd.Series(dtype=np.int64 if c in ("area_px", "frame") else np.float64)
                            for c in FEATURE_COLUMNS + ("frame",)})
    else:
        out = pd.concat(parts, ignore_index=True)
    if "resolved" in out:  # classes over the whole movie, so that they agree between frames
        _dense_columns(out)
    out.attrs["parameters"] = chosen or {"size_px": float(diameter), "invert": bool(invert), "method": ls.method}
    return out


def prepare(frames, *, roi=None, background: str = "none", background_frames: int = 50, flat_field: float = 0.0,
            gain: str = "none", dead_pixels="none", invert: bool = False, timestamps=None):
    """Prepare real camera frames for :func:`batch`: region of interest, static background, flat
    field, flicker and dead pixels; every step off unless asked for.

    The steps and their order are those of :mod:`pipeline.slice.prepare` (the ``[prepare]`` table
    of a scene).  Grey levels are not rescaled (12-bit data in 16-bit containers keep their
    values); a frame is float32 once a grey-level step runs.

    Parameters
    ----------
    frames : path, FrameSource, (n, rows, cols) array or sequence of frames
        Anything :func:`pipeline.open_frames` opens (colour frames become grey there, once).
    roi : str, Path, dict or array, optional
        A mask file (image, non-zero = inside; MATLAB ``.mat``; ``.npy``), ``{"polygon_px": [[x, y], ...]}``,
        ``{"circle_px": [cx, cy, r]}`` (px) or a (rows, cols) array.  Outside is set to a neutral
        grey level, and :func:`batch` drops the features whose centre falls outside.
    background : {"none", "median"}
        Subtract the per-pixel median of ``background_frames`` frames spread over the movie.
    background_frames : int
        Frames sampled for the background, the reference level of ``gain`` and the dead pixels.
    flat_field : float
        > 0: divide by the Gaussian low-pass (sigma, px) of the median frame (uneven lighting).
    gain : {"none", "per_frame"}
        Divide each frame by median(frame) / median(reference) (flickering illumination).
    dead_pixels : "none", "auto" or list of [x, y]
        Pixels stuck over the sampled frames (``"auto"``), or listed, replaced by the median of
        their 8 neighbours.
    invert : bool
        Dark particles on a bright background (the background is subtracted the other way, so
        the prepared frames have bright particles: locate them with ``invert=False``).
    timestamps : str, Path or (n,) array, optional
        Frame times (s): a file (one time per line, or ``frame, time``) or an array; default the
        source's own.

    Returns
    -------
    FrameSource
        The prepared frames, lazily (``len``, ``[i]``, iteration, ``frame_shape``, ``dtype``,
        ``timestamps``), with ``roi`` the (rows, cols) bool mask or None.

    Examples
    --------
    A bright static stripe and a hot pixel on every frame, a particle moving across; the median
    background removes the stripe, the ROI the left edge, and the hot pixel is repaired:

    >>> import numpy as np
    >>> import pipeline
    >>> yy, xx = np.mgrid[0:40, 0:60]
    >>> movie = np.stack([20 + 150 * np.exp(-((xx - 15 - 6 * k) ** 2 + (yy - 20) ** 2) / (2 * 1.35 ** 2))
    ...                   + 100 * (np.abs(yy - 8) < 2) for k in range(6)]).astype(np.uint16)
    >>> movie[:, 30, 40] = 4095
    >>> movie[:, 20, 2] = 4095
    >>> ready = pipeline.prepare(movie, roi={"polygon_px": [[5, 0], [59, 0], [59, 39], [5, 39]]},
    ...                          background="median", dead_pixels="auto")
    >>> ready.dtype, int(ready.roi.sum())
    (dtype('float32'), 2200)
    >>> f = pipeline.batch(ready, 5)
    >>> f[["frame", "x", "y"]].round(1).to_numpy().tolist()
    [[0.0, 15.0, 20.0], [1.0, 21.0, 20.0], [2.0, 27.0, 20.0], [3.0, 33.0, 20.0], [4.0, 39.0, 20.0], [5.0, 45.0, 20.0]]
    """
    from pipeline.frames import open_frames
    from pipeline.slice.prepare import PreparedFrames, build_preparation, read_timestamps

    source = open_frames(frames)
    prep = build_preparation(source, roi=roi, background=background, background_frames=background_frames,
                             flat_field_px=float(flat_field), gain=gain, dead_pixels=dead_pixels, invert=invert)
    stamps = None
    if isinstance(timestamps, (str, Path)):
        stamps = read_timestamps(timestamps, len(source))
    elif timestamps is not None:
        stamps = np.asarray(timestamps, np.float64)
    return PreparedFrames(source, prep, stamps)


def _runs(frames: np.ndarray, window: int) -> Iterable[np.ndarray]:
    """The frame numbers of each run to link: one window (frames ``w * window`` to
    ``(w + 1) * window - 1``) cut where a frame is missing."""
    if frames.size == 0:
        return
    cut = np.flatnonzero((np.diff(frames) != 1) | (np.diff(frames // window) != 0)) + 1
    yield from np.split(frames, cut)


def link(features: "pd.DataFrame", search_range: float, *, window: int = 10, min_length: int = 5,
         tolerance: float | None = None, join_windows: bool = True, predict: str = "auto",
         field_tile: int = 64) -> "pd.DataFrame":
    """Link located features into tracks, window by window, with the paper's predictive linker.

    The frames are cut into disjoint windows of ``window`` frames (frames ``0..window-1``,
    ``window..2 window-1``, ...); in each, a feature starts a track only where exactly one
    candidate within ``search_range`` is confirmed by a feature near its extrapolation two frames
    on, and a track continues to the single feature within ``tolerance`` of the position its last
    displacement predicts; an ambiguous or missing feature ends it (see
    :mod:`pipeline.slice.link`).  Tracks shorter than ``min_length`` frames are dropped, with
    the features no track took.  With ``join_windows`` (the default) a track that reaches the last
    frame of its window continues into the next window's track that starts where its last
    displacement predicts (within ``tolerance``, and only where that pairing is one to one), so
    that a particle keeps its number across windows and ``trackpy.compute_drift`` sees every
    frame-to-frame step; with ``join_windows=False`` each (window, track) is a particle of its own,
    as the slice analysis counts them.  Tracks never continue across a missing frame.

    Parameters
    ----------
    features : pandas.DataFrame
        One row per feature with ``frame`` and ``x``, ``y`` (px), as :func:`batch` and
        ``trackpy.batch`` return them, or drumflow's ``x_px``, ``y_px`` (``load_results(...).features``).
        Other columns are kept.
    search_range : float
        Largest displacement per frame (px), as trackpy's ``search_range``; a scene's default
        is half a bead diameter.
    window : int
        Frames per linking window (>= 3).
    min_length : int
        Shortest track kept (frames, 2 <= min_length <= window).
    tolerance : float, optional
        Largest distance (px) from the predicted position; default ``search_range / 3`` (the
        scene's d / 6 beside its d / 2).
    join_windows : bool
        Continue particles across window boundaries where the continuation is unambiguous.
    predict : {"auto", "previous", "field", "off"}
        Where a feature's first step is searched: ``"previous"`` (or ``"off"``) around the feature
        itself, within ``search_range`` (the paper's linker); ``"field"`` around the feature plus
        the window's coarse displacement field (FFT cross-correlation of the frames' feature maps,
        or the previous window's tracks), within ``search_range``, which is then the field's
        uncertainty: for particles moving more than half their spacing per frame; ``"auto"``
        ``"previous"`` when that links the first window well (half its features tracked, at most
        10 % of the decisions ambiguous), else whichever of the two links more (see
        :class:`pipeline.slice.link.LinkSettings`).
    field_tile : int
        Tile of the displacement field (px); it measures displacements up to half of it.

    Returns
    -------
    pandas.DataFrame
        One row per (particle, frame), in trackpy's layout: the input's columns (``x_px``,
        ``y_px`` renamed ``x``, ``y``) and ``particle`` (int, numbered from 0 in window order), sorted
        by ``frame`` then ``particle``, with a fresh index.  ``attrs["ambiguous_fraction"]`` is the
        fraction of link decisions refused as ambiguous, ``attrs["predict"]`` the mode used.

    Examples
    --------
    Three particles drifting 1.5 px per frame to the right, through two windows of 10 frames:

    >>> import numpy as np
    >>> import pandas as pd
    >>> import pipeline
    >>> k = np.repeat(np.arange(20), 3)
    >>> features = pd.DataFrame({"frame": k, "x": 10 + 1.5 * k + np.tile([0, 0, 20], 20),
    ...                          "y": np.tile([10.0, 30.0, 20.0], 20)})
    >>> t = pipeline.link(features, search_range=4)
    >>> t["particle"].nunique(), t.groupby("particle").size().tolist()
    (3, [20, 20, 20])
    >>> import trackpy
    >>> trackpy.compute_drift(t).loc[19].round(2).tolist()
    [0.0, 28.5]
    >>> pipeline.link(features, search_range=4, join_windows=False)["particle"].nunique()
    6
    """
    import pandas as pd

    from pipeline.slice.link import Linker, LinkSettings

    if not isinstance(features, pd.DataFrame):
        raise TypeError(f"features must be a pandas DataFrame, not {type(features).__name__}")
    df = features.rename(columns={"x_px": "x", "y_px": "y"}) if "x" not in features else features
    missing = [c for c in ("frame", "x", "y") if c not in df]
    if missing:
        raise ValueError(f"features lack the column(s) {', '.join(missing)} (expected frame, x, y or x_px, y_px)")
    if not search_range > 0:
        raise ValueError(f"search_range must be > 0 px, got {search_range!r}")
    if window < 3 or not 2 <= min_length <= window:
        raise ValueError(f"need window >= 3 and 2 <= min_length <= window, got window={window}, min_length={min_length}")
    settings = LinkSettings(window=int(window), min_length=int(min_length), search_px=float(search_range),
                            tolerance_px=float(tolerance) if tolerance else float(search_range) / 3,
                            predict=str(predict), field_tile_px=int(field_tile))
    linker = Linker(settings)
    if "particle" in df:
        df = df.drop(columns="particle")
    df = df.reset_index(drop=True)
    frame = df["frame"].to_numpy().astype(np.int64)
    order = np.argsort(frame, kind="stable")
    fs = frame[order]
    xy = np.stack([df["x"].to_numpy(np.float64), df["y"].to_numpy(np.float64)], 1)[order]
    uniq, start = np.unique(fs, return_index=True)
    stop = np.append(start[1:], fs.size)
    where = {int(f): (int(a), int(b)) for f, a, b in zip(uniq, start, stop)}
    rows, pids, ends = [], [], []
    next_id = 0
    for run in _runs(uniq, int(window)):
        if run.size < settings.min_length:
            continue
        spans = [where[int(f)] for f in run]
        wt = linker([xy[a:b] for a, b in spans], int(run[0]))
        members = np.asarray(wt.members)
        if not members.size:
            continue
        tid, j = np.nonzero(members >= 0)
        firsts = np.array([a for a, _ in spans])
        rows.append(order[firsts[j] + members[tid, j]])
        pids.append(next_id + tid)
        ends.append(_track_ends(members, firsts, run, xy, next_id))
        next_id += members.shape[0]
    if rows:
        take, pid = np.concatenate(rows), np.concatenate(pids)
        if join_windows:
            pid = _join_across_windows(pid, ends, settings.tolerance_px, next_id)
    else:
        take, pid = np.zeros(0, np.int64), np.zeros(0, np.int64)
    out = df.iloc[take].copy()
    out["particle"] = pid.astype(np.int64)
    out = out.sort_values(["frame", "particle"], kind="stable").reset_index(drop=True)
    out.attrs["ambiguous_fraction"] = linker.ambiguous_fraction
    out.attrs["predict"] = linker.mode
    return out


def _track_ends(members: np.ndarray, firsts: np.ndarray, run: np.ndarray, xy: np.ndarray, first_id: int) -> dict:
    """Where one window's tracks start and end: the particle ids of the tracks through its first
    frame with their positions there, and of those through its last two frames with the position
    their last displacement predicts one frame on."""
    at = lambda tids, j: xy[firsts[j] + members[tids, j]]
    start = np.flatnonzero(members[:, 0] >= 0)
    end = np.flatnonzero((members[:, -1] >= 0) & (members[:, -2] >= 0))
    last = at(end, members.shape[1] - 1)
    return {"first_frame": int(run[0]), "last_frame": int(run[-1]),
            "start_ids": first_id + start, "start_xy": at(start, 0),
            "end_ids": first_id + end, "end_predicted": 2 * last - at(end, members.shape[1] - 2)}


def _join_across_windows(pid: np.ndarray, ends: list[dict], tolerance_px: float, n_ids: int) -> np.ndarray:
    """``pid`` with the tracks continued across window boundaries renumbered as one particle.

    A track ending at the last frame of a window is continued by the track of the next window
    (starting one frame later) whose first position lies within ``tolerance_px`` of the predicted
    one, where that pair is each other's only candidate, the paper's rule for refusing ambiguity.
    Particles are numbered again from 0 in order of their first appearance."""
    from scipy.spatial import cKDTree

    parent = np.arange(n_ids)
    for a, b in zip(ends[:-1], ends[1:]):
        if b["first_frame"] != a["last_frame"] + 1 or not len(a["end_ids"]) or not len(b["start_ids"]):
            continue
        near = cKDTree(b["start_xy"]).query_ball_point(a["end_predicted"], tolerance_px)
        claims = np.bincount(np.concatenate([np.asarray(c, np.int64) for c in near] + [np.zeros(0, np.int64)]),
                             minlength=len(b["start_ids"]))
        for i, cands in enumerate(near):
            if len(cands) == 1 and claims[cands[0]] == 1:
                parent[b["start_ids"][cands[0]]] = parent[a["end_ids"][i]]
    # windows are visited in order, so a parent is always final before its children point to it
    root = parent[pid]
    _, renumbered = np.unique(root, return_inverse=True)
    first_seen = np.full(renumbered.max() + 1, len(root))
    np.minimum.at(first_seen, renumbered, np.arange(len(root)))
    rank = np.argsort(np.argsort(first_seen))
    return rank[renumbered].astype(np.int64)


def run_scene(scene: "Scene | str | Path", out: str | Path | None = None, *, force: bool = False,
              update: bool = False, progress: bool = False) -> "Results":
    """Analyse a scene end to end (as ``drumflow run``) and return its results.

    Parameters
    ----------
    scene : Scene, str, Path or dict
        A scene from :func:`pipeline.load_scene`, the path of its TOML config, or the config's
        tables as a dict (``{"scene": {...}, "beads": {...}}``; paths relative to the current folder).
    out : str or Path, optional
        Where to write the HDF5 output (atomically, as the CLI does); None: a temporary file,
        deleted once read back.
    force : bool
        Replace an existing ``out``.
    update : bool
        Reuse the stages of an existing ``out`` whose inputs and settings are unchanged.
    progress : bool
        Show progress bars.

    Returns
    -------
    Results
        :func:`pipeline.load_results` of the output: for a slice scene ``results.slice`` holds the
        fitted ``gamma_dot_per_s``, ``R_mm``, ``lambda_creep_mm`` (with their 95 % half-widths) and
        ``profile``, a DataFrame of the layer profiles (``z_mm``, ``vx_mm_per_s``, ``rho``, ...).
        ``results.path`` is ``out``, or None without it.

    Raises
    ------
    pipeline.errors.InputError, pipeline.errors.ConfigError
        The frames or the config are unusable (the message says why).

    Examples
    --------
    A rendered slice movie of 60 frames (drumflow's renderer), analysed without writing a file:

    >>> import tempfile
    >>> import pipeline
    >>> from synthetic.slice_movie import render
    >>> doc = {"scene": {"kind": "slice", "frames": "frames", "fps": 1000.0, "pixel_size_mm": 0.227},
    ...        "beads": {"diameter_mm": 3.0}, "render": {"seed": 1, "n_frames": 60}}
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     r = pipeline.run_scene(render(doc, tmp))
    >>> r.path is None, 30 < r.slice.theta_deg < 40
    (True, True)
    >>> list(r.slice.profile.columns[:2])
    ['z_mm', 'vx_mm_per_s']
    """
    import dataclasses
    import tempfile

    from pipeline.config.scene import Scene, load_scene, scene_from_doc
    from pipeline.run.scene_runner import run_scene as run_into
    from pipeline.store.results import load_results

    if isinstance(scene, dict):
        scene = scene_from_doc(scene, base=Path.cwd().resolve(), source="run_scene")
    elif not isinstance(scene, Scene):
        scene = load_scene(scene)
    if out is not None:
        run_into(scene, out, force=force, progress=progress, update=update)
        return load_results(out)
    with tempfile.TemporaryDirectory(prefix="drumflow-") as tmp:
        path = Path(tmp) / "results.h5"
        run_into(scene, path, progress=progress)
        return dataclasses.replace(load_results(path), path=None)


def load_scene(path: str | Path, overrides: list[str] | None = None) -> "Scene":
    """Read and validate a scene config (TOML): what was filmed and how to analyse it.

    Parameters
    ----------
    path : str or Path
        The config file.  Its ``[scene] frames`` path is relative to the file's folder.
    overrides : list of str, optional
        ``"table.key=value"`` settings applied before validation, as ``drumflow run --set``.

    Returns
    -------
    Scene
        Frozen dataclasses, one per table (``scene.scene.fps`` in Hz, ``scene.beads.diameter_mm``,
        ``scene.locate.size_px``, ...), every default filled in; ``scene.frames_path`` is the frames'
        absolute path.

    Raises
    ------
    pipeline.errors.ConfigError
        A missing table or key, an unknown one, or a value out of range (the message names it).

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import pipeline
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     cfg = pathlib.Path(tmp) / "scene.toml"
    ...     _ = cfg.write_text('[scene]\\nkind = "slice"\\nframes = "frames"\\nfps = 1000.0\\n'
    ...                        'pixel_size_mm = 0.227\\n[beads]\\ndiameter_mm = 3.0\\n')
    ...     scene = pipeline.load_scene(cfg, overrides=["track.window=12"])
    >>> scene.scene.fps, scene.beads.diameter_mm, scene.track.window, scene.locate.size_px
    (1000.0, 3.0, 12, 5.0)
    """
    from pipeline.config.scene import load_scene as load

    return load(path, overrides)


def load_results(path: str | Path, *, tables: bool = True) -> "Results":
    """Read a drumflow HDF5 output (``run``, ``batch``, ``locate``, ``fit``, ``solve``) into Python.

    Parameters
    ----------
    path : str or Path
        The output file.
    tables : bool
        Load the per-bead tables (``features``, ``tracks``, ``slice.windows``); False leaves them
        None, for a quick look at a long movie's results.

    Returns
    -------
    Results
        One attribute per group of the file (None where the run did not write it): ``slice``
        (fitted scalars with their ``_ci95`` half-widths, ``profile``: a DataFrame of z_mm,
        vx_mm_per_s, rho, ...), ``features`` and ``tracks`` (DataFrames of frame, x_px, y_px
        [, track], px), ``interfaces``, ``closures``, ``solution``, ``timing`` (s per stage);
        ``df.attrs["units"]`` gives each column's units (see :mod:`pipeline.store.results`).

    Raises
    ------
    pipeline.errors.InputError
        The file is missing, not a drumflow output, or of a newer format.

    Examples
    --------
    ``drumflow locate`` on two frames written here, read back:

    >>> import pathlib, tempfile
    >>> import cv2
    >>> import numpy as np
    >>> import pipeline
    >>> from pipeline.cli.main import main
    >>> yy, xx = np.mgrid[0:40, 0:60]
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     d = pathlib.Path(tmp)
    ...     (d / "frames").mkdir()
    ...     for k in range(2):
    ...         img = 20 + 150 * np.exp(-((xx - 20 - k) ** 2 + (yy - 20) ** 2) / (2 * 1.35 ** 2))
    ...         _ = cv2.imwrite(str(d / "frames" / f"f{k}.png"), img.astype(np.uint8))
    ...     _ = main(["locate", str(d / "frames"), "--out", str(d / "f.h5"), "--quiet"])
    ...     r = pipeline.load_results(d / "f.h5")
    2 features in 2 frames ...
    >>> r.products, r.features[["frame", "x_px"]].round(1).to_numpy().tolist()
    (('features',), [[0.0, 20.0], [1.0, 21.0]])
    >>> r.features.attrs["units"]["x_px"]
    'px'
    """
    from pipeline.store.results import load_results as load

    return load(path, tables=tables)
