"""Scheduled disturbances of the soft robot and the catheter, evaluated at a time (pure).

Kinds (scenario ``[[disturbances]]`` with ``kind``, ``start_s``, ``end_s`` and parameters):

* ``tip_mass`` — extra tip mass (g): ``mass_g`` reached from ``from_g`` over ``ramp_s`` after
  ``start_s``, removed at ``end_s``. The water balloon of §4.3.3.4 is 6 g throughout plus water
  filled at a set rate (a ramp; 6 -> 21 g in total).
* ``push`` — a tip force ``force_n`` [fx, fy, fz] (N, base frame), ramped in over ``ramp_s``
  (the hand push of §4.3.3.2).
* ``air_jet`` — a nozzle at ``nozzle_mm`` blowing along ``axis``; supply pressure ramps from
  ``from_bar`` to ``to_bar`` over ``ramp_s`` starting ``ramp_at_s`` after ``start_s`` (§6.3.4:
  4 bar, raised to 6 bar in 0.5 s mid-cycle). The force on the tip follows a free round jet: the
  momentum flux ``2 p A_nozzle`` spreads in a cone (``spread_deg``); the tip intercepts the part
  of it hitting its frontal area, along the line from the nozzle to the tip — so magnitude and
  direction change as the robot moves through the jet. ``nozzle_diameter_mm`` sets the flux
  (default 1 mm); ch6-wind's 0.41 mm is sized by ``scenarios/data/place_wind_nozzle.py``.
* ``stiffness_drift`` — material fatigue: the body stiffness falls linearly by ``drop`` (fraction)
  between ``start_s`` and ``end_s`` and stays there.
* ``pulsatile_flow`` — catheter only: the tip is pushed periodically at ``heart_rate_bpm`` with
  amplitude ``amplitude_mm`` along ``direction`` (§5.7.7); see ``pulse_displacement_mm``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.errors import HilError

FloatArray = NDArray[np.float64]

# kind -> {parameter: default}; a parameter missing here is a scenario error
KINDS: dict[str, dict[str, Any]] = {
    "tip_mass": {"mass_g": 0.0, "from_g": None, "ramp_s": 0.0},
    "push": {"force_n": (0.0, 0.0, 0.0), "ramp_s": 0.0},
    "air_jet": {"nozzle_mm": (50.0, 0.0, 90.0), "axis": (-1.0, 0.0, 0.0), "from_bar": 4.0,
                "to_bar": 6.0, "ramp_at_s": 0.0, "ramp_s": 0.5, "nozzle_diameter_mm": 1.0,
                "spread_deg": 12.0, "frontal_area_mm2": 130.0},
    "stiffness_drift": {"drop": 0.05},
    "pulsatile_flow": {"heart_rate_bpm": 75.0, "amplitude_mm": 1.0,
                       "direction": (1.0, 0.0, 0.0)},
}
#: Parameters that are physical magnitudes, >= 0 (a negative mass or ramp would run silently).
NON_NEGATIVE = ("mass_g", "from_g", "ramp_s", "ramp_at_s", "from_bar", "to_bar",
                "nozzle_diameter_mm", "frontal_area_mm2", "heart_rate_bpm")
SOFT_ROBOT_KINDS = ("tip_mass", "push", "air_jet", "stiffness_drift")
#: Kinds whose load depends on where the tip is (the plant solves them to a consistent tip).
TIP_DEPENDENT_KINDS = ("air_jet",)
CATHETER_KINDS = ("push", "pulsatile_flow")


class DisturbanceError(HilError):
    """A disturbance table has an unknown or ill-typed parameter."""


@dataclass(frozen=True)
class Event:
    """One validated disturbance: kind, active window and its parameters (defaults filled)."""

    kind: str
    start_s: float
    end_s: float
    params: Mapping[str, Any]

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s

    def ramp(self, t_s: float, delay_s: float = 0.0) -> float:
        """0 -> 1 over ``ramp_s`` starting ``delay_s`` after start_s."""
        ramp = float(self.params.get("ramp_s", 0.0))
        x = t_s - self.start_s - delay_s
        if x < 0:
            return 0.0
        return 1.0 if ramp <= 0 else min(x / ramp, 1.0)


def _vector(kind: str, key: str, value: Any) -> tuple[float, float, float]:
    try:
        vec = tuple(float(v) for v in value)
    except (TypeError, ValueError):  # not a list, or a string ("big" -> 'b')
        vec = ()
    if len(vec) != 3 or not all(math.isfinite(v) for v in vec):
        raise DisturbanceError(f"disturbance {kind!r}: {key} must be 3 numbers, got {value!r}")
    return vec  # type: ignore[return-value]


def parse(disturbances: Mapping[str, Sequence[Any]], allowed: Sequence[str]) -> list[Event]:
    """Validate the scenario's disturbances of the ``allowed`` kinds (others are ignored)."""
    events = []
    for kind in allowed:
        defaults = KINDS[kind]
        for d in disturbances.get(kind, []):
            params: dict[str, Any] = dict(defaults)
            for key, value in d.params.items():
                if key not in defaults:
                    raise DisturbanceError(
                        f"disturbance {kind!r} (start_s = {d.start_s}): unknown parameter "
                        f"{key!r}; known: {', '.join(defaults)}")
                default = defaults[key]
                if isinstance(default, tuple):
                    params[key] = _vector(kind, key, value)
                elif isinstance(value, bool) or not isinstance(value, int | float):
                    raise DisturbanceError(f"disturbance {kind!r}: {key} must be a number, "
                                           f"got {value!r}")
                elif key in NON_NEGATIVE and value < 0:
                    raise DisturbanceError(f"disturbance {kind!r} (start_s = {d.start_s}): "
                                           f"{key} must be >= 0, got {value!r}")
                else:
                    params[key] = float(value)
            events.append(Event(kind, float(d.start_s), float(d.end_s), params))
    return events


@dataclass(frozen=True)
class SoftRobotLoads:
    """Loads on the soft robot at one instant."""

    tip_mass_g: float
    tip_force_n: FloatArray
    stiffness_scale: float


def soft_robot_loads(events: Sequence[Event], t_s: float, tip_mm: FloatArray) -> SoftRobotLoads:
    """Sum the active events at time ``t_s`` for a tip at ``tip_mm`` (3,) (base frame)."""
    mass, force, scale = 0.0, np.zeros(3), 1.0
    for ev in events:
        p = ev.params
        if ev.kind == "stiffness_drift":
            if t_s >= ev.start_s:
                span = ev.end_s - ev.start_s
                frac = 1.0 if not math.isfinite(span) or span <= 0 else min(
                    (t_s - ev.start_s) / span, 1.0)
                scale *= 1.0 - p["drop"] * frac
            continue
        if not ev.active(t_s):
            continue
        if ev.kind == "tip_mass":
            start = p["mass_g"] if p["from_g"] is None else p["from_g"]
            mass += start + (p["mass_g"] - start) * ev.ramp(t_s)
        elif ev.kind == "push":
            force = force + np.asarray(p["force_n"]) * ev.ramp(t_s)
        elif ev.kind == "air_jet":
            force = force + air_jet_force_n(ev, t_s, tip_mm)
    return SoftRobotLoads(mass, force, scale)


def air_jet_force_n(ev: Event, t_s: float, tip_mm: FloatArray) -> FloatArray:
    """Force (3,) N of the air jet on a tip at ``tip_mm``: free round-jet momentum flux."""
    p = ev.params
    bar = p["from_bar"] + (p["to_bar"] - p["from_bar"]) * ev.ramp(t_s, p["ramp_at_s"])
    area = math.pi * p["nozzle_diameter_mm"] ** 2 / 4
    flux_n = 2.0 * bar * 0.1 * area  # 1 bar = 0.1 N/mm^2; momentum flux ~ 2 p A
    axis = np.asarray(p["axis"], dtype=float)
    axis = axis / np.linalg.norm(axis)
    rel = np.asarray(tip_mm, dtype=float) - np.asarray(p["nozzle_mm"], dtype=float)
    along = float(rel @ axis)
    if along <= 0:
        return np.zeros(3)
    radius = max(along * math.tan(math.radians(p["spread_deg"])), 1e-9)
    off_axis = float(np.linalg.norm(rel - along * axis))
    # Gaussian jet profile of width `radius`; fraction of the flux on the frontal area
    density = math.exp(-((off_axis / radius) ** 2)) / (math.pi * radius**2)
    share = min(1.0, p["frontal_area_mm2"] * density)
    return flux_n * share * rel / np.linalg.norm(rel)


def pulse_displacement_mm(events: Sequence[Event], t_s: float) -> FloatArray:
    """Tip displacement (3,) mm by pulsatile flow: a systolic bump per heartbeat (§5.7.7).

    One beat of period T = 60/bpm: sin^2 over the first 40 % (systole), then rest, so the peak
    displacement is ``amplitude_mm`` along ``direction``.
    """
    out = np.zeros(3)
    for ev in events:
        if ev.kind != "pulsatile_flow" or not ev.active(t_s):
            continue
        p = ev.params
        period = 60.0 / p["heart_rate_bpm"]
        phase = ((t_s - ev.start_s) % period) / period
        bump = math.sin(math.pi * phase / 0.4) ** 2 if phase < 0.4 else 0.0
        d = np.asarray(p["direction"], dtype=float)
        out = out + p["amplitude_mm"] * bump * d / np.linalg.norm(d)
    return out
