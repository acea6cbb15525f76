"""The ``[closure]`` table of a config: a closure model's name and its parameters, validated.

The parameters and their constraints are those of the model's dataclass (:data:`closures.MODELS`,
whose fields carry ``min`` / ``gt`` / ... metadata); :func:`make_model` checks a TOML table against
them with :func:`pipeline.config.schema.section`, so every error names ``closure.KEY``.
"""
from __future__ import annotations

from closures.exceptions import ClosureError
from closures.models import MODELS, ClosureModel

from pipeline.config.schema import section
from pipeline.errors import ConfigError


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
    try:
        return section(MODELS[name], params, "closure", source=source)
    except ClosureError as exc:  # a value the table's types allow but the model refuses (nan)
        raise ConfigError(f"{where}{exc}") from None
