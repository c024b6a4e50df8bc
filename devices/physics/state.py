"""Explicit, immutable robot state shared by the plant models, and actuator slewing."""

from __future__ import annotations

import math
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
        pos = self.actuator_position
        if not (isinstance(pos, np.ndarray) and pos.dtype == np.float64
                and not pos.flags.writeable and pos.base is None):  # own read-only: share it
            object.__setattr__(self, "actuator_position", frozen(pos))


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


def check_advance(command: ArrayLike, n: int, n_steps: int, dt_s: float) -> list[float]:
    """Validate an ``advance`` call; return the command as n floats (ValueError naming it)."""
    if isinstance(command, np.ndarray) and command.dtype == np.float64 and command.shape == (n,):
        cmd = command.tolist()
    else:
        arr = np.asarray(command, dtype=float)
        if arr.shape != (n,):
            raise ValueError(f"actuator_command must have shape ({n},), got {arr.shape}")
        cmd = arr.tolist()
    if not all(math.isfinite(c) for c in cmd):
        raise ValueError(f"actuator_command must be finite, got {cmd}")
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
    if not (isinstance(n_steps, int | np.integer) and n_steps >= 0):
        raise ValueError(f"n_steps must be an integer >= 0, got {n_steps!r}")
    return cmd


def slew_scalar(pos: float, cmd: float, n_steps: int, step: float, lo: float, hi: float
                ) -> float:
    """``n_steps`` x (move ``pos`` towards ``cmd`` by at most ``step``, clamp to [lo, hi]).

    Closed form: from inside the limits the path is monotone towards the clamped command, so
    n steps of ``step`` equal one of ``n * step``. A start outside the limits takes the first
    step explicitly (it clamps), then the rest in closed form.
    """
    if n_steps <= 0:
        return pos
    if not lo <= pos <= hi:
        pos = min(max(pos + min(max(cmd - pos, -step), step), lo), hi)
        n_steps -= 1
        if n_steps == 0:
            return pos
    d = step * n_steps
    return min(max(pos + min(max(cmd - pos, -d), d), lo), hi)


def slew_advance(position: FloatArray, command: list[float], n_steps: int, dt_s: float,
                 max_speed: tuple[float, ...], lower: tuple[float, ...], upper: tuple[float, ...]
                 ) -> list[float]:
    """``n_steps`` successive ``slew_actuators`` with a constant command, as floats."""
    pos = position.tolist()
    return [slew_scalar(pos[i], command[i], n_steps, max_speed[i] * dt_s, lower[i], upper[i])
            for i in range(len(pos))]


def read_only(values: list[float]) -> FloatArray:
    """A read-only float array of ``values`` (the state's actuator vector)."""
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr
