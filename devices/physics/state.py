"""Explicit, immutable robot state shared by the plant models, and actuator slewing."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
S = TypeVar("S", bound="RobotState")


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

    @classmethod
    def trusted(cls: type[S], **fields: Any) -> S:
        """A state from fields that are already valid (all of them, arrays own and read-only),
        without the dataclass ``__init__`` / ``__post_init__``: the plants' per-step hot path."""
        out = object.__new__(cls)
        out.__dict__.update(fields)
        return out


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


def own_read_only(arr: object) -> bool:
    """True for a float64 array that owns its data and is read-only: its values cannot change
    (a message's array, a state's), so a result derived from it may be reused."""
    return (isinstance(arr, np.ndarray) and not arr.flags.writeable and arr.base is None
            and arr.dtype == np.float64)


class AdvanceCheck:
    """``check_advance`` that validates a command once per command object.

    A read-only array that owns its data (what an `ActuatorCommand` holds, and what the plant
    node passes while it holds a set-point) cannot change, so the floats checked for it at the
    previous call are returned again; any other command is checked every call.
    """

    __slots__ = ("n", "_command", "_floats", "_dt_s")

    def __init__(self, n: int) -> None:
        self.n = n
        self._command: object = None
        self._floats: tuple[float, ...] = ()
        self._dt_s = math.nan

    def __call__(self, command: ArrayLike, n_steps: int, dt_s: float) -> tuple[float, ...]:
        """The command as n floats (ValueError naming what is wrong, as ``check_advance``)."""
        if (command is self._command and dt_s == self._dt_s and type(n_steps) is int
                and n_steps >= 0):
            return self._floats
        cmd = tuple(check_advance(command, self.n, n_steps, dt_s))
        if own_read_only(command):
            self._command, self._floats, self._dt_s = command, cmd, dt_s
        return cmd


def check_rows(commands: ArrayLike, counts: Sequence[int], n: int, dt_s: float
               ) -> NDArray[np.float64]:
    """Validate an ``advance_rows`` call (rows of n commands, a count of steps per row);
    return the rows as an (m, n) float array (ValueError naming what is wrong)."""
    rows = np.asarray(commands, dtype=float)
    if rows.ndim != 2 or rows.shape[1] != n or len(rows) != len(counts):
        raise ValueError(f"commands must have shape ({len(counts)}, {n}), got {rows.shape}")
    if not np.isfinite(rows).all():
        raise ValueError(f"actuator_command must be finite, got rows {rows.tolist()}")
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s must be finite and >= 0, got {dt_s}")
    if any(not isinstance(c, int) or c < 0 for c in counts):
        raise ValueError(f"counts must be integers >= 0, got {list(counts)}")
    return rows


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


def slew_advance(position: FloatArray, command: Sequence[float], n_steps: int, dt_s: float,
                 max_speed: tuple[float, ...], lower: tuple[float, ...], upper: tuple[float, ...]
                 ) -> list[float]:
    """``n_steps`` successive ``slew_actuators`` with a constant command, as floats."""
    pos = position.tolist()
    return [slew_scalar(pos[i], command[i], n_steps, max_speed[i] * dt_s, lower[i], upper[i])
            for i in range(len(pos))]


def value_key(values: Sequence[float]) -> tuple[float, ...]:
    """``values`` as a cache key that also tells -0.0 from 0.0 (``==`` does not, and the sign
    of a zero can reach an output, e.g. through atan2)."""
    key = tuple(values)
    if 0.0 in key:
        return key + tuple(math.copysign(1.0, v) for v in key)
    return key


def reuse_or_new(prev: FloatArray, prev_values: list[float], values: list[float]) -> FloatArray:
    """``prev`` (own, read-only, holding ``prev_values``) when ``values`` are the same floats
    (a held actuator), else a new read-only array of ``values``."""
    if (prev_values == values and prev.base is None and not prev.flags.writeable
            and value_key(prev_values) == value_key(values)):
        return prev
    return read_only(values)


def read_only(values: list[float]) -> FloatArray:
    """A read-only float array of ``values`` (the state's actuator vector)."""
    arr = np.array(values, dtype=float)
    arr.setflags(write=False)
    return arr
