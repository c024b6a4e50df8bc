"""Autonomous catheter targeting with a tip speed limit, hold and reset (§5.6.3, §5.7.5, §5.7.8).

Each control step (a new target), §5.6.3: the error between the measured tip p and the target
p* is "normalised with constant step size":

    dp = kp (p* - p), shortened to ``tip_speed_mm_s * dt`` when longer   (the speed limit)
    du = J(u)+ dp                                                        (Eq. 5.4, inverse J)

with J the analytic Jacobian of the nominal catheter CC model (Eq. 5.2 / 5.11-5.12,
`hil.cc_models.CatheterCCModel`, datasheet parameters in this controller's Params). The speed
limit must hold on the real catheter too, where the actuators' contributions need not cancel
as the model says (a knob inside its backlash moves nothing while insertion moves fully), so
du is scaled down as a whole until sum_i |J_i| |du_i| <= the step (each actuator's own tip
motion summed: a bound by the triangle inequality) and every actuator moves at most
``max_step`` per step; then u is clamped to the limits. Scaling, not clipping per actuator,
keeps the direction.

With the ``lesions`` task's `LesionTarget`: while the RF burns (phase ABLATING) the command is
held exactly ("the robot would keep still", §5.6.3); during a reset (phase RESET) the actuators
return to their initial position at ``max_step`` per step ("the robot was reset to the initial
position", §5.7.8).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hil.cc_models import CATHETER_ACTUATORS, CatheterCCModel
from hil.components import AssemblyContext, Controller
from hil.messages import ActuatorCommand, Target, TipPose
from hil.node import Context, Node
from hil.tasks import ABLATING, RESET

ACTUATORS = CATHETER_ACTUATORS


@dataclass(frozen=True)
class CatheterTargetingParams:
    """Scenario table of the autonomous targeting controller (nominal catheter values)."""

    length_mm: float = 63.4
    """Bendable length l (mm), datasheet."""
    tip_length_mm: float = 14.0
    """Rigid tip d0 (mm), datasheet."""
    cam_radius_mm: float = 5.0
    """Knob cam radius r_cam (mm), Eq. 5.12."""
    tendon_spacing_mm: float = 2.0
    """Tendon separation dR (mm), Eq. 5.11."""
    torsion_k: float = 1.0
    """Torsional transmission K (~1 in a PTFE sheath)."""
    kp: float = 0.5
    """Share of the remaining error corrected per step (1/step), below the speed limit."""
    tip_speed_mm_s: float = 5.0
    """Largest tip speed the controller asks for (mm/s): the safety limit of §5.7.5."""
    max_step: tuple[float, float, float] = (0.025, 0.05, 0.5)
    """Largest change of [knob rad, rotation rad, insertion mm] per control step."""
    guaranteed_speed: bool = True
    """True: bound the tip speed without trusting the model's cancellation between actuators
    (holds on the real catheter); False: only the model's tip step |J du| is limited (the
    normalised step of §5.6.3 as written)."""
    damping: float = 1e-3
    """Damped least squares: J^T (J J^T + damping^2 I)^-1 (mm); keeps du finite when the
    catheter is straight (its rotation column is then zero)."""

    def __post_init__(self) -> None:
        for name in ("kp", "tip_speed_mm_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if self.kp > 1:
            raise ValueError(f"kp must be <= 1 (share of the error per step), got {self.kp}")
        if len(self.max_step) != 3 or not all(math.isfinite(s) and s > 0 for s in self.max_step):
            raise ValueError(f"max_step must be 3 values > 0, got {self.max_step}")
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"damping must be finite and >= 0, got {self.damping}")
        self.model()  # the model's own checks (lengths > 0)

    def model(self) -> CatheterCCModel:
        return CatheterCCModel(self.length_mm, self.tip_length_mm, self.cam_radius_mm,
                               self.tendon_spacing_mm, self.torsion_k)


def limited_tip_step(error_mm: np.ndarray, kp: float, max_mm: float) -> np.ndarray:
    """dp = kp * error, shortened to ``max_mm`` (the constant step of §5.6.3)."""
    dp = kp * np.asarray(error_mm, dtype=float)
    norm = float(np.linalg.norm(dp))
    return dp * (max_mm / norm) if norm > max_mm else dp


def scaled_actuator_step(du: np.ndarray, max_step: np.ndarray) -> np.ndarray:
    """``du`` scaled as a whole so that no actuator exceeds ``max_step`` (direction kept)."""
    ratio = float(np.max(np.abs(du) / max_step))
    return du / ratio if ratio > 1 else du


def targeting_step(model: CatheterCCModel, u: np.ndarray, p_mm: np.ndarray,
                   target_mm: np.ndarray, params: CatheterTargetingParams,
                   dt_s: float) -> np.ndarray:
    """The actuator change du (3,) of one control step, before the plant limits."""
    dp = limited_tip_step(np.asarray(target_mm) - np.asarray(p_mm), params.kp,
                          params.tip_speed_mm_s * dt_s)
    jac = model.jacobian(u)
    lam2 = params.damping ** 2
    du = jac.T @ np.linalg.solve(jac @ jac.T + lam2 * np.eye(3), dp)
    if params.guaranteed_speed:  # each actuator's own tip motion, summed: no cancellation
        bound = float(np.linalg.norm(jac, axis=0) @ np.abs(du))
        step = params.tip_speed_mm_s * dt_s
        if bound > step:
            du = du * (step / bound)
    return scaled_actuator_step(du, np.asarray(params.max_step))


class CatheterTargetingNode(Node):
    """Target + measured tip in, speed-limited actuator set-points out (held while ablating)."""

    def __init__(self, name: str, params: CatheterTargetingParams, u0: np.ndarray,
                 lower: np.ndarray, upper: np.ndarray) -> None:
        super().__init__(name)
        self.params = params
        self.model = params.model()
        self.u0, self.lower, self.upper = u0, lower, upper
        self.max_step = np.asarray(params.max_step, dtype=float)
        self.declare_input("feedback", TipPose)
        self.declare_input("target", Target, on_message=self._on_target)
        self.declare_output("command", ActuatorCommand)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return {"u": self.u0.copy(), "t_s": None}

    def _on_target(self, ctx: Context, msg: Any) -> None:
        st = ctx.state
        t_prev, st["t_s"] = st["t_s"], ctx.time_s
        u = st["u"]
        phase = getattr(msg, "phase", None)
        if phase == ABLATING:  # RF on: keep still
            ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=u.copy()))
            return
        if phase == RESET:
            u_next = u + scaled_actuator_step(self.u0 - u, self.max_step)
        else:
            feedback = ctx.latest("feedback")
            if not isinstance(feedback, TipPose) or t_prev is None:
                return  # no feedback (or no step length) yet: hold
            dt = ctx.time_s - t_prev
            if not dt > 0:
                return
            u_next = u + targeting_step(self.model, u, np.asarray(feedback.position_mm),
                                        np.asarray(msg.position_mm), self.params, dt)
        st["u"] = np.clip(u_next, self.lower, self.upper)
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=st["u"].copy()))


class CatheterTargetingController(Controller):
    """Autonomous targeting of the EP catheter: speed-limited inverse Jacobian (§5.6.3)."""

    Params = CatheterTargetingParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        plant = cls.require_plant(ctx, f"controller {name!r} (catheter_targeting)", ACTUATORS)
        return CatheterTargetingNode(name, params, np.array(plant.initial_position),
                                     np.array(plant.lower_limits), np.array(plant.upper_limits))
