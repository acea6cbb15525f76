"""The ``[closure]`` table of a config: a closure model's name and its parameters, validated.

The parameters and their constraints are those of the model's dataclass (:data:`closures.MODELS`,
whose fields carry ``min`` / ``gt`` / ... metadata); :func:`make_model` checks a TOML table against
them with :func:`pipeline.config.schema.section`, so every error names ``closure.KEY``.
"""
from __future__ import annotations

import dataclasses
import math

from closures.exceptions import ClosureError
from closures.models import MODELS, ClosureModel

from pipeline.config.schema import section
from pipeline.errors import ConfigError

UPPER_LIMITS = {
    "gamma_dot_per_s": 1e6, "p_per_s": 1e6, "mu": 100.0, "mu_w": 100.0, "eta_per_m": 1e6, "gap_mm": 1e3,
    "erosion_cutoff_mm": 1e4, "speed_mm_per_s": 1e7, "a_per_s": 1e7, "a_mm_per_s": 1e9,
}
"""The largest value a config accepts for a model parameter the model itself bounds only below.

A shear rate of 1e300 1/s is finite, but no time step or root finder survives it: a config is
refused beyond these (each far beyond any granular flow: gamma_dot up to 1e6 1/s, friction
coefficients up to 100).  Python callers of :mod:`closures` are not limited by them.
"""


def make_model(name: str, table: dict | None = None, *, source: str = "") -> ClosureModel:
    """Build a closure model from its name and its ``[closure]`` parameters.

    Parameters
    ----------
    name : str
        One of :data:`closures.MODELS` (``closure.model``).
    table : dict
        The other ``[closure]`` keys; a ``model`` key, if present, is ignored.
    source : str
        The config file's name, for error messages.

    Raises
    ------
    ConfigError
        Unknown model, unknown key, wrong type or out-of-range value (the message names
        ``closure.KEY``).
    """
    where = f"{source}: " if source else ""
    if name not in MODELS:
        raise ConfigError(f"{where}closure.model = {name!r} is not one of {', '.join(map(repr, MODELS))}")
    params = dict(table or {})
    params.pop("model", None)
    known = {f.name for f in dataclasses.fields(MODELS[name])}
    for key, top in UPPER_LIMITS.items():
        v = params.get(key) if key in known else None
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            continue  # a wrong type: section() names it
        if isinstance(v, float) and not math.isfinite(v):
            continue  # section() refuses it as not finite
        if v > top:
            raise ConfigError(f"{where}closure.{key} = {v} is out of range (must be <= {top})")
    try:
        return section(MODELS[name], params, "closure", source=source)
    except ClosureError as exc:  # a value the table's types allow but the model refuses (nan)
        raise ConfigError(f"{where}{exc}") from None
