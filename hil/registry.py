"""Find components by name through entry points (``continuum_hil.<kind>``), python-can style.

A new device family, plant or controller registers itself in its own distribution's
``pyproject.toml``; the core never imports it by module path.
"""

from __future__ import annotations

import difflib
from functools import cache
from importlib.metadata import EntryPoint, entry_points
from typing import Any

from hil.errors import HilError

GROUP_PREFIX = "continuum_hil."
#: The kinds a scenario or the CLI can name, with what `hil list` calls them.
KINDS: dict[str, str] = {
    "plants": "plants",
    "devices": "devices (emulator + driver)",
    "estimators": "estimators",
    "fusers": "fusers",
    "controllers": "controllers",
    "tasks": "tasks (what the controller pursues, with their metrics)",
    "links": "link schemes",
}


@cache
def _entry_points(kind: str) -> dict[str, EntryPoint]:
    return {ep.name: ep for ep in entry_points(group=GROUP_PREFIX + kind)}


def entry_point(kind: str, name: str) -> EntryPoint:
    """The entry point registered as ``name`` of ``kind`` (not loaded)."""
    eps = _entry_points(kind)
    if name not in eps:
        raise HilError(f"unknown {kind[:-1]} {name!r}{unknown_name_hint(name, sorted(eps))}")
    return eps[name]


def names(kind: str) -> list[str]:
    """Registered names of one kind, sorted."""
    return sorted(_entry_points(kind))


def unknown_name_hint(name: str, known: list[str]) -> str:
    """'did you mean ...' plus the list of known names."""
    close = difflib.get_close_matches(name, known, n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    return f"{hint}; known: {', '.join(known) or 'none'}"


def load(kind: str, name: str, what: str | None = None) -> Any:
    """Load the object registered as ``name`` of ``kind``; HilError with the known names."""
    eps = _entry_points(kind)
    if name not in eps:
        label = what or f"{kind[:-1]} type"
        raise HilError(f"unknown {label} {name!r}{unknown_name_hint(name, sorted(eps))}")
    try:
        return eps[name].load()
    except ImportError as exc:
        raise HilError(f"{kind[:-1]} {name!r} is registered but cannot be imported: {exc}") from exc


def describe(kind: str, name: str) -> str:
    """First docstring line of a registered component (loads it)."""
    obj = load(kind, name)
    doc = (getattr(obj, "__doc__", None) or "").strip().splitlines()
    return doc[0] if doc else ""
