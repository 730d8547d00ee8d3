"""Typed option objects loaded from YAML, in the style of COLMAP's option structs.

Every option is a field of a frozen dataclass declared with :func:`option`,
which carries a one-line doc, a unit and an allowed range. :func:`from_mapping`
builds such a dataclass from plain data (parsed YAML) and rejects unknown keys,
wrong types and out-of-range values with a :class:`~vismem.errors.ConfigError`
that names the dotted key path (``servo.c_free_margin_px``).
"""

from __future__ import annotations

import dataclasses
import json
import math
import reprlib
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, get_args, get_origin, get_type_hints

from vismem.errors import ConfigError


def option(
    default: Any = dataclasses.MISSING,
    *,
    doc: str,
    unit: str = "",
    min: float | None = None,  # noqa: A002 - reads well at the call site
    max: float | None = None,  # noqa: A002
    default_factory: Any = dataclasses.MISSING,
) -> Any:
    """A documented dataclass field: ``x: float = option(1.0, doc="...", unit="m", min=0)``."""
    meta = {"doc": doc, "unit": unit, "min": min, "max": max}
    if default_factory is not dataclasses.MISSING:
        return dataclasses.field(default_factory=default_factory, metadata=meta)
    if isinstance(default, list | dict):
        value = default
        return dataclasses.field(default_factory=lambda: type(value)(value), metadata=meta)
    return dataclasses.field(default=default, metadata=meta)


_SHOWN = reprlib.Repr()
_SHOWN.maxlevel, _SHOWN.maxstring, _SHOWN.maxother = 2, 60, 60
_SHOWN.maxlist = _SHOWN.maxtuple = _SHOWN.maxdict = _SHOWN.maxset = 6


def shown(value: Any) -> str:
    """``repr(value)`` cut short, for messages: a value in an error is a hint, not a dump
    (a nested list of thousands of values would otherwise fill the screen)."""
    return _SHOWN.repr(value)


def shown_key(key: str) -> str:
    """A key as written in messages, cut short (a user's key can be anything)."""
    return key if len(key) <= 80 else key[:77] + "..."


def did_you_mean(name: str, known) -> str:
    """ " Did you mean 'x'?" for the closest known name, or ""."""
    import difflib

    close = difflib.get_close_matches(name, list(known), n=1, cutoff=0.6)
    return f" Did you mean {close[0]!r}?" if close else ""


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return " | ".join(repr(a) for a in get_args(tp))
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_type_name(a) for a in get_args(tp))
    if origin in (tuple, list):
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            return f"a list of {len(args)} values ({', '.join(_type_name(a) for a in args)})"
        inner = _type_name(args[0]) if args else "values"
        return f"a list of {inner}"
    if tp is type(None):
        return "null"
    if dataclasses.is_dataclass(tp):
        return "a mapping"
    return getattr(tp, "__name__", str(tp))


def _convert(tp: Any, value: Any, where: str) -> Any:
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _convert(a, value, where)
            except ConfigError as e:
                errors.append(e)
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {shown(value)}.")
    if origin is Literal:
        if value not in get_args(tp):
            raise ConfigError(f"{where}: expected one of {_type_name(tp)}, got {shown(value)}.")
        return value
    if dataclasses.is_dataclass(tp):
        return from_mapping(tp, value, where)
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected {_type_name(tp)}, got {shown(value)}.")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(
                    f"{where}: expected {_type_name(tp)}, got {len(value)} values: {shown(value)}."
                )
            return tuple(
                _convert(a, v, f"{where}[{i}]")
                for i, (a, v) in enumerate(zip(args, value, strict=True))
            )
        inner = args[0] if args else Any
        out = [_convert(inner, v, f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if tp is Any:
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {shown(value)}.")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {shown(value)}.")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {shown(value)}.")
        try:
            value = float(value)
        except OverflowError:  # an integer of hundreds of digits
            value = math.inf
        if not math.isfinite(value):
            # NaN passes every range check and infinity only fails some: refuse both here
            raise ConfigError(f"{where}: expected a finite number, got {shown(value)}.")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {shown(value)}.")
        return value
    if isinstance(tp, type) and not isinstance(value, tp):
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {shown(value)}.")
    return value


def _check_range(f: dataclasses.Field, value: Any, where: str) -> None:
    lo, hi = f.metadata.get("min"), f.metadata.get("max")
    values = value if isinstance(value, tuple | list) else (value,)
    for v in values:
        if not isinstance(v, int | float) or isinstance(v, bool):
            continue
        if lo is not None and v < lo:
            doc = f.metadata["doc"]
            raise ConfigError(f"{where}: {shown(v)} is below the minimum {lo} ({doc}).")
        if hi is not None and v > hi:
            doc = f.metadata["doc"]
            raise ConfigError(f"{where}: {shown(v)} is above the maximum {hi} ({doc}).")


def from_mapping(cls: type, data: Any, where: str = "") -> Any:
    """Build the frozen dataclass ``cls`` from ``data``; unknown keys are errors."""
    label = where or "config"
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{label}: expected a mapping of keys, got {shown(data)}.")
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in data if k not in fields)
    if unknown:
        key = f"{where}.{unknown[0]}" if where else unknown[0]
        moved = getattr(cls, "MOVED_KEYS", {}).get(unknown[0])
        if moved:
            raise ConfigError(
                f"{shown_key(key)} moved to {moved} (the config follows the parts now)."
            )
        raise ConfigError(
            f"{shown_key(key)}: unknown key.{did_you_mean(unknown[0], fields)} "
            f"Known keys of {label}: {', '.join(sorted(fields))}."
        )
    kwargs = {}
    for name, value in data.items():
        path = f"{where}.{name}" if where else name
        converted = _convert(hints[name], value, path)
        _check_range(fields[name], converted, path)
        kwargs[name] = converted
    try:
        obj = cls(**kwargs)
    except TypeError as e:  # a required field is missing
        raise ConfigError(f"{label}: {e}.") from None
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate(where)
    return obj


def to_plain(obj: Any) -> Any:
    """The plain-data (YAML-ready) form of an option object."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [to_plain(v) for v in obj]
    return obj


def describe(cls: type, prefix: str = "", defaults: Any = None) -> list[tuple[str, str, str, str]]:
    """(dotted key, default, unit, doc) for every option of ``cls``, for the README.

    Nested option objects are described with the values of their parent's default
    (``task.initial.xyz`` shows the default task's position, not a bare field).
    """
    rows = []
    hints = get_type_hints(cls)
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if defaults is not None:
            default = getattr(defaults, f.name)
        elif f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            default = None  # required: shown as null
        doc, unit = f.metadata.get("doc", ""), f.metadata.get("unit", "")
        if dataclasses.is_dataclass(hints[f.name]):
            rows.append((key, "", "", doc))
            rows.extend(describe(hints[f.name], key + ".", default))
            continue
        rows.append((key, json.dumps(to_plain(default), ensure_ascii=False), unit, doc))
    return rows
