"""The open-loop ``scripted`` controller: interpolation, hold, limits, rate bound, clear errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controllers.scripted import ScriptedNode, ScriptedParams
from hil.errors import HilError
from hil.run import run_scenario
from hil.scenario.loader import load

SCENARIO = """name = "scripted"
seed = 1
duration_s = 4.0

[plant]
type = "ep_catheter"
phantom_enabled = false

[controller]
type = "scripted"
{controller}

[reference]
path = "circle"
"""


def _node(**kw: object) -> ScriptedNode:
    return ScriptedNode("c", ScriptedParams(**kw), np.zeros(2), np.array([-1.0, -1.0]),  # type: ignore[arg-type]
                        np.array([1.0, 1.0]))


def test_setpoints_interpolate_hold_and_start_from_the_initial_position() -> None:
    node = _node(waypoints=((1.0, 0.0, 0.0), (2.0, 0.5, -0.5)))
    assert list(node.setpoint(0.5)) == [0.0, 0.0]
    assert list(node.setpoint(1.5)) == pytest.approx([0.25, -0.25])
    assert list(node.setpoint(9.0)) == [0.5, -0.5]
    hold = _node(waypoints=((1.0, 0.0, 0.0), (2.0, 0.5, -0.5)), interpolation="hold")
    assert list(hold.setpoint(1.9)) == [0.0, 0.0]


def test_bad_tables_are_refused() -> None:
    with pytest.raises(ValueError, match="increase"):
        ScriptedParams(waypoints=((1.0, 0.0), (1.0, 1.0)))
    with pytest.raises(ValueError, match="same length"):
        ScriptedParams(waypoints=((1.0, 0.0), (2.0, 1.0, 2.0)))


def test_commands_are_clipped_and_rate_bounded(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(controller="waypoints = [[1.0, 0.0, 0.0, 0.0], "
                                    "[1.1, 9.0, 0.0, 20.0]]\nmax_step = [0.05, 0.1, 1.0]"))
    result = run_scenario(load(path))
    knob = result.table["cmd.position[0]"]
    insertion = result.table["cmd.position[2]"]
    assert np.max(np.abs(np.diff(knob))) <= 0.05 + 1e-12
    assert np.max(np.abs(np.diff(insertion))) <= 1.0 + 1e-12
    assert insertion[-1] == pytest.approx(20.0)
    assert knob[-1] < 9.0  # clipped to the knob's limit


def test_wrong_row_width_names_the_actuators(tmp_path: Path) -> None:
    path = tmp_path / "s.toml"
    path.write_text(SCENARIO.format(controller="waypoints = [[1.0, 0.0]]"))
    with pytest.raises(HilError, match="knob_rad"):
        run_scenario(load(path))
