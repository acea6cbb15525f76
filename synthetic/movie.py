"""A rendered movie's folder: the scene facts a renderer needs, ``scene.toml``, ``truth.h5``.

A movie folder holds ``frames/frame_NNNNN.png`` (or ``left/frames``, ``right/frames`` for a drum
filmed by both halves), ``scene.toml`` (the scene that was rendered, pointing at its frames, ready
for ``drumflow run``) and ``truth.h5``, the ground truth, in the renderers' own layout:

* slice movies (:func:`synthetic.slice_movie.render`): ``/beads`` columns ``frame``, ``id``,
  ``x_px``, ``y_px``, ``visible``, ``front``, ``z_mm`` (one row per bead and frame), the model
  profile ``/profile/z_mm``, ``/profile/vx_mm_per_s``; root attrs every render parameter and
  ``diameter_mm``, ``pixel_size_mm``, ``fps``;
* drum movies (:func:`synthetic.drum_movie.render`): ``/truth`` datasets ``X_mm``, ``H_mm``,
  ``S_mm``, ``x_mm``, ``R_mm``, ``theta_deg``, ``q_mm2_per_s`` (the model's profiles from P to Q) and
  its attrs every render parameter, ``omega_rpm``, ``diameter_mm``, ``pixel_size_mm``, ``fps``,
  ``bead_diameter_mm``, the axis of each view ``{left,right}_centre_px``;
* independent movies (:mod:`synthetic.independent`): see there.

Every dataset carries a ``units`` attribute.  Files are written with plain h5py, PNG frames with
OpenCV, ``scene.toml`` with tomli-w.
"""
from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["RenderError", "MovieScene", "from_table", "write_scene_toml", "write_dataset"]


class RenderError(ValueError):
    """A scene or ``[render]`` value a renderer cannot use, or an output that exists; one line.

    Examples
    --------
    >>> from synthetic import RenderError, SliceRender
    >>> try:
    ...     SliceRender(R_mm=-1.0)
    ... except RenderError as exc:
    ...     print(exc)
    render.R_mm = -1.0 is out of range (must be > 0)
    """


@dataclass(frozen=True)
class MovieScene:
    """The scene facts a renderer needs, read from a scene's TOML data.

    Attributes
    ----------
    kind : str
        "slice" or "drum" (``scene.kind``).
    fps : float
        Frame rate (Hz).
    pixel_size_mm : float
        Size of one pixel on the glass (mm).
    diameter_mm : float
        Bead diameter d (mm).
    drum_diameter_mm : float
        Drum diameter D0 (mm), default 450.
    omega_rpm : float or None
        Rotation speed (rpm); > 0: the right side rises.
    centre_px : tuple of float or None
        Drum axis in image pixels (column, row).

    Examples
    --------
    >>> doc = {"scene": {"kind": "slice", "fps": 1000.0, "pixel_size_mm": 0.227},
    ...        "beads": {"diameter_mm": 3.0}}
    >>> MovieScene.from_doc(doc)
    MovieScene(kind='slice', fps=1000.0, pixel_size_mm=0.227, diameter_mm=3.0, drum_diameter_mm=450.0, omega_rpm=None, centre_px=None)
    """

    kind: str
    fps: float
    pixel_size_mm: float
    diameter_mm: float
    drum_diameter_mm: float = 450.0
    omega_rpm: float | None = None
    centre_px: tuple[float, float] | None = None

    def __post_init__(self):
        if self.kind not in ("slice", "drum"):
            raise RenderError(f"scene.kind = {self.kind!r} is not one of 'slice', 'drum'")
        for key, v in (("scene.fps", self.fps), ("scene.pixel_size_mm", self.pixel_size_mm),
                       ("beads.diameter_mm", self.diameter_mm), ("drum.diameter_mm", self.drum_diameter_mm)):
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise RenderError(f"{key} = {v!r} must be a number > 0")

    @classmethod
    def from_doc(cls, doc: dict) -> "MovieScene":
        """Read the scene facts from TOML data (``[scene]``, ``[beads]``, ``[drum]``)."""
        scene, beads, drum = (doc.get(k) or {} for k in ("scene", "beads", "drum"))
        for key, table, name in (("scene.kind", scene, "kind"), ("scene.fps", scene, "fps"),
                                 ("scene.pixel_size_mm", scene, "pixel_size_mm"),
                                 ("beads.diameter_mm", beads, "diameter_mm")):
            if table.get(name) is None:
                raise RenderError(f"missing required key {key} (the renderer needs it)")
        centre = drum.get("centre_px")
        return cls(kind=scene["kind"], fps=float(scene["fps"]), pixel_size_mm=float(scene["pixel_size_mm"]),
                   diameter_mm=float(beads["diameter_mm"]), drum_diameter_mm=float(drum.get("diameter_mm", 450.0)),
                   omega_rpm=None if drum.get("omega_rpm") is None else float(drum["omega_rpm"]),
                   centre_px=None if centre is None else tuple(map(float, centre)))


def from_table(cls: type, table: dict | None, name: str = "render") -> Any:
    """Build the parameter dataclass ``cls`` from a TOML table: unknown keys and wrong types are
    refused, ranges are checked by the class itself.

    Parameters
    ----------
    cls : dataclass type
        Its fields declared with :func:`closures.params.param`.
    table : dict or None
        The TOML table (None: all defaults).
    name : str
        The table's name in messages (``render.R_mm``).

    Examples
    --------
    >>> from synthetic import SliceRender
    >>> from_table(SliceRender, {"R_mm": 10.0}).R_mm
    10.0
    >>> from_table(SliceRender, {"R": 10.0})
    Traceback (most recent call last):
    ...
    synthetic.movie.RenderError: unknown key render.R (known: R_mm, back_brightness, ...)
    """
    table = dict(table or {})
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise RenderError(f"unknown key {name}.{unknown[0]} (known: {', '.join(sorted(fields))})")
    hints = typing.get_type_hints(cls)
    kwargs = {}
    for key, value in table.items():
        tp = hints[key]
        args = typing.get_args(tp)
        if isinstance(value, list):
            value = tuple(value)
        if tp is float or (float in args and not isinstance(value, tuple)):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise RenderError(f"{name}.{key} must be a number, got {value!r}")
            value = float(value)
        elif tp is int and (isinstance(value, bool) or not isinstance(value, int)):
            raise RenderError(f"{name}.{key} must be an integer, got {value!r}")
        elif tp is str and not isinstance(value, str):
            raise RenderError(f"{name}.{key} must be a string, got {value!r}")
        kwargs[key] = value
    return cls(**kwargs)


def write_dataset(group, name: str, data, units: str):
    """A dataset with its ``units`` attribute (gzip-compressed above 4096 values)."""
    arr = np.asarray(data)
    kw = {"compression": "gzip", "compression_opts": 1, "shuffle": True} if arr.size > 4096 else {}
    ds = group.create_dataset(name, data=arr, **kw)
    ds.attrs["units"] = units
    return ds


def _plain(value: Any) -> Any:
    """TOML data without None values (TOML has no null), tuples as lists."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items() if v is not None}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def write_scene_toml(path: Path, doc: dict, header: str = "") -> Path:
    """Write scene TOML data to ``path`` (with tomli-w), after an optional comment ``header``.

    Examples
    --------
    >>> import tempfile, tomllib
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     p = write_scene_toml(Path(tmp) / "scene.toml", {"scene": {"kind": "slice", "fps": 1000.0}})
    ...     tomllib.loads(p.read_text())
    {'scene': {'kind': 'slice', 'fps': 1000.0}}
    """
    import tomli_w

    path = Path(path)
    text = tomli_w.dumps(_plain(doc))
    path.write_text((f"# {header}\n" if header else "") + text)
    return path
