"""Scenarios: TOML schema, loading with overrides, and assembly into a graph."""

from hil.scenario.loader import load, resolve, validate
from hil.scenario.model import Scenario

__all__ = ["Scenario", "load", "resolve", "validate"]
