"""Dataclass configs from TOML/JSON tables, converted field by field from the fields' types.

Nested dataclasses come from sub-tables, tuples and lists from arrays (element by element), `X | None`
fields take null as well, floats take integers. A value of the wrong type, or a key the dataclass
does not have, is refused with the source (file), the dotted field name and what was expected.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from functools import cache
from typing import Any, Union


@cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def from_dict(cls: type, data: dict, source: str, prefix: str = ""):
    """An instance of the dataclass `cls` from the table `data`; missing keys keep their defaults."""
    if not isinstance(data, dict):
        raise ValueError(f"{source}: {_where(prefix.rstrip('.'))}expected a table, got {_shown(data)}")
    fields = {f.name for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - fields)
    if unknown:
        names = ", ".join(f"'{prefix}{k}'" for k in unknown)
        raise ValueError(f"{source}: unknown field{'s' * (len(unknown) > 1)} {names}; "
                         f"known{' in ' + repr(prefix.rstrip('.')) if prefix else ''}: {sorted(fields)}")  # fmt: skip
    hints = _hints(cls)
    return cls(**{k: convert(hints[k], v, source, prefix + k) for k, v in data.items()})


def convert(tp: Any, value: Any, source: str, field: str) -> Any:
    """`value` as the type `tp` (the annotation of `field`), or a ValueError naming both."""
    if dataclasses.is_dataclass(tp):
        return value if isinstance(value, tp) else from_dict(tp, value, source, field + ".")
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        for option in options:
            try:
                return convert(option, value, source, field)
            except ValueError:
                continue
        raise _bad(tp, value, source, field)
    if origin in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise _bad(tp, value, source, field)
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            items = [convert(args[0] if args else Any, v, source, f"{field}[{i}]") for i, v in enumerate(value)]
            return items if origin is list else tuple(items)
        if args and len(args) != len(value):
            raise _bad(tp, value, source, field)
        return tuple(convert(a, v, source, f"{field}[{i}]") for i, (a, v) in enumerate(zip(args, value)))
    if origin is dict or tp is dict:
        if not isinstance(value, dict):
            raise _bad(tp, value, source, field)
        return dict(value)
    if tp is Any:
        return value
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise _bad(tp, value, source, field)
    if tp is int and isinstance(value, bool):  # True is an int to Python, not to a config
        raise _bad(tp, value, source, field)
    if isinstance(tp, type) and not isinstance(value, tp):
        raise _bad(tp, value, source, field)
    return value


def type_name(tp: Any) -> str:
    """How an expected type reads in an error: `int`, `[float, float]`, `list of int`, `float or null`."""
    if dataclasses.is_dataclass(tp):
        return "a table"
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (Union, types.UnionType):
        names = [type_name(a) for a in args if a is not type(None)]
        return " or ".join(names) + (" or null" if type(None) in args else "")
    if origin in (tuple, list):
        if origin is list or (len(args) == 2 and args[1] is Ellipsis):
            return f"a list of {type_name(args[0])}" if args else "a list"
        return "[" + ", ".join(type_name(a) for a in args) + "]"
    if origin is dict or tp is dict:
        return "a table"
    return getattr(tp, "__name__", str(tp))


def _shown(value: Any) -> str:
    return f"{type(value).__name__} {value!r}"


def _where(field: str) -> str:
    return f"field '{field}': " if field else ""


def _bad(tp: Any, value: Any, source: str, field: str) -> ValueError:
    return ValueError(f"{source}: {_where(field)}expected {type_name(tp)}, got {_shown(value)}")
