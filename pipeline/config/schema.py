"""TOML configs as frozen dataclasses, validated key by key.

A config file is a TOML document of tables (``[scene]``, ``[beads]``, ...).  Each table maps onto
one frozen dataclass whose fields carry their constraints in ``field(metadata=...)``:

* ``min`` / ``max`` (inclusive) or ``gt`` / ``lt`` (exclusive) bounds for numbers (every number
  must also be finite, and every integer fit in 64 bits),
* ``choices`` for strings,
* ``doc`` a one-line description (used in error messages and the README).

:func:`section` checks a table against its dataclass: unknown keys, missing required keys, wrong
types and out-of-range values all raise :class:`~pipeline.errors.ConfigError` naming
``table.key``.  :func:`apply_overrides` implements ``--set table.key=VALUE`` (VALUE is TOML).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
import types
import typing
from pathlib import Path
from typing import Any

from closures.params import range_fault
from pipeline.errors import ConfigError

_MISSING = dataclasses.MISSING


def read_toml(path: str | Path) -> dict:
    """Read a TOML file, raising a one-line :class:`ConfigError` if it is missing or invalid."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"{path}: config file not found")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def parse_override(text: str) -> tuple[list[str], Any]:
    """Split ``table.key=VALUE`` into its key path and TOML value.

    A VALUE that is not valid TOML (``--set scene.frames=movie``) is taken as a bare string.
    """
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE, e.g. beads.diameter_mm=3.0")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not part for part in key.split(".")):
        raise ConfigError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return key.split("."), value


def apply_overrides(doc: dict, overrides: list[str] | None) -> dict:
    """Return a copy of ``doc`` with each ``table.key=VALUE`` override applied."""
    out = json.loads(json.dumps(doc))  # deep copy of plain TOML data
    for text in overrides or []:
        path, value = parse_override(text)
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {text!r}: {part} is not a table")
        node[path[-1]] = value
    return out


def dump_toml(doc: dict) -> str:
    """Serialise plain TOML data (tables of scalars, arrays and sub-tables) back to TOML text."""

    def scalar(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, str):
            return json.dumps(v)
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(scalar(x) for x in v) + "]"
        if isinstance(v, dict):
            return "{" + ", ".join(f"{k} = {scalar(x)}" for k, x in v.items()) + "}"
        raise TypeError(f"cannot write {type(v).__name__} to TOML")

    lines: list[str] = []

    def table(prefix: str, node: dict) -> None:
        plain = {k: v for k, v in node.items() if not isinstance(v, dict)}
        subs = {k: v for k, v in node.items() if isinstance(v, dict)}
        if prefix and (plain or not subs):
            lines.append(f"[{prefix}]")
        for k, v in plain.items():
            lines.append(f"{k} = {scalar(v)}")
        if prefix and plain:
            lines.append("")
        for k, v in subs.items():
            table(f"{prefix}.{k}" if prefix else k, v)

    table("", doc)
    return "\n".join(lines).rstrip() + "\n"


def config_hash(doc: dict) -> str:
    """A stable hash of config data (key order and formatting do not matter)."""
    blob = json.dumps(doc, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def _type_ok(value: Any, tp: Any) -> tuple[bool, Any]:
    """Check ``value`` against annotation ``tp``; return (ok, converted value)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            if arg is type(None):
                if value is None:
                    return True, None
                continue
            ok, conv = _type_ok(value, arg)
            if ok:
                return True, conv
        return False, value
    if origin is typing.Literal:
        return value in typing.get_args(tp), value
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            return False, value
        args = typing.get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                return False, value
            items = list(zip(value, args))
        else:
            elem = args[0] if args else Any
            items = [(v, elem) for v in value]
        conv = []
        for v, a in items:
            ok, c = _type_ok(v, a)
            if not ok:
                return False, value
            conv.append(c)
        return True, tuple(conv)
    if tp is Any:
        return True, value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return False, value
        return True, float(value)
    if tp is int:
        return (isinstance(value, int) and not isinstance(value, bool)), value
    if tp is bool:
        return isinstance(value, bool), value
    if tp is str:
        return isinstance(value, str), value
    return isinstance(value, tp), value


def _type_name(tp: Any) -> str:
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in typing.get_args(tp) if a is not type(None))
    if origin in (tuple, list):
        return "array of " + ", ".join(_type_name(a) for a in typing.get_args(tp) if a is not Ellipsis)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in typing.get_args(tp))
    return {float: "number", int: "integer", bool: "true/false", str: "string"}.get(tp, str(tp))


def section(cls: type, table: Any, name: str, *, source: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from TOML table ``table``, validating every key.

    Parameters
    ----------
    cls : dataclass type
        The section's dataclass; field metadata give bounds and choices.
    table : dict or None
        The TOML table (None or absent: all defaults, which fails if a field is required).
    name : str
        The table's name, used in error messages (``scene.fps``).
    source : str
        The config file's name, prefixed to error messages.
    """
    where = f"{source}: " if source else ""
    if table is None:
        table = {}
    if not isinstance(table, dict):
        raise ConfigError(f"{where}[{name}] must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}unknown key {name}.{unknown[0]} (known: {', '.join(sorted(fields))})")
    kwargs = {}
    for fname, f in fields.items():
        key = f"{name}.{fname}"
        if fname not in table:
            if f.default is _MISSING and f.default_factory is _MISSING:
                raise ConfigError(f"{where}missing required key {key}")
            continue
        value = table[fname]
        ok, value = _type_ok(value, hints[fname])
        if not ok:
            raise ConfigError(f"{where}{key} must be {_type_name(hints[fname])}, got {table[fname]!r}")
        meta = f.metadata
        nums = value if isinstance(value, tuple) else (value,)
        for v in nums:
            if isinstance(v, int) and not isinstance(v, bool) and not -2 ** 63 <= v < 2 ** 63:
                raise ConfigError(f"{where}{key} = {v} is out of range (more than a 64-bit integer holds)")
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                fault = range_fault(v, meta)
                if fault:
                    raise ConfigError(f"{where}{key} = {v} {fault}")
        if "choices" in meta and value not in meta["choices"]:
            raise ConfigError(f"{where}{key} = {value!r} is not one of {', '.join(map(repr, meta['choices']))}")
        kwargs[fname] = value
    return cls(**kwargs)


def check_tables(doc: dict, known: set[str], *, source: str = "") -> None:
    """Refuse top-level tables not in ``known``."""
    where = f"{source}: " if source else ""
    for key in doc:
        if key not in known:
            raise ConfigError(f"{where}unknown table [{key}] (known: {', '.join(sorted(known))})")


def opt(default: Any = _MISSING, doc: str = "", **constraints: Any) -> Any:
    """A dataclass field with a default, a description and constraints (``min``, ``gt``, ``choices`` ...)."""
    meta = dict(constraints, doc=doc)
    if default is _MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict, set)):
        return dataclasses.field(default_factory=lambda: default, metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


class ConfigText:
    """For a validated config holding its TOML data in ``doc``: the text written to outputs
    (``config`` attr) and the hash that identifies it (``config_hash``)."""

    @property
    def text(self) -> str:
        return dump_toml(self.doc)

    @property
    def hash(self) -> str:
        return config_hash(self.doc)
