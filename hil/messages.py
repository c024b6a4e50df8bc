"""Typed, timestamped, immutable messages: the only things graph nodes exchange.

Every message carries ``t_sample_s`` (simulated or wall time at which the physics / device was
sampled) and ``t_arrival_s`` (when it reached the consumer, after link latency). Array fields are
made read-only on construction so a message can be shared between consumers without copies.
Units are in the field names (``position_mm``, ``wavelength_nm``).

This module holds the messages shared across layers: the plant's ground truth, actuator commands
and states, targets, pose estimates and tissue contact. A device family's own readings live in
that family (``devices/<family>/messages.py``, importing only this module), so estimators and
controllers can read them without importing the family's emulator or driver.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def frozen_array(values: Any, shape: tuple[int, ...] | None = None) -> FloatArray:
    """Return a read-only float64 copy of ``values``, optionally checking its shape."""
    arr = np.array(values, dtype=np.float64)
    if shape is not None and arr.shape != shape:
        raise ValueError(f"expected an array of shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@functools.cache
def _field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(cls))


@dataclass(frozen=True, kw_only=True, eq=False)
class Message:
    """Base of every message: when it was sampled and when it arrived (seconds)."""

    t_sample_s: float
    t_arrival_s: float = math.nan

    #: Fields left out of trace columns (e.g. images).
    trace_exclude: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        for name in _field_names(type(self)):
            value = getattr(self, name)
            if isinstance(value, np.ndarray) and value.flags.writeable:
                value = value.copy()
                value.setflags(write=False)
                object.__setattr__(self, name, value)

    def arrived(self, t_arrival_s: float) -> Message:
        """A copy stamped with its arrival time (fields are immutable, so a shallow copy)."""
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        object.__setattr__(new, "t_arrival_s", t_arrival_s)
        return new

    def columns(self, prefix: str) -> dict[str, float]:
        """Flatten numeric fields into trace columns ``prefix.field[i]`` (row-major)."""
        out: dict[str, float] = {}
        for name in traced_fields(type(self)):
            value = self.__dict__[name]
            if isinstance(value, np.ndarray):
                if value.dtype.kind in "fiub":
                    names = _element_keys(prefix, name, value.size)
                    out.update(zip(names, value.reshape(-1).tolist(), strict=True))
            elif isinstance(value, bool | int | float | np.floating | np.integer):
                out[f"{prefix}.{name}"] = float(value)
        return out


@functools.cache
def traced_fields(cls: type[Message]) -> tuple[str, ...]:
    """The fields of a message type that become trace columns, in declaration order."""
    return tuple(n for n in _field_names(cls) if n not in cls.trace_exclude)


@functools.cache
def _element_keys(prefix: str, name: str, size: int) -> tuple[str, ...]:
    """``prefix.name[0]`` ... ``prefix.name[size-1]`` (cached: the trace asks every row)."""
    return tuple(f"{prefix}.{name}[{i}]" for i in range(size))


@dataclass(frozen=True, kw_only=True, eq=False)
class TipPose(Message):
    """Pose of the robot tip in the robot base frame: position (3,) mm, rotation (3, 3)."""

    position_mm: FloatArray
    rotation: FloatArray = field(default_factory=lambda: frozen_array(np.eye(3)))


@dataclass(frozen=True, kw_only=True, eq=False)
class PoseEstimate(TipPose):
    """A tip pose estimated by an estimator or fuser, with a 3x3 position covariance (mm^2)."""

    position_cov_mm2: FloatArray = field(
        default_factory=lambda: frozen_array(np.full((3, 3), np.nan))
    )


@dataclass(frozen=True, kw_only=True, eq=False)
class PlantState(Message):
    """Ground truth from the physics: actuator positions, tip pose and backbone points.

    Emulators sample this to synthesise their sensor data; it never reaches a controller except
    through a device or an explicit ``feedback = "ground_truth"`` in the scenario.
    """

    actuator_position: FloatArray
    tip_position_mm: FloatArray
    tip_rotation: FloatArray
    backbone_mm: FloatArray
    trace_exclude: ClassVar[tuple[str, ...]] = ("backbone_mm",)


@dataclass(frozen=True, kw_only=True, eq=False)
class ActuatorCommand(Message):
    """Set-points for the actuators, in the plant's actuator units (see the plant's names)."""

    position: FloatArray


@dataclass(frozen=True, kw_only=True, eq=False)
class ActuatorState(Message):
    """Measured actuator positions as reported by the drives."""

    position: FloatArray
    velocity: FloatArray


@dataclass(frozen=True, kw_only=True, eq=False)
class ActuatorTrack(Message):
    """Actuator positions over time, from a device that moves them on a fixed tick grid.

    Row ``i`` of ``position`` (m, n_actuators; plant units) holds from motion tick
    ``ticks[i]`` (at ``ticks[i] * tick_ns`` ns) until the tick of the next row. The emulated
    drives offer this as a sampled output, so that a lazily stepped plant can follow the rotors
    tick by tick without a message per tick; it covers the ticks since the previous read (and
    the row in force then), so it has one reader: the plant.
    """

    tick_ns: int
    ticks: NDArray[np.int64]
    position: FloatArray
    trace_exclude: ClassVar[tuple[str, ...]] = ("ticks", "position")


@dataclass(frozen=True, kw_only=True, eq=False)
class Target(Message):
    """The current reference point (mm) with its index on the path and the path cycle number."""

    position_mm: FloatArray
    index: int
    cycle: int


@dataclass(frozen=True, kw_only=True, eq=False)
class TissueContact(Message):
    """Tip-tissue contact from the phantom: force (N), indentation (mm), impedance (Ω).

    Shared, not a family's: the catheter plant (``devices.physics``) emits it, and the
    ablation logic in ``controllers`` reads it, which may not import ``devices.physics``.
    """

    in_contact: bool
    force_n: float
    indentation_mm: float
    impedance_ohm: float


@dataclass(frozen=True, kw_only=True, eq=False)
class FusedPose(PoseEstimate):
    """A fuser's tip pose: ``dead_reckoning_s`` is how long since the newest absolute
    measurement it used was sampled (s; inf before the first), so a consumer can see when the
    estimate rests on motion alone."""

    dead_reckoning_s: float = math.inf


@dataclass(frozen=True, kw_only=True, eq=False)
class Event(Message):
    """Something worth a line in the log: loss of track, a rejected measurement, a fault.

    ``kind`` is a short machine-readable tag (``"rejected"``, ``"lost_track"``), ``source`` the
    component or sensor it concerns, ``text`` a human-readable sentence."""

    kind: str
    source: str
    text: str
