"""Two-tendon planar continuum robot with insertion and rotation stages (Sec. 3.2.2.1).

Pure plant model: the state is an explicit, immutable ``RobotState``; ``step`` returns a
new one. Actuators q = [insertion_mm, rotation_rad, tendon_mm] slew towards the command at
a bounded speed and are clamped to their limits. Body shape is the CC arc of Eq. 3.9.

The state type and actuator slewing are shared with ``pneumatic_3ch`` (``state.py``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics.state import (
    AdvanceCheck,
    RobotState,
    check_limits,
    frozen,
    read_only,
    reuse_or_new,
    slew_actuators,
    slew_advance,
    value_key,
)
from hil import kinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class TendonPlanarParams:
    """Parameters of the two-tendon robot (mm, rad, s)."""

    length_mm: float = 65.0
    """Bendable length L (mm); 65 mm as simulated in Sec. 3.3.1."""
    tendon_spacing_mm: float = 2.0
    """Distance dR between the two tendons (mm), Eq. 3.9 (assumed; not given in thesis)."""
    lower_limits: tuple[float, float, float] = (-20.0, -np.pi, -3.0)
    """Lower limits of [insertion_mm, rotation_rad, tendon_mm]; insertion 0 is the start
    position of the stage, which can retract as well as advance."""
    upper_limits: tuple[float, float, float] = (30.0, np.pi, 3.0)
    """Upper limits of [insertion_mm, rotation_rad, tendon_mm] (+-3 mm ~ +-86 deg bend)."""
    max_actuator_speed: tuple[float, float, float] = (10.0, 1.0, 2.0)
    """Slew rate per actuator per second: (mm/s, rad/s, mm/s)."""

    def __post_init__(self) -> None:
        if not self.length_mm > 0:
            raise ValueError(f"length_mm must be > 0, got {self.length_mm}")
        if not self.tendon_spacing_mm > 0:
            raise ValueError(f"tendon_spacing_mm must be > 0, got {self.tendon_spacing_mm}")
        check_limits("TendonPlanarParams", self.lower_limits, self.upper_limits, 3)
        if len(self.max_actuator_speed) != 3 or min(self.max_actuator_speed) < 0:
            raise ValueError(
                f"max_actuator_speed must be 3 values >= 0, got {self.max_actuator_speed}"
            )


class TendonPlanarRobot:
    """Two-tendon robot plant: q = [insertion_mm, rotation_rad, tendon_mm]."""

    actuator_names: tuple[str, ...] = ("insertion_mm", "rotation_rad", "tendon_mm")

    def __init__(self, params: TendonPlanarParams) -> None:
        self.params = params
        self._check = AdvanceCheck(3)
        self._one_step: tuple[float, tuple[float, ...]] = (math.nan, ())
        self._outputs: tuple[Any, tuple[float, ...], dict[Any, FloatArray]] | None = None
        """(last state, its actuator key, outputs by name) while the actuators hold."""

    def actuator_limits(self) -> tuple[FloatArray, FloatArray]:
        """(lower (3,), upper (3,)) actuator limits."""
        return frozen(self.params.lower_limits), frozen(self.params.upper_limits)

    def initial_state(self) -> RobotState:
        """Straight robot: zero actuators clamped into the limits, t = 0."""
        lower, upper = self.actuator_limits()
        return RobotState(np.clip(np.zeros(3), lower, upper), 0.0)

    def step(self, state: RobotState, actuator_command: ArrayLike, dt_s: float) -> RobotState:
        """Advance dt_s seconds: slew towards the command at max_actuator_speed, clamp."""
        q = slew_actuators(
            state.actuator_position,
            actuator_command,
            dt_s,
            np.asarray(self.params.max_actuator_speed),
            self.actuator_limits(),
        )
        return RobotState(q, state.time_s + dt_s)

    def advance(self, state: RobotState, actuator_command: ArrayLike, n_steps: int,
                dt_s: float) -> RobotState:
        """``n_steps`` x ``step(state, actuator_command, dt_s)``, in closed form."""
        p = self.params
        cmd = self._check(actuator_command, n_steps, dt_s)
        if n_steps == 0:
            return state
        pos = state.actuator_position
        if n_steps == 1:  # slew_advance for one step, inline (the 1 kHz sampling case)
            dt, d = self._one_step
            if dt != dt_s:
                d = tuple(v * dt_s for v in p.max_actuator_speed)
                self._one_step = (dt_s, d)
            lo, hi = p.lower_limits, p.upper_limits
            q = pos.tolist()
            new = reuse_or_new(pos, q, [min(max(q[i] + min(max(cmd[i] - q[i], -d[i]), d[i]),
                                                lo[i]), hi[i]) for i in range(3)])
            return RobotState.trusted(actuator_position=new, time_s=state.time_s + dt_s)
        q = slew_advance(pos, cmd, n_steps, dt_s, p.max_actuator_speed,
                         p.lower_limits, p.upper_limits)
        return RobotState(read_only(q), state.time_s + n_steps * dt_s)

    def _cached(self, state: RobotState, name: Any) -> tuple[dict[Any, FloatArray], FloatArray]:
        """Outputs depend on the actuators alone: kept while their values do not change."""
        memo = self._outputs
        if memo is None or memo[0] is not state:
            key = value_key(state.actuator_position.tolist())
            memo = (state, key, memo[2] if memo is not None and memo[1] == key else {})
            self._outputs = memo
        out = memo[2]
        return out, out.get(name)  # type: ignore[return-value]

    def tip_position_mm(self, state: RobotState) -> FloatArray:
        """Tip position (3,) mm (Eq. 3.2 with Eq. 3.9)."""
        p = self.params
        out, tip = self._cached(state, "tip")
        if tip is None:
            tip = out["tip"] = _read_only(kinematics.tendon_tip_position(
                state.actuator_position, p.length_mm, p.tendon_spacing_mm))
        return tip

    def tip_rotation(self, state: RobotState) -> FloatArray:
        """Tip frame (3,3): Rz(phi) Ry(theta)."""
        p = self.params
        out, rot = self._cached(state, "rotation")
        if rot is None:
            rot = out["rotation"] = _read_only(kinematics.tendon_tip_rotation(
                state.actuator_position, p.length_mm, p.tendon_spacing_mm))
        return rot

    def jacobian(self, state: RobotState) -> FloatArray:
        """Analytic dp/dq (3,3) at the current state (Eq. 3.20)."""
        p = self.params
        return kinematics.tendon_jacobian(state.actuator_position, p.length_mm, p.tendon_spacing_mm)

    def backbone_mm(self, state: RobotState, n_points: int = 20) -> FloatArray:
        """Bendable-section backbone (n_points, 3) mm, base at [0, 0, insertion] (read-only)."""
        out, pts = self._cached(state, ("backbone", n_points))
        if pts is None:
            insertion, phi, tendon = state.actuator_position
            curvature = tendon / self.params.tendon_spacing_mm / self.params.length_mm
            pts = kinematics.cc_backbone(curvature, phi, self.params.length_mm, n_points)
            pts = out[("backbone", n_points)] = _read_only(pts + np.array([0.0, 0.0, insertion]))
        return pts


def _read_only(arr: FloatArray) -> FloatArray:
    arr.setflags(write=False)
    return arr
