"""``learned_pcc``: Jacobian control of the EP catheter on the learned PCC model (§5.6.2-5.6.3).

The forward model is ``controllers.pcc_model`` (Eq. 5.10-5.26: k_c and l_c from the network of
(u, s), trained by ``hil calibrate catheter-pcc`` on FBG shapes). Each control step, on a new
target, with u = [knob phi, rotation alpha, insertion d] (the drives' measured positions when
connected):

    theta   = play(theta, band(phi))          the model bend follows the learned backlash band
    J_c     = dp / d[theta, alpha, d]          at k_c(phi, s) (Eq. 5.10)
    dc      = J_c^+ kp (p* - p)                damped least squares, J_c columns in nominal scales
    phi*    = branch_s^-1(theta + dc_theta)    s = sign(dc_theta): the knob that brings the bend
                                               there moving in that direction (Eq. 5.15, 5.25)
    u_{k+1} = [phi*, alpha + dc_alpha, d + dc_d], rate-limited (max_step), then clamped

This is Eq. 5.27, p_dot = J [alpha_dot, phi_dot, d_dot], with J = J_c diag(dtheta/dphi|_s, 1, 1)
(columns reordered to the plant's actuators); the knob is found on the learned branch instead of
by the linearised dtheta/dphi so that at a direction reversal it crosses the backlash band at
once — this is where l_c compensates the backlash. A reversal smaller than
``reversal_deadband_rad`` of bend holds the knob (no chatter across the band on sensor noise).
The rate limits and the plant's limits are respected by ``bounded_step``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from controllers.cc_model import bounded_step
from controllers.model_free_jacobian import damped_pinv
from controllers.pcc_model import BendBranches, FloatArray, LearnedPccModel
from hil.cc_models import CATHETER_ACTUATORS
from hil.components import AssemblyContext, Controller
from hil.errors import HilError
from hil.messages import ActuatorCommand, ActuatorState, Target, TipPose, frozen_array
from hil.node import Context, Node

ACTUATORS = CATHETER_ACTUATORS


@dataclass(frozen=True)
class LearnedPccParams:
    """Scenario table of ``learned_pcc``."""

    model_file: str = "../out/catheter_pcc_model.json"
    """Model of ``hil calibrate catheter-pcc`` (relative to the scenario's folder)."""
    kp: float = 0.3
    """Gain on the task error per control step: dp* = kp (p* - p)."""
    damping: float = 0.05
    """Damped least squares on J_c with its columns scaled by the nominal lengths (bendable +
    tip, half the bendable, 1): lambda = damping * sigma_max."""
    max_step: tuple[float, ...] = ()
    """Largest change of [knob rad, rotation rad, insertion mm] per step; empty = unbounded."""
    reversal_deadband_rad: float = 0.002
    """A bend step against the last direction smaller than this holds the knob (rad)."""
    compensate_backlash: bool = True
    """False (ablation): the knob from the linearised branch, dphi = dtheta / (dtheta/dphi),
    with no band crossing at reversals."""

    def __post_init__(self) -> None:
        if not (math.isfinite(self.kp) and self.kp > 0):
            raise ValueError(f"kp must be > 0, got {self.kp}")
        if not (math.isfinite(self.damping) and self.damping >= 0):
            raise ValueError(f"damping must be >= 0, got {self.damping}")
        if any(not (math.isfinite(s) and s > 0) for s in self.max_step):
            raise ValueError(f"max_step values must be > 0, got {list(self.max_step)}")
        if not (math.isfinite(self.reversal_deadband_rad) and self.reversal_deadband_rad >= 0):
            raise ValueError(f"reversal_deadband_rad must be >= 0, got "
                             f"{self.reversal_deadband_rad}")


@dataclass
class _State:
    u: FloatArray
    theta_rad: float = 0.0
    """The model's bend (rad): straight at the start, the plays centred."""
    sign: float = 0.0
    """Direction of the last knob motion (0 before the first)."""


class LearnedPccNode(Node):
    """Learned-PCC Jacobian controller node (Eq. 5.27)."""

    def __init__(self, name: str, params: LearnedPccParams, model: LearnedPccModel,
                 u0: FloatArray, lower: FloatArray, upper: FloatArray) -> None:
        super().__init__(name)
        self.params, self.model = params, model
        self.branches = BendBranches(model, knob_limits_rad=(float(lower[0]), float(upper[0])))
        self.u0, self.lower, self.upper = u0, lower, upper
        self.max_step = np.asarray(params.max_step, dtype=float) if params.max_step \
            else np.full(3, np.inf)
        g = model.geometry
        # fixed column scales of J_c (mm per unit of theta, alpha, d): near the catheter axis
        # the alpha column vanishes and is damped instead of blown up
        self.scales = np.array([g.bendable_length_mm + g.tip_length_mm,
                                0.5 * g.bendable_length_mm, 1.0])
        self.declare_input("feedback", TipPose)
        self.declare_input("target", Target, on_message=self._on_target)
        self.declare_input("actuator_state", ActuatorState, required=False)
        self.declare_output("command", ActuatorCommand)

    def initial_state(self, rng: np.random.Generator) -> Any:
        theta = self.branches.follow(0.0, float(self.u0[0]))
        return _State(self.u0.copy(), theta)

    def step(self, st: _State, u: FloatArray, p_feedback: FloatArray,
             p_target: FloatArray) -> FloatArray:
        """One control step from measured u (3,): the next command (3,), state updated."""
        p = self.params
        br = self.branches
        st.theta_rad = br.follow(st.theta_rad, float(u[0]))
        s = st.sign if st.sign != 0 else 1.0
        ratio = self.model.ratio(float(u[0]), s)
        jac = self.model.geometry.config_jacobian(st.theta_rad, ratio, float(u[1]), float(u[2]))
        w = self.scales
        dc = (damped_pinv(jac / w, p.damping) @ (p.kp * (p_target - p_feedback))) / w
        d_theta = float(dc[0])
        knob = float(u[0])
        if d_theta != 0.0 and not (st.sign * d_theta < 0
                                   and abs(d_theta) < p.reversal_deadband_rad):
            new_sign = math.copysign(1.0, d_theta)
            if p.compensate_backlash:
                knob = br.knob_for(st.theta_rad + d_theta, new_sign)
            else:
                knob = float(u[0]) + d_theta / self._slope(float(u[0]), new_sign)
            st.sign = new_sign
        goal = np.array([knob, u[1] + dc[1], u[2] + dc[2]])
        u_next = bounded_step(u, goal, self.max_step, self.lower, self.upper)
        st.u = u_next
        return u_next

    def _slope(self, knob: float, sign: float, eps: float = 1e-4) -> float:
        """dtheta/dphi on the branch ``sign`` (rad/rad), at least a tenth of the nominal."""
        t = self.model.tip_bend_rad([knob - eps, knob + eps], sign)
        g = self.model.geometry
        nominal = 2.0 * g.cam_radius_mm * math.cos(knob) / g.tendon_spacing_mm
        return max(float(t[1] - t[0]) / (2 * eps), 0.1 * nominal)

    def _on_target(self, ctx: Context, msg: Any) -> None:
        feedback = ctx.latest("feedback")
        if not isinstance(feedback, TipPose):
            return  # no feedback yet: hold
        st: _State = ctx.state
        measured = ctx.latest("actuator_state")
        u = np.asarray(measured.position, dtype=float) if isinstance(measured, ActuatorState) \
            and np.all(np.isfinite(measured.position)) else st.u
        u_next = self.step(st, u, np.asarray(feedback.position_mm, dtype=float),
                           np.asarray(msg.position_mm, dtype=float))
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s,
                                            position=frozen_array(u_next)))


class LearnedPccController(Controller):
    """Jacobian control on the learned PCC model with backlash compensation (``learned_pcc``)."""

    Params: ClassVar[type] = LearnedPccParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        plant = cls.require_plant(ctx, f"controller {name!r} (learned_pcc)", ACTUATORS)
        cls.check_per_actuator(params.max_step, plant, "controller.max_step")
        path = Path(ctx.scenario_dir) / params.model_file
        try:
            model = LearnedPccModel.load(path)
        except ValueError as exc:
            raise HilError(f"controller.model_file: {exc}") from None
        return LearnedPccNode(name, params, model, np.array(ctx.plant.initial_position),
                              np.array(ctx.plant.lower_limits), np.array(ctx.plant.upper_limits))
