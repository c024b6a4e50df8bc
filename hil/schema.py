"""Validate plain TOML data against frozen dataclasses, with errors a user can act on.

Every scenario table is a dataclass; its fields and type hints are the schema. A typo'd key,
a wrong type or a missing field raises `ScenarioError` naming the file, the key path and what was
expected (with a "did you mean" for typos). Supported hints: bool, int, float, str, Literal,
list[T], tuple[T, ...], dict[str, T], T | None, and nested dataclasses.
"""

from __future__ import annotations

import dataclasses
import difflib
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from hil.errors import ScenarioError

T = TypeVar("T")


def _type_name(hint: Any) -> str:
    origin = get_origin(hint)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(hint))
    if origin in (list, tuple):
        args = get_args(hint)
        n = f"{len(args)} " if origin is tuple and len(args) > 1 and args[1] is not Ellipsis else ""
        plural = {bool: "true/false values", int: "integers", float: "numbers", str: "strings"}
        return f"a list of {n}{plural.get(args[0], 'values')}"
    if origin is dict:
        return f"a table of {_type_name(get_args(hint)[1])}"
    if origin in (types.UnionType, typing.Union):
        return " or ".join(_type_name(a) for a in get_args(hint) if a is not type(None))
    if dataclasses.is_dataclass(hint):
        return "a table"
    return {bool: "true/false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint)))


def convert(hint: Any, value: Any, key: str, file: str) -> Any:
    """Check ``value`` against the type hint and convert it (lists to tuples, tables to classes)."""
    origin = get_origin(hint)
    if hint is Any:
        return value
    if origin in (types.UnionType, typing.Union):
        options = get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for opt in options:
            if opt is type(None):
                continue
            try:
                return convert(opt, value, key, file)
            except ScenarioError as exc:
                errors.append(exc)
        raise ScenarioError(file, key, _type_name(hint), value)
    if origin is Literal:
        if value not in get_args(hint):
            raise ScenarioError(file, key, _type_name(hint), value)
        return value
    if origin in (list, tuple):
        if not isinstance(value, list | tuple):
            raise ScenarioError(file, key, _type_name(hint), value)
        args = get_args(hint)
        if origin is tuple and len(args) > 1 and args[1] is not Ellipsis:
            if len(value) != len(args):
                raise ScenarioError(file, key, f"a list of {len(args)} values", value)
            pairs = enumerate(zip(args, value, strict=True))
            return tuple(convert(a, v, f"{key}[{i}]", file) for i, (a, v) in pairs)
        items = [convert(args[0], v, f"{key}[{i}]", file) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(file, key, _type_name(hint), value)
        vt = get_args(hint)[1]
        return {k: convert(vt, v, f"{key}.{k}", file) for k, v in value.items()}
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, dict):
            raise ScenarioError(file, key, "a table", value)
        return parse_dataclass(hint, value, key, file)
    if hint is bool:
        if not isinstance(value, bool):
            raise ScenarioError(file, key, "true/false", value)
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ScenarioError(file, key, "an integer", value)
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ScenarioError(file, key, "a number", value)
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ScenarioError(file, key, "a string", value)
        return value
    raise TypeError(f"schema: unsupported type hint {hint!r} at {key}")


def parse_dataclass(cls: type[T], data: dict[str, Any], key: str = "", file: str = "") -> T:
    """Build ``cls`` from a table, rejecting unknown keys and checking every field's type."""
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    prefix = f"{key}." if key else ""
    for name in data:
        if name not in fields:
            close = difflib.get_close_matches(name, list(fields), n=1)
            hint = f" (did you mean '{prefix}{close[0]}'?)" if close else ""
            raise ScenarioError(file, f"{prefix}{name}",
                                f"a known key{hint}; known here: {', '.join(fields)}")
    kwargs: dict[str, Any] = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = convert(hints[name], data[name], f"{prefix}{name}", file)
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ScenarioError(file, f"{prefix}{name}", f"{_type_name(hints[name])} (required)")
    try:
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        raise ScenarioError(file, key or "(top level)", f"valid values ({exc})") from None


def field_docs(cls: type) -> list[tuple[str, str, str]]:
    """(name, type, default) of a params dataclass, for `hil list --params`."""
    hints = get_type_hints(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            out.append((f.name, _type_name(hints[f.name]), "(required)"))
            continue
        shown = "(table)" if dataclasses.is_dataclass(value) else \
            repr(list(value)) if isinstance(value, tuple) else repr(value)
        out.append((f.name, _type_name(hints[f.name]), shown))
    return out
