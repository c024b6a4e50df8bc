"""Stepper motor + lead-screw syringe: a trapezoidal profile generator and a loaded rotor.

Units: positions in steps (one step = one microstep at the drive's resolution), velocities in
steps/s, accelerations in steps/s^2, forces in N, pressures in kPa, volumes in mm^3.

* `profile_step` is the drive's profile generator (CiA 402 profile-position mode): it moves the
  demand position towards a target without exceeding the profile velocity, acceleration and
  deceleration (objects 0x6081, 0x6083, 0x6084).
* `rotor_step` is the motor: an open-loop stepper follows the demand with a lag that grows with
  the load fraction (load torque / holding torque) and stalls (stops following) at or above 1,
  so the following error grows under load until the drive faults. Positions are reported in
  whole steps (step resolution).
* The syringe maps steps to plunger travel and displaced volume, and chamber pressure back to a
  load fraction. The chamber side (pressure from volume) belongs to the plant: the thesis
  drives each chamber's volume with a pneumatic cylinder actuated by a stepper (§4.3.1) and
  models elongation as linear in stepper position (Eq. 6.41), noting it is not (§6.6).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: The profile lands on the target once within this many steps (step resolution).
SNAP_STEPS = 0.5


@dataclass(frozen=True)
class ProfileState:
    """Profile generator state: demand position (steps) and demand velocity (steps/s)."""

    position_steps: float = 0.0
    velocity_steps_s: float = 0.0


def profile_step(state: ProfileState, target_steps: float, v_max_steps_s: float,
                 accel_steps_s2: float, decel_steps_s2: float, dt_s: float) -> ProfileState:
    """Advance the trapezoidal profile by ``dt_s`` towards ``target_steps``.

    Accelerates at ``accel`` up to ``v_max``, and brakes at ``decel`` so that it stops on the
    target (the braking distance v^2 / (2 decel) is checked every step). Lands exactly on the
    target once within half a step at braking speed (the drive counts whole steps).
    """
    if dt_s <= 0:
        return state
    x, v = profile_advance(state.position_steps, state.velocity_steps_s, target_steps,
                           max(float(v_max_steps_s), 0.0), max(float(accel_steps_s2), 1e-9),
                           max(float(decel_steps_s2), 1e-9), dt_s)
    return ProfileState(x, v)


def profile_advance(x: float, v: float, target_steps: float, v_max: float, a: float, d: float,
                    dt_s: float) -> tuple[float, float]:
    """`profile_step` on plain floats (the drive's 1 kHz hot path): (position, velocity).

    ``v_max`` >= 0, ``a`` and ``d`` > 0 (already clamped) and ``dt_s`` > 0.
    """
    err = target_steps - x
    direction = 1.0 if err > 0 else -1.0 if err < 0 else 0.0
    if direction == 0.0 and abs(v) < 1e-9:
        return target_steps, 0.0
    # Speed we may have now and still stop on the target (v^2 = 2 d s).
    v_stop = math.sqrt(2.0 * d * abs(err))
    if v * direction < 0:  # moving away from the target: brake first
        v_new = v + direction * d * dt_s
    else:
        speed = abs(v)
        wanted = min(v_max, v_stop)
        speed = min(speed + a * dt_s, wanted) if speed < wanted else max(speed - d * dt_s, wanted)
        v_new = direction * speed
    x_new = x + 0.5 * (v + v_new) * dt_s
    rest = (target_steps - x_new) * direction
    if abs(rest) <= SNAP_STEPS and abs(v_new) <= math.sqrt(2.0 * d * SNAP_STEPS) + d * dt_s:
        return target_steps, 0.0  # within half a step at braking speed: arrived
    return x_new, v_new


def brake_step(state: ProfileState, decel_steps_s2: float, dt_s: float) -> ProfileState:
    """Decelerate to standstill at ``decel`` (halt, quick stop, fault reaction)."""
    x, v = brake_advance(state.position_steps, state.velocity_steps_s,
                         max(float(decel_steps_s2), 1e-9), dt_s)
    return ProfileState(x, v)


def brake_advance(x: float, v: float, d: float, dt_s: float) -> tuple[float, float]:
    """`brake_step` on plain floats, ``d`` > 0 already clamped: (position, velocity)."""
    dv = d * dt_s
    v_new = 0.0 if abs(v) <= dv else v - math.copysign(dv, v)
    return x + 0.5 * (v + v_new) * dt_s, v_new


@dataclass(frozen=True)
class StepperParams:
    """Rotor figures: lag time constant at no load (s); stall at load fraction >= 1."""

    lag_time_constant_s: float = 0.002


def rotor_step(actual_steps: float, demand_steps: float, load_fraction: float, dt_s: float,
               params: StepperParams = StepperParams()) -> float:
    """Rotor position after ``dt_s``: first-order lag tau = tau0 / (1 - load); stalled at >= 1.

    Open-loop steppers follow the demand exactly at no load; the lag (and so the following
    error at constant speed, about v * tau) grows as the load approaches the holding torque.
    """
    if load_fraction >= 1.0:
        return actual_steps  # pulled out of step: the rotor stops while the demand runs on
    return actual_steps + rotor_alpha(load_fraction, dt_s, params) * (demand_steps - actual_steps)


def rotor_alpha(load_fraction: float, dt_s: float,
                params: StepperParams = StepperParams()) -> float:
    """Fraction of the following error the rotor closes in ``dt_s`` (0 when stalled, load >= 1).

    ``rotor_step`` is ``actual + rotor_alpha(...) * (demand - actual)``; the drive caches it.
    """
    if load_fraction >= 1.0:
        return 0.0
    tau = params.lag_time_constant_s / max(1.0 - max(load_fraction, 0.0), 1e-6)
    return 1.0 - math.exp(-dt_s / tau) if tau > 0 else 1.0


def quantize_steps(position_steps: float) -> int:
    """Step resolution: the drive counts whole steps."""
    return int(math.floor(position_steps + 0.5))


@dataclass(frozen=True)
class SyringeParams:
    """A lead-screw syringe pump: steps per revolution, lead (mm/rev), bore (mm), torque (N m)."""

    steps_per_rev: float = 3200.0  # 200 full steps x 16 microsteps
    lead_mm: float = 2.0
    bore_mm: float = 14.5  # 10 ml syringe
    holding_torque_nm: float = 0.5
    screw_efficiency: float = 0.4


def plunger_travel_mm(steps: float, p: SyringeParams = SyringeParams()) -> float:
    """Plunger travel (mm) for ``steps``."""
    return steps / p.steps_per_rev * p.lead_mm


def displaced_volume_mm3(steps: float, p: SyringeParams = SyringeParams()) -> float:
    """Volume (mm^3) pushed out of the syringe by ``steps``."""
    return math.pi * (p.bore_mm / 2.0) ** 2 * plunger_travel_mm(steps, p)


def load_fraction(pressure_kpa: float, p: SyringeParams = SyringeParams()) -> float:
    """Motor load / holding torque for a gauge pressure on the plunger.

    Force F = P A; screw torque T = F lead / (2 pi eta).
    """
    force_n = pressure_kpa * 1e3 * math.pi * (p.bore_mm * 1e-3 / 2.0) ** 2
    torque_nm = force_n * p.lead_mm * 1e-3 / (2.0 * math.pi * p.screw_efficiency)
    return abs(torque_nm) / p.holding_torque_nm
