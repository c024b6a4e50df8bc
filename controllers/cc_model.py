"""CC model-based controller: Jacobian pseudo-inverse with a null-space term (Eq. 6.39-6.40).

Each control step (triggered by a new target):

    dp*     = p_target - p_feedback
    du      = J+ dp* + (I - J+ J) beta (u0 - u_k)          (Eq. 3.22, 6.39)
    u_{k+1} = u_k + Kp du                                   (Eq. 6.40)

u_k is the last command, or the drives' measured positions when an ``actuator_state`` input
is connected (emulated or real CiA 402 drives).

then the per-step change is bounded by ``max_step`` (the stepper speed bounds the actuation per
step) and u is clamped to the actuator limits. J is the analytic CC Jacobian at u_k.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from hil.cc_models import (
    CATHETER_ACTUATORS,
    CatheterCCModel,
    ChamberCCModel,
    KinematicModel,
    TendonCCModel,
)
from hil.components import AssemblyContext, Controller
from hil.errors import HilError
from hil.messages import ActuatorCommand, ActuatorState, Target, TipPose
from hil.node import Context, Node

#: The actuator space each CC model is written in (the plant's ``actuator_names``).
MODEL_ACTUATORS = {
    "tendon_planar": ("insertion_mm", "rotation_rad", "tendon_mm"),
    "pneumatic_3ch": ("stepper1_steps", "stepper2_steps", "stepper3_steps"),
    "catheter_cc": CATHETER_ACTUATORS,
}
#: Actuator spaces of our plants; a plant named otherwise (e.g. an FMU's inputs) is trusted.
KNOWN_SPACES = set(MODEL_ACTUATORS.values())


@dataclass(frozen=True)
class CCModelParams:
    """Scenario table of the CC model-based controller."""

    model: Literal["tendon_planar", "pneumatic_3ch", "catheter_cc"] = "tendon_planar"
    """Which CC model the controller believes (in the plant's actuator units); ``catheter_cc``
    is the EP catheter of §5.4.2.1 (Eq. 5.1-5.2, 5.11-5.12)."""
    kp: float = 1.0
    """Proportional gain Kp of Eq. 6.40 (the thesis tunes 0.04-0.10 on the real robot)."""
    beta: float = 0.1
    """Null-space gain beta of Eq. 6.39, pulling u towards its initial value u0."""
    length_mm: float = 65.0
    """Bendable length the model assumes (mm) (the catheter's datasheet: 63.4 mm)."""
    tendon_spacing_mm: float = 2.0
    """Tendon spacing dR (mm), tendon and catheter models."""
    cam_radius_mm: float = 5.0
    """Knob cam radius r_cam (mm) of Eq. 5.12, catheter model only (nominal)."""
    tip_length_mm: float = 14.0
    """Rigid distal tip d0 (mm) of Eq. 5.2, catheter model only (nominal)."""
    torsion_k: float = 1.0
    """Torsional transmission K (theta_r = K alpha), catheter model only (~1 in PTFE)."""
    chamber_offset_mm: float = 4.0
    """Chamber offset d (mm), pneumatic model only."""
    steps_per_mm: tuple[float, float, float] = (100.0, 100.0, 100.0)
    """Linear stepper map alpha of Eq. 6.41 (steps/mm), pneumatic model only."""
    max_step: tuple[float, ...] = ()
    """Largest change of each actuator per control step (actuator units); empty = unbounded."""

    def __post_init__(self) -> None:
        if not self.kp > 0:
            raise ValueError(f"kp must be > 0, got {self.kp}")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")
        if any(s <= 0 for s in self.max_step):
            raise ValueError(f"max_step values must be > 0, got {self.max_step}")
        self.kinematic_model()  # its own checks (lengths > 0)

    def kinematic_model(self) -> KinematicModel:
        if self.model == "tendon_planar":
            return TendonCCModel(self.length_mm, self.tendon_spacing_mm)
        if self.model == "catheter_cc":
            return CatheterCCModel(self.length_mm, self.tip_length_mm, self.cam_radius_mm,
                                   self.tendon_spacing_mm, self.torsion_k)
        return ChamberCCModel(self.length_mm, self.chamber_offset_mm, self.steps_per_mm)


def cc_step(model: KinematicModel, u: np.ndarray, p_feedback: np.ndarray, p_target: np.ndarray,
            u0: np.ndarray, kp: float, beta: float) -> np.ndarray:
    """One step of Eq. 6.39-6.40 before limits: the next actuator command (n,)."""
    jac = model.jacobian(u)
    j_pinv = np.linalg.pinv(jac)
    null = np.eye(len(u)) - j_pinv @ jac
    du = j_pinv @ (p_target - p_feedback) + null @ (beta * (u0 - u))
    return u + kp * du


def bounded_step(u: np.ndarray, u_next: np.ndarray, max_step: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> np.ndarray:
    """``u_next`` moved at most ``max_step`` per actuator from ``u`` (the steppers' speed over
    one control step), then clipped to the plant's limits."""
    return np.clip(u + np.clip(u_next - u, -max_step, max_step), lower, upper)


class CCModelNode(Node):
    """CC model-based controller node (Eq. 6.39-6.40)."""

    def __init__(self, name: str, params: CCModelParams, u0: np.ndarray, lower: np.ndarray,
                 upper: np.ndarray) -> None:
        super().__init__(name)
        self.params = params
        self.model = params.kinematic_model()
        self.u0, self.lower, self.upper = u0, lower, upper
        self.max_step = np.asarray(params.max_step) if params.max_step else np.full(len(u0), np.inf)
        self.declare_input("feedback", TipPose)
        self.declare_input("target", Target, on_message=self._on_target)
        # measured actuator positions from the drives, when there are drives: u_k is then where
        # the actuators are, not where they were told to go (no wind-up behind slow drives)
        self.declare_input("actuator_state", ActuatorState, required=False)
        self.declare_output("command", ActuatorCommand)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return {"u": self.u0.copy()}

    def _on_target(self, ctx: Context, msg: Any) -> None:
        feedback = ctx.latest("feedback")
        if not isinstance(feedback, TipPose):
            return  # no feedback yet: hold
        measured = ctx.latest("actuator_state")
        u = np.asarray(measured.position) if isinstance(measured, ActuatorState) \
            and np.all(np.isfinite(measured.position)) else ctx.state["u"]
        p = self.params
        u_next = bounded_step(u, cc_step(self.model, u, feedback.position_mm, msg.position_mm,
                                         self.u0, p.kp, p.beta),
                              self.max_step, self.lower, self.upper)
        ctx.state["u"] = u_next
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=u_next))


class CCModelController(Controller):
    """CC model-based Jacobian pseudo-inverse control with null-space term (Eq. 6.39-6.41)."""

    Params = CCModelParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        if ctx.plant is None:
            raise HilError("the cc_model controller needs a plant")
        expected = MODEL_ACTUATORS[params.model]
        # a known plant in another model's actuator space would be driven with garbage; a plant
        # of our own naming (e.g. an FMU's inputs) is the user's call, if the count fits
        other = ctx.plant.actuator_names in KNOWN_SPACES
        if (other and ctx.plant.actuator_names != expected) or \
                len(ctx.plant.actuator_names) != len(expected):
            raise HilError(f"controller.model {params.model!r} drives the actuators "
                           f"{', '.join(expected)}, but the plant has "
                           f"{', '.join(ctx.plant.actuator_names)}: choose the model of this plant")
        cls.check_per_actuator(params.max_step, ctx.plant, "controller.max_step")
        return CCModelNode(name, params, np.array(ctx.plant.initial_position),
                           np.array(ctx.plant.lower_limits), np.array(ctx.plant.upper_limits))
