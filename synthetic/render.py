"""Render a scene document into a movie folder, slice or drum (the folder's layout is in
:mod:`synthetic.movie`)."""
from __future__ import annotations

import os
import shutil
from pathlib import Path

from synthetic.movie import MovieScene, RenderError

__all__ = ["render_movie"]


def render_movie(doc: dict, out_dir: str | Path, *, force: bool = False, progress: bool = False) -> Path:
    """Render the movie of a scene document into ``out_dir`` (slice or drum, from ``scene.kind``).

    The movie is rendered into a temporary folder beside ``out_dir`` and renamed onto it when
    complete, so an interrupted render leaves no half movie.

    Parameters
    ----------
    doc : dict
        Scene TOML data with ``[scene]``, ``[beads]``, ``[drum]`` and a ``[render]`` table
        (:class:`synthetic.SliceRender` or :class:`synthetic.DrumRender`).
    out_dir : path
        The movie folder (see the module docstring for what it holds).
    force : bool
        Replace an existing ``out_dir``.
    progress : bool
        Show a progress bar.

    Returns
    -------
    Path
        ``out_dir / "scene.toml"``.

    Raises
    ------
    RenderError
        A scene or render value the renderer cannot use, or ``out_dir`` exists without ``force``.

    Examples
    --------
    >>> import tempfile
    >>> doc = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227},
    ...        "beads": {"diameter_mm": 3.0},
    ...        "render": {"n_frames": 2, "width_px": 64, "height_px": 48, "surface_row_px": 10.0}}
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     scene = render_movie(doc, Path(tmp) / "movie")
    ...     sorted(p.name for p in scene.parent.iterdir()), len(list((scene.parent / "frames").iterdir()))
    (['frames', 'scene.toml', 'truth.h5'], 2)
    """
    out = Path(out_dir)
    kind = MovieScene.from_doc(doc).kind
    if out.exists() and not force:
        raise RenderError(f"{out}: output exists (use --force to replace it)")
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    try:
        if kind == "slice":
            from synthetic.slice_movie import render
        else:
            from synthetic.drum_movie import render
        render(doc, tmp, progress=progress)
        if out.exists():
            shutil.rmtree(out)
        tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out / "scene.toml"
