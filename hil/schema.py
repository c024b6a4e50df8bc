"""Validate plain TOML data against frozen dataclasses, with errors a user can act on.

Every scenario table is a dataclass; its fields and type hints are the schema. A typo'd key,
a wrong type or a missing field raises `ScenarioError` naming the file, the key path and what was
expected (with a "did you mean" for typos). Supported hints: bool, int, float, str, Literal,
list[T], tuple[T, ...], dict[str, T], T | None, and nested dataclasses.

Rules that hold for every field of every table, so that no component has to repeat them:

* a float is finite (NaN and inf are refused), unless the field's default is itself infinite
  (a disturbance's ``end_s = inf`` means "never ends"); NaN is refused everywhere;
* the field's name carries its unit and with it a range (`UNIT_RULES`): a rate ``*_hz`` is in
  (0, MAX_RATE_HZ], a latency or jitter ``*latency_s`` / ``*jitter_s`` is >= 0, a
  ``*probability`` is in [0, 1].
"""

from __future__ import annotations

import ast
import dataclasses
import difflib
import inspect
import math
import textwrap
import types
import typing
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from hil.errors import ParamError, ScenarioError

T = TypeVar("T")

#: Highest rate any ``*_hz`` field may have. The simulated clock keeps time in integer ns, so a
#: 1 MHz period (1000 ns) is exact to 0.05 %; far above it periods round to a few ns or to zero
#: (a 1e12 Hz physics rate would be a zero period, an endless loop). No device, plant or control
#: loop of these robots runs anywhere near 1 MHz (FBG interrogators top out at 5 kHz).
MAX_RATE_HZ = 1e6


def _in_rate_range(v: float) -> bool:
    return 0 < v <= MAX_RATE_HZ


#: (name suffix, check, what was expected) for every numeric field whose name ends so.
UNIT_RULES: tuple[tuple[str, typing.Callable[[float], bool], str], ...] = (
    ("_hz", _in_rate_range, f"a rate in Hz, > 0 and <= {MAX_RATE_HZ:g}"),
    ("latency_s", lambda v: v >= 0, "a latency in s, >= 0"),
    ("jitter_s", lambda v: v >= 0, "a jitter in s, >= 0"),
    ("probability", lambda v: 0 <= v <= 1, "a probability, between 0 and 1"),
)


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


def convert(hint: Any, value: Any, key: str, file: str, allow_inf: bool = False) -> Any:
    """Check ``value`` against the type hint and convert it (lists to tuples, tables to classes).

    Floats must be finite; ``allow_inf`` lets +-inf through (never NaN).
    """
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
                return convert(opt, value, key, file, allow_inf)
            except ScenarioError as exc:
                errors.append(exc)
        if len(errors) == 1:
            raise errors[0]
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
            return tuple(convert(a, v, f"{key}[{i}]", file, allow_inf) for i, (a, v) in pairs)
        items = [convert(args[0], v, f"{key}[{i}]", file, allow_inf)
                 for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, dict):
            raise ScenarioError(file, key, _type_name(hint), value)
        vt = get_args(hint)[1]
        return {k: convert(vt, v, f"{key}.{k}", file, allow_inf) for k, v in value.items()}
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
        if math.isnan(value) or (math.isinf(value) and not allow_inf):
            finite = "a number (inf allowed)" if allow_inf else "a finite number"
            raise ScenarioError(file, key, finite, value)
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
            value = convert(hints[name], data[name], f"{prefix}{name}", file,
                            allow_inf=_has_inf(f.default))
            check_unit_rules(name, value, f"{prefix}{name}", file)
            kwargs[name] = value
        elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
            raise ScenarioError(file, f"{prefix}{name}", f"{_type_name(hints[name])} (required)")
    try:
        return cls(**kwargs)
    except ParamError as exc:
        raise ScenarioError(file, f"{prefix}{exc.field}", exc.expected, exc.got) from None
    except (ValueError, TypeError) as exc:
        # "length_mm must be > 0": a message that starts with a field's name is about that key
        words = str(exc).split(maxsplit=1)
        if words and words[0].strip(":,") in fields:
            raise ScenarioError(file, f"{prefix}{words[0].strip(':,')}",
                                f"a valid value ({exc})") from None
        raise ScenarioError(file, key or "(top level)", f"valid values ({exc})") from None


def _has_inf(default: Any) -> bool:
    """Whether a field's default is (or holds) an infinite float: then inf is a valid value."""
    if isinstance(default, float):
        return math.isinf(default)
    if isinstance(default, tuple | list):
        return any(_has_inf(v) for v in default)
    return False


def _numbers(value: Any, key: str) -> typing.Iterator[tuple[str, float]]:
    """(key path, number) of every int/float leaf of a converted value (lists and tables)."""
    if isinstance(value, bool):
        return
    if isinstance(value, int | float):
        yield key, value
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            yield from _numbers(v, f"{key}[{i}]")
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _numbers(v, f"{key}.{k}")


def check_unit_rules(name: str, value: Any, key: str, file: str) -> None:
    """Apply `UNIT_RULES` to a field by its name: every number in it must be in range."""
    for suffix, ok, expected in UNIT_RULES:
        if name.endswith(suffix):
            for where, v in _numbers(value, key):
                if not ok(v):
                    raise ScenarioError(file, where, expected, v)


#: Unit of a field, read from the end of its name (the project names fields in their units).
UNITS: tuple[tuple[str, str], ...] = (
    ("_steps_s2", "steps/s²"), ("_steps_s", "steps/s"), ("_c_per_s", "°C/s"),
    ("_per_mm", "1/mm"), ("_mm_s", "mm/s"), ("_mm", "mm"), ("_hz", "Hz"), ("_ms", "ms"),
    ("_s2", "1/s²"), ("_s", "s"), ("_deg", "deg"), ("_rad", "rad"), ("_nm", "nm"), ("_pm", "pm"),
    ("_kpa", "kPa"), ("_pa", "Pa"), ("_px", "px"), ("_n", "N"), ("_ohm", "Ω"), ("_c", "°C"),
    ("_steps", "steps"), ("probability", "0..1"), ("_fraction", "0..1"),
)


def unit_of(name: str) -> str:
    """The unit a field's name states (``latency_s`` -> "s"), or "" if it states none."""
    return next((unit for suffix, unit in UNITS if name.endswith(suffix)), "")


def _attribute_docs(cls: type) -> dict[str, str]:
    """Field -> first line of its docstring (a string right after it), ``#:`` comment above
    it, or ``#`` comment on its line, for ``cls`` and its dataclass bases."""
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if klass is object or not dataclasses.is_dataclass(klass):
            continue
        try:
            lines, _ = inspect.getsourcelines(klass)
        except (OSError, TypeError):
            continue
        body = ast.parse(textwrap.dedent("".join(lines))).body[0]
        assert isinstance(body, ast.ClassDef)
        for i, node in enumerate(body.body):
            if not (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)):
                continue
            name, text = node.target.id, ""
            nxt = body.body[i + 1] if i + 1 < len(body.body) else None
            if isinstance(nxt, ast.Expr) and isinstance(nxt.value, ast.Constant) \
                    and isinstance(nxt.value.value, str):
                text = " ".join(nxt.value.value.split())
            else:
                src = lines[node.lineno - 1]
                block: list[str] = []
                for ln in reversed(lines[:node.lineno - 1]):
                    if not ln.strip().startswith("#:"):
                        break
                    block.insert(0, ln.strip()[2:].strip())
                text = " ".join(block) or (src.split("#", 1)[1].strip() if "#" in src else "")
            docs[name] = text
    return docs


def field_docs(cls: type) -> list[tuple[str, str, str, str, str]]:
    """(name, type, default, unit, description) of each field of a params dataclass.

    For `hil list --params`: the description is the field's docstring (or ``#:`` comment).
    """
    hints = get_type_hints(cls)
    docs = _attribute_docs(cls)
    out = []
    for f in dataclasses.fields(cls):
        if f.default is not dataclasses.MISSING:
            value = f.default
        elif f.default_factory is not dataclasses.MISSING:
            value = f.default_factory()
        else:
            value = dataclasses.MISSING
        if value is dataclasses.MISSING:
            shown = "(required)"
        elif value is None:
            shown = "(unset)"
        elif isinstance(value, bool):
            shown = "true" if value else "false"
        else:
            shown = "(table)" if dataclasses.is_dataclass(value) else \
                repr(list(value)) if isinstance(value, tuple) else repr(value)
        out.append((f.name, _type_name(hints[f.name]), shown, unit_of(f.name),
                    docs.get(f.name, "")))
    return out
