"""Three-chamber pneumatic continuum robot driven by stepper-actuated cylinders.

Pure plant model (Sec. 3.2.2.2, 3.3.2, 6.5.1). Stepper positions slew towards the command at
a bounded speed and are clamped to limits with a lower bound >= 0, so chamber lengths
l_i = l0 + elongation(steps_i) never drop below the initial length (Sec. 3.3.2). The body is
the CC arc of those chamber lengths (Eq. 3.15-3.19); a later model replaces it.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics import kinematics
from devices.physics.actuation_map import ActuationMap
from devices.physics.state import RobotState, check_limits, slew_actuators

FloatArray = NDArray[np.float64]

__all__ = ["Pneumatic3ChamberParams", "Pneumatic3ChamberRobot", "RobotState"]


@dataclass(frozen=True)
class Pneumatic3ChamberParams:
    """Parameters of the three-chamber robot (mm, rad, steps, s)."""

    length_mm: float = 90.0
    """Initial (unpressurised) chamber/backbone length l0 (mm); 90 mm as in Fig. 3.7."""
    chamber_offset_mm: float = 4.0
    """Distance d from body axis to chamber centres (mm), Eq. 3.11; ~4 mm for a 13 mm body."""
    actuation_map: ActuationMap = field(default_factory=ActuationMap)
    """Stepper steps -> chamber elongation (mm); linear Eq. 6.41 by default."""
    lower_limits: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Lower stepper limits (steps); must be >= 0 so that elongation >= 0."""
    upper_limits: tuple[float, float, float] = (1500.0, 1500.0, 1500.0)
    """Upper stepper limits (steps); 15 mm elongation with the default 100 steps/mm."""
    max_actuator_speed: tuple[float, float, float] = (1000.0, 1000.0, 1000.0)
    """Stepper slew rate per second (steps/s)."""

    def __post_init__(self) -> None:
        if not self.length_mm > 0:
            raise ValueError(f"length_mm must be > 0, got {self.length_mm}")
        if not self.chamber_offset_mm > 0:
            raise ValueError(f"chamber_offset_mm must be > 0, got {self.chamber_offset_mm}")
        if self.actuation_map.n_chambers != 3:
            raise ValueError(
                f"actuation_map must have 3 chambers, got {self.actuation_map.n_chambers}"
            )
        check_limits("Pneumatic3ChamberParams", self.lower_limits, self.upper_limits, 3)
        if min(self.lower_limits) < 0:
            raise ValueError(
                f"lower_limits must be >= 0 steps (chambers only elongate), got {self.lower_limits}"
            )
        if len(self.max_actuator_speed) != 3 or min(self.max_actuator_speed) < 0:
            raise ValueError(
                f"max_actuator_speed must be 3 values >= 0, got {self.max_actuator_speed}"
            )


class Pneumatic3ChamberRobot:
    """Three-chamber pneumatic plant; actuators are the three stepper positions (steps)."""

    actuator_names: tuple[str, ...] = ("stepper1_steps", "stepper2_steps", "stepper3_steps")

    def __init__(self, params: Pneumatic3ChamberParams) -> None:
        self.params = params

    def actuator_limits(self) -> tuple[FloatArray, FloatArray]:
        """(lower (3,), upper (3,)) stepper limits in steps."""
        lower = np.array(self.params.lower_limits, dtype=float)
        upper = np.array(self.params.upper_limits, dtype=float)
        lower.setflags(write=False)
        upper.setflags(write=False)
        return lower, upper

    def initial_state(self) -> RobotState:
        """Steppers at their lower limits (unpressurised when 0), t = 0."""
        return RobotState(self.actuator_limits()[0], 0.0)

    def step(self, state: RobotState, actuator_command: ArrayLike, dt_s: float) -> RobotState:
        """Advance dt_s seconds: slew towards the command at max_actuator_speed, clamp."""
        steps = slew_actuators(
            state.actuator_position,
            actuator_command,
            dt_s,
            np.asarray(self.params.max_actuator_speed),
            self.actuator_limits(),
        )
        return RobotState(steps, state.time_s + dt_s)

    def chamber_lengths_mm(self, state: RobotState) -> FloatArray:
        """Chamber lengths u (3,) mm = l0 + max(elongation, 0)."""
        elongation = self.params.actuation_map.elongation_mm(state.actuator_position)
        return self.params.length_mm + np.maximum(elongation, 0.0)

    def configuration(self, state: RobotState) -> tuple[float, float, float]:
        """(curvature_per_mm, phi_rad, length_mm) of the body arc, Eq. 3.15-3.19."""
        return kinematics.chamber_lengths_to_config(
            self.chamber_lengths_mm(state), self.params.chamber_offset_mm
        )

    def tip_position_mm(self, state: RobotState) -> FloatArray:
        """Tip position (3,) mm, Eq. 3.19 into Eq. 3.2."""
        return kinematics.chamber_lengths_tip_position(
            self.chamber_lengths_mm(state), self.params.chamber_offset_mm
        )

    def tip_rotation(self, state: RobotState) -> FloatArray:
        """Torsion-free tip frame (3,3) Rz(phi) Ry(theta) Rz(-phi)."""
        return kinematics.cc_tip_rotation(*self.configuration(state))

    def backbone_mm(self, state: RobotState, n_points: int = 20) -> FloatArray:
        """Backbone (n_points, 3) mm from base to tip."""
        return kinematics.cc_backbone(*self.configuration(state), n_points)
