"""Load a scenario TOML file, apply ``--set`` overrides, and validate every table.

Errors are `ScenarioError`s naming the file, the key path and what was expected.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import math
import tomllib
from pathlib import Path
from typing import Any

from hil import registry
from hil.errors import HilError, ScenarioError
from hil.scenario.model import (
    ComponentSpec,
    Disturbance,
    MetricsSpec,
    OutputsSpec,
    ReferenceSpec,
    Scenario,
    ScenarioHeader,
)
from hil.schema import check_unit_rules, convert, parse_dataclass

SECTIONS = ("plant", "controller", "devices", "estimators", "fusion", "fusers", "task",
            "disturbances", "reference", "metrics", "outputs", "variants", "quick")


def parse_override(text: str) -> tuple[list[str], Any]:
    """``key.path=value`` -> (["key", "path"], value); value is TOML, else a plain string."""
    key, sep, raw = text.partition("=")
    if not sep or not key.strip():
        raise HilError(f"--set {text!r}: expected key.path=value")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.strip().split("."), value


def set_path(data: dict[str, Any], path: list[str], value: Any, origin: str) -> None:
    """Set ``data[path[0]][path[1]]... = value``, creating tables on the way."""
    table = data
    for part in path[:-1]:
        nxt = table.setdefault(part, {})
        if not isinstance(nxt, dict):
            raise HilError(f"{origin}: '{part}' is not a table")
        table = nxt
    table[path[-1]] = value


#: Keys naming a file: given with ``--set``, a relative path resolves from the current directory
#: (in the scenario file it resolves from the file's folder, when the scenario is assembled).
FILE_KEYS = (("reference", "path"),)


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> None:
    """Set each ``key.path=value`` in the raw table (validation happens afterwards)."""
    for text in overrides:
        path, value = parse_override(text)
        if tuple(path) in FILE_KEYS and isinstance(value, str) and value.endswith(".csv"):
            value = str(Path.cwd() / value)  # unchanged if already absolute
        set_path(data, path, value, f"--set {text!r}")


def warnings(sc: Scenario) -> list[str]:
    """What is valid but almost surely not meant (main scenario and each variant)."""
    out = []
    for name, scen in {"": sc, **sc.variants}.items():
        where = f"{sc.file}: " + (f"variants.{name}: " if name else "")
        if scen.metrics.start_s >= scen.duration_s:
            out.append(f"{where}metrics.start_s ({scen.metrics.start_s:g} s) is not before "
                       f"duration_s ({scen.duration_s:g} s): the metrics window is empty, so "
                       "no tracking metric will be computed")
    return out


def _variants(data: dict[str, Any], file: str) -> dict[str, Scenario]:
    """Each ``[variants.NAME]`` table of dotted keys -> the scenario with those keys set."""
    tables = data.get("variants", {})
    if not isinstance(tables, dict):
        raise ScenarioError(file, "variants", "a table of [variants.NAME] tables", tables)
    out: dict[str, Scenario] = {}
    for name, overrides in tables.items():
        if not isinstance(overrides, dict) or not overrides:
            what = ('at least one "dotted.key" = value (an empty variant would be the main run '
                    'again; --set variants={} drops every variant)') if overrides == {} \
                else 'a table of "dotted.key" = value'
            raise ScenarioError(file, f"variants.{name}", what, overrides)
        raw = copy.deepcopy({k: v for k, v in data.items() if k not in ("variants", "quick")})
        for key, value in overrides.items():
            set_path(raw, key.split("."), value, f"{file}: variants.{name}")
        try:
            out[name] = validate(raw, file)
        except ScenarioError as exc:
            raise ScenarioError(file, f"variants.{name} -> {exc.key}", exc.expected,
                                exc.got) from None
    return out


def _quick_table(data: dict[str, Any], file: str) -> dict[str, Any]:
    """The ``[quick]`` table: ``"dotted.key" = value`` overrides for a smoke run (``--quick``)."""
    table = data.get("quick", {})
    if not isinstance(table, dict) or ("quick" in data and not table):
        raise ScenarioError(file, "quick", 'a table of "dotted.key" = value (the --set keys)',
                            table)
    for key in table:
        if key.split(".")[0] in ("quick", "variants"):
            raise ScenarioError(file, f"quick.{key}", "a key outside [quick] and [variants]")
    return table


def apply_quick(data: dict[str, Any], file: str) -> None:
    """Apply the scenario's ``[quick]`` overrides to the raw table and drop it (``--quick``).

    Its ``duration_s`` also caps a variant's own (a smoke run is short in every run: ch6-liver's
    estimation half would otherwise run its full 230 s)."""
    table = _quick_table(data, file)
    for key, value in table.items():
        set_path(data, key.split("."), value, f"{file}: quick")
    data.pop("quick", None)
    short = table.get("duration_s")
    variants = data.get("variants")
    if not isinstance(short, int | float) or isinstance(short, bool) \
            or not isinstance(variants, dict):
        return
    for overrides in variants.values():
        own = overrides.get("duration_s") if isinstance(overrides, dict) else None
        if isinstance(own, int | float) and not isinstance(own, bool) and own > short:
            overrides["duration_s"] = short


def _check_quick(data: dict[str, Any], file: str) -> None:
    """The scenario with its ``[quick]`` overrides applied must validate too."""
    if "quick" not in data:
        return
    raw = copy.deepcopy(data)
    apply_quick(raw, file)
    try:
        validate(raw, file)
    except ScenarioError as exc:
        raise ScenarioError(file, f"quick -> {exc.key}", exc.expected, exc.got) from None


def _component(kind: str, key: str, table: Any, file: str) -> ComponentSpec:
    if not isinstance(table, dict):
        raise ScenarioError(file, key, "a table with a 'type' key", table)
    if "type" not in table:
        raise ScenarioError(file, f"{key}.type", f"a {kind[:-1]} type name (required); known: "
                            f"{', '.join(registry.names(kind)) or 'none'}")
    type_name = table["type"]
    if not isinstance(type_name, str):
        raise ScenarioError(file, f"{key}.type", "a string", type_name)
    known = registry.names(kind)
    if type_name not in known:
        hint = registry.unknown_name_hint(type_name, known)
        raise ScenarioError(file, f"{key}.type", f"a registered {kind[:-1]} type{hint}", type_name)
    factory = registry.load(kind, type_name)
    rest = {k: v for k, v in table.items() if k not in ("type", "inputs")}
    params = parse_dataclass(factory.Params, rest, key, file)
    inputs = table.get("inputs", {})
    if not isinstance(inputs, dict) or not all(isinstance(v, str) for v in inputs.values()):
        raise ScenarioError(file, f"{key}.inputs", 'a table of port = "name.output" strings',
                            inputs)
    return ComponentSpec(type=type_name, params=params, key=key, inputs=dict(inputs))


def _components(kind: str, key: str, tables: Any, file: str) -> dict[str, ComponentSpec]:
    if not isinstance(tables, dict):
        raise ScenarioError(file, key, "a table of named tables", tables)
    return {name: _component(kind, f"{key}.{name}", t, file) for name, t in tables.items()}


def _disturbances(items: Any, file: str) -> tuple[Disturbance, ...]:
    if not isinstance(items, list):
        raise ScenarioError(file, "disturbances", "an array of tables ([[disturbances]])", items)
    out = []
    for i, item in enumerate(items):
        key = f"disturbances[{i}]"
        if not isinstance(item, dict) or "kind" not in item:
            raise ScenarioError(file, f"{key}.kind", "a disturbance kind (required)")
        params = {k: v for k, v in item.items() if k not in ("kind", "start_s", "end_s")}
        for name, value in params.items():  # free-form, read by the component: finite numbers
            _finite_numbers(value, f"{key}.{name}", file)
            check_unit_rules(name, value, f"{key}.{name}", file)
        d = Disturbance(
            kind=convert(str, item["kind"], f"{key}.kind", file),
            start_s=convert(float, item.get("start_s", 0.0), f"{key}.start_s", file),
            end_s=convert(float, item.get("end_s", float("inf")), f"{key}.end_s", file,
                          allow_inf=True),
            params=params,
        )
        if d.start_s < 0.0:
            raise ScenarioError(file, f"{key}.start_s", "a time >= 0 s (the run starts at 0)",
                                d.start_s)
        if d.end_s < d.start_s:
            raise ScenarioError(file, f"{key}.end_s", f"a time >= start_s ({d.start_s})", d.end_s)
        out.append(d)
    return tuple(out)


def _finite_numbers(value: Any, key: str, file: str) -> None:
    """Refuse NaN / inf anywhere in a free-form value (lists and tables included)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ScenarioError(file, key, "a finite number", value)
    if isinstance(value, list):
        for i, v in enumerate(value):
            _finite_numbers(v, f"{key}[{i}]", file)
    elif isinstance(value, dict):
        for k, v in value.items():
            _finite_numbers(v, f"{key}.{k}", file)


def _check_top_level(data: dict[str, Any], file: str) -> None:
    """Unknown top-level keys and tables, with a did-you-mean over both."""
    header_keys = [f.name for f in dataclasses.fields(ScenarioHeader)]
    for name, value in data.items():
        if name in SECTIONS or name in header_keys:
            continue
        is_table = isinstance(value, dict | list) and name not in header_keys
        first = SECTIONS if is_table else tuple(header_keys)
        close = difflib.get_close_matches(name, [*first, *SECTIONS, *header_keys], n=1)
        shown = (f"[{close[0]}]" if close[0] in SECTIONS else f"'{close[0]}'") if close else ""
        hint = f" (did you mean {shown}?)" if close else ""
        raise ScenarioError(file, name, f"a known table or key{hint}; tables: "
                            f"{', '.join(SECTIONS)}; keys: {', '.join(header_keys)}")


def validate(data: dict[str, Any], file: str = "") -> Scenario:
    """Validate a raw scenario table into a `Scenario`."""
    _check_top_level(data, file)
    header = parse_dataclass(ScenarioHeader, {k: v for k, v in data.items() if k not in SECTIONS},
                             "", file)
    for required in ("plant", "controller"):
        if required not in data:
            raise ScenarioError(file, required, "a table with a 'type' key (required)")
    tables = data.get("fusers", {})
    if "fusion" in data and isinstance(tables, dict) and "fusion" in tables:
        raise ScenarioError(file, "fusion", "either [fusion] or [fusers.fusion], not both")
    fusers = _components("fusers", "fusers", tables, file)
    if "fusion" in data:
        fusers = {"fusion": _component("fusers", "fusion", data["fusion"], file)} | fusers
    task = data.get("task")
    sc = Scenario(
        **{f.name: getattr(header, f.name) for f in dataclasses.fields(header)},
        file=file,
        plant=_component("plants", "plant", data["plant"], file),
        controller=_component("controllers", "controller", data["controller"], file),
        devices=_components("devices", "devices", data.get("devices", {}), file),
        estimators=_components("estimators", "estimators", data.get("estimators", {}), file),
        fusers=fusers,
        task=None if task is None else _component("tasks", "task", task, file),
        disturbances=_disturbances(data.get("disturbances", []), file),
        reference=parse_dataclass(ReferenceSpec, data.get("reference", {}), "reference", file),
        metrics=parse_dataclass(MetricsSpec, data.get("metrics", {}), "metrics", file),
        outputs=parse_dataclass(OutputsSpec, data.get("outputs", {}), "outputs", file),
        variants=_variants(data, file),
    )
    _check_quick(data, file)  # after the main table: its own errors name their own keys
    return sc


def scenario_dirs() -> list[Path]:
    """Where scenario names are looked up: ./scenarios, then the project's scenarios/."""
    return [Path.cwd() / "scenarios", Path(__file__).resolve().parents[2] / "scenarios"]


def resolve(path_or_name: str) -> Path:
    """A scenario file path, or a scenario name like ``ch3-cc-square``."""
    p = Path(path_or_name)
    if p.suffix == ".toml" or p.exists():
        return p
    for d in scenario_dirs():
        candidate = d / f"{path_or_name}.toml"
        if candidate.exists():
            return candidate
    known = sorted({f.stem for d in scenario_dirs() if d.is_dir() for f in d.glob("*.toml")})
    raise HilError(f"no scenario {path_or_name!r}{registry.unknown_name_hint(path_or_name, known)}")


def load(path_or_name: str, overrides: list[str] | None = None, quick: bool = False) -> Scenario:
    """Read, override and validate a scenario file; ``quick`` applies its ``[quick]`` table
    first (the ``--set`` overrides then win over it)."""
    path = resolve(path_or_name)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise HilError(f"scenario file {path} does not exist") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise HilError(f"scenario {path}: cannot read it as a TOML file ({exc})") from None
    except tomllib.TOMLDecodeError as exc:
        raise HilError(f"{path}: not valid TOML ({exc})") from None
    if quick:
        if "quick" not in data:
            raise HilError(f"{path}: --quick needs a [quick] table of overrides in the scenario")
        apply_quick(data, str(path))
    apply_overrides(data, overrides or [])
    return validate(data, str(path))
