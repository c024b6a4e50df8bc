"""Checks shared by the closed-loop scenario tests."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import pytest

StepperCheck = Callable[[Mapping[str, Any], float, float, float], None]


def _check_steppers(table: Mapping[str, Any], max_step: float, upper: float,
                    speed_steps_s: float) -> None:
    """A loop through CiA 402 drives keeps the steppers' limits and rates.

    Each command is within ``max_step`` (steps) of the position the drives reported at that
    trace row (the one the controller stepped from) and within [0, ``upper``]; the reported
    rotors move at most ``speed_steps_s`` (the profile velocity) between rows.
    """
    cmd = np.column_stack([table[f"cmd.position[{i}]"] for i in range(3)])
    pos = np.column_stack([table[f"dev.drives.state.position[{i}]"] for i in range(3)])
    t = np.asarray(table["dev.drives.state.t_sample_s"], dtype=float)
    ok = np.all(np.isfinite(pos), axis=1) & np.all(np.isfinite(cmd), axis=1)
    assert ok.sum() > 10, "no drive state in the trace"
    cmd, pos, t = cmd[ok], pos[ok], t[ok]
    assert np.all((cmd >= 0.0) & (cmd <= upper))
    assert np.all(np.abs(cmd - pos) <= max_step + 1e-9)
    dt = np.diff(t)
    moved = np.abs(np.diff(pos, axis=0)).max(axis=1)
    assert np.all(moved <= speed_steps_s * dt + 1.0)  # + 1: whole steps


@pytest.fixture
def stepper_limits() -> StepperCheck:
    return _check_steppers
