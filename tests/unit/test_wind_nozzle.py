"""ch6-wind's nozzle: its 6 bar jet is "almost the maximum" the robot holds (thesis §6.3.4)."""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np

SCRIPT = Path(__file__).resolve().parents[2] / "scenarios" / "data" / "place_wind_nozzle.py"


def _script() -> ModuleType:
    spec = importlib.util.spec_from_file_location("place_wind_nozzle", SCRIPT)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_scenario_s_jet_is_just_within_what_the_robot_holds() -> None:
    """The path's points nearest the nozzle (x = +10 mm, where the jet is strongest) are held
    at 6 bar with the scenario's nozzle, and not with one 10 % wider (21 % more force); the
    old 1 mm nozzle's 4 bar jet already pushed the tip off them."""
    m = _script()
    statics = m.JetStatics()
    diameter = statics.table["nozzle_diameter_mm"]
    hardest = statics.path[np.argsort(statics.path[:, 0])[-3:]]
    assert np.all(hardest[:, 0] > 9.5)
    assert max(statics.misses(diameter, 6.0, hardest)) <= m.HELD_MM
    assert max(statics.misses(1.1 * diameter, 6.0, hardest)) > 1.0
    assert max(statics.misses(1.0, 4.0, hardest)) > 1.0
