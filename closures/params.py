"""Parameters with their constraints, as plain dataclass field metadata.

A parameter is declared with :func:`param`, which stores a one-line ``doc`` and its constraints in
``dataclasses.field(metadata=...)`` under the keys a TOML validator reads: ``min`` / ``max``
(inclusive) and ``gt`` / ``lt`` (exclusive) bounds for numbers, ``choices`` for other values.
:func:`check_params` enforces the same constraints on a constructed object (call it from
``__post_init__``), so objects built directly in Python are checked as strictly as those read from a
config file, and non-finite numbers are refused.
"""
from __future__ import annotations

import dataclasses
import math
import numbers
from typing import Any, Mapping

__all__ = ["param", "check_params"]

_MISSING = dataclasses.MISSING


def param(default: Any = _MISSING, doc: str = "", **constraints: Any) -> Any:
    """A dataclass field with a default, a one-line description and its constraints.

    Parameters
    ----------
    default : object, optional
        The default value (omit it for a required parameter).
    doc : str
        One line: what the parameter is, with its units.
    **constraints
        ``min``, ``max``, ``gt``, ``lt`` (numbers) or ``choices`` (a tuple of allowed values).

    Returns
    -------
    dataclasses.Field
        ``field(default=default, metadata={"doc": doc, **constraints})``.

    Examples
    --------
    >>> from dataclasses import dataclass, fields
    >>> @dataclass(frozen=True)
    ... class Cell:
    ...     gap_mm: float = param(7.0, doc="gap between the plates (mm)", gt=0)
    >>> dict(fields(Cell)[0].metadata)
    {'gt': 0, 'doc': 'gap between the plates (mm)'}
    """
    meta = dict(constraints, doc=doc)
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


def _numbers(value: Any) -> list:
    if isinstance(value, (tuple, list)):
        return [v for v in value if isinstance(v, numbers.Real) and not isinstance(v, bool)]
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return [value]
    return []


def range_fault(v: float, meta: Mapping[str, Any]) -> str | None:
    """What is wrong with number ``v`` against a field's metadata bounds, or None.

    Every number must be finite (NaN and inf pass no bound by comparison, so they are refused
    first), then within ``min``/``max`` (inclusive) and ``gt``/``lt`` (exclusive).

    Examples
    --------
    >>> range_fault(float("nan"), {"gt": 0})
    'must be a finite number'
    >>> range_fault(0.0, {"gt": 0})
    'is out of range (must be > 0)'
    >>> range_fault(1.0, {"gt": 0}) is None
    True
    """
    if not math.isfinite(v):
        return "must be a finite number"
    if "min" in meta and v < meta["min"]:
        return f"is out of range (must be >= {meta['min']})"
    if "max" in meta and v > meta["max"]:
        return f"is out of range (must be <= {meta['max']})"
    if "gt" in meta and not v > meta["gt"]:
        return f"is out of range (must be > {meta['gt']})"
    if "lt" in meta and not v < meta["lt"]:
        return f"is out of range (must be < {meta['lt']})"
    return None


def check_params(obj: Any, table: str, error: type[Exception]) -> None:
    """Check every field of dataclass ``obj`` against its metadata; raise ``error`` on the first fault.

    Parameters
    ----------
    obj : dataclass instance
        Its fields were declared with :func:`param`.
    table : str
        The prefix of the names in messages (``closure`` gives ``closure.mu``).
    error : type
        The exception raised, with a one-line message naming ``table.field``.

    Examples
    --------
    >>> from dataclasses import dataclass
    >>> @dataclass(frozen=True)
    ... class Cell:
    ...     gap_mm: float = param(7.0, doc="gap (mm)", gt=0)
    ...     def __post_init__(self):
    ...         check_params(self, "cell", ValueError)
    >>> Cell(gap_mm=float("nan"))
    Traceback (most recent call last):
    ...
    ValueError: cell.gap_mm = nan must be a finite number
    """
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        meta = f.metadata
        key = f"{table}.{f.name}"
        if value is None:
            continue
        if "choices" in meta:
            if value not in meta["choices"]:
                raise error(f"{key} = {value!r} is not one of {', '.join(map(repr, meta['choices']))}")
            continue
        for v in _numbers(value):
            fault = range_fault(v, meta)
            if fault:
                raise error(f"{key} = {v} {fault}")
        if any(k in meta for k in ("min", "max", "gt", "lt")) and not _numbers(value):
            raise error(f"{key} must be a number, got {value!r}")
