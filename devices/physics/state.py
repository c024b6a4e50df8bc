"""Explicit, immutable robot state shared by the plant models, and actuator slewing."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def frozen(values: ArrayLike) -> FloatArray:
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class RobotState:
    """Immutable plant state."""

    actuator_position: FloatArray
    """Actuator positions (n,) in the plant's ``actuator_names`` units; read-only."""
    time_s: float = 0.0
    """Simulated time since ``initial_state`` (s)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "actuator_position", frozen(self.actuator_position))


def slew_actuators(
    position: FloatArray,
    command: ArrayLike,
    dt_s: float,
    max_speed: FloatArray,
    limits: tuple[FloatArray, FloatArray],
) -> FloatArray:
    """Move ``position`` (n,) towards ``command`` (n,) by at most max_speed*dt, then clamp."""
    cmd = np.asarray(command, dtype=float)
    if cmd.shape != position.shape:
        raise ValueError(f"actuator_command must have shape {position.shape}, got {cmd.shape}")
    if not np.all(np.isfinite(cmd)):
        raise ValueError(f"actuator_command must be finite, got {cmd.tolist()}")
    if not (np.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
    max_step = np.asarray(max_speed) * dt_s
    moved = position + np.clip(cmd - position, -max_step, max_step)
    return np.clip(moved, limits[0], limits[1])


def check_limits(name: str, lower: tuple[float, ...], upper: tuple[float, ...], n: int) -> None:
    """Raise ValueError unless lower/upper are length-n and lower <= upper."""
    if len(lower) != n or len(upper) != n:
        raise ValueError(f"{name} limits must have {n} entries, got {len(lower)}, {len(upper)}")
    if any(lo > hi for lo, hi in zip(lower, upper, strict=True)):
        raise ValueError(f"{name}: lower limits {lower} exceed upper limits {upper}")
