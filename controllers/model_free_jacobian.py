"""Model-free Jacobian controller (thesis §6.2.3, Eq. 6.7-6.11; §5.4.2.2, Eq. 5.6-5.9; §3.4.1).

The robot's forward map is linearised as ``dz = J du`` (Eq. 6.7) with J (m x n) learned from
the feedback alone, no kinematic model:

* **Initialisation** (Eq. 6.9): each DoF in turn is actuated by ``init_step[i]`` and the
  measured displacement gives column ``J_i = dz_i / du_i``.
* **Weighting** (Eq. 5.6): ``W = diag(|J_1|, ..., |J_n|)`` from that initial J, fixed; the
  update works on ``J_hat = J W^-1``.
* **Online update** (Eq. 6.10 / 5.8): after each step, the minimum-Frobenius-norm change of
  J_hat under the secant constraint ``dz(k) = J_hat(k+1) W du(k)``. This equality-constrained
  least-norm QP has the closed form (Broyden's update in the weighted coordinates) used here,
  with ``v = W du`` and ``r = dz - J du``::

      dJ_hat = r v^T / (v^T v)      <=>     dJ = r (W^2 du)^T / (du^T W^2 du)

  i.e. the J satisfying the secant condition exactly with the least ``|dJ W^-1|_F``.
  The update is skipped when ``|W du| < min_update_motion`` (task units): the expected
  motion is then comparable to the measurement noise (whole-pixel template matching) and the
  secant direction is ill-conditioned. With ``secant_tolerance`` > 0 the equality becomes
  ``|dz - J' du| <= tolerance`` (the measured secant's noise): the least change is the same
  rank-one step shortened by ``tolerance / |r|``, none when the residual is within the noise,
  so noise and play on direction change do not walk J towards singularity (ch5-teleop).
* **Command** (Eq. 6.11 / 5.9): ``du = J^+ dz*`` with ``dz* = kp (z* - z)``, clipped to
  ``max_task_step`` (the template must stay inside its search window); J^+ is the damped
  least-squares inverse ``J^T (J J^T + lambda^2 I)^-1`` with ``lambda = damping * sigma_max(J)``
  (``weighted_inverse``: of ``J W^-1``, then ``du = W^-1 ...`` as Eq. 5.9 writes it, so the
  damping does not depend on the actuators' units);
  optionally a null-space pull ``beta (I - J^+ J)(u0 - u)`` (the term of Eq. 6.39, for the
  redundant 3-DoF / 2-D case). ``du`` is scaled down as a whole (direction kept) to respect
  ``max_step`` per actuator, then u is clamped to the plant's limits.

The task space is generic: a 2-D image position (feedback with ``z_px``, a Motion2dEstimate;
position = ``feedback_origin + z_px``; target ``pixel_uv``) or a 3-D tip position (feedback
``position_mm``, target ``position_mm``), e.g. the catheter of §5.4.2.2.

Timing: a control step runs on each target message (the task's rate); the Jacobian logic
advances only when the feedback is new (another ``t_sample_s``), otherwise the last command is
held (re-emitted). Before the initialisation the controller moves the actuators to
``start_position`` (rate-limited by ``max_step``), e.g. a pre-extension that leaves room to
bend in every direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.components import AssemblyContext, Controller
from hil.errors import HilError
from hil.messages import ActuatorCommand, ActuatorState, Message, frozen_array
from hil.node import Context, Node

FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------------------ the maths
def initial_jacobian(init_step: FloatArray, displacements: FloatArray) -> FloatArray:
    """Eq. 6.9: J (m, n) with column ``J_i = dz_i / du_i`` from (n, m) displacements."""
    du = np.asarray(init_step, dtype=float)
    dz = np.asarray(displacements, dtype=float)
    if dz.shape[0] != du.shape[0] or np.any(du == 0):
        raise ValueError(f"need one displacement per non-zero init step, got {dz.shape}, {du}")
    return (dz / du[:, None]).T


def weighting(jac: FloatArray) -> FloatArray:
    """Eq. 5.6: the diagonal of W = diag(|J_1|, ..., |J_n|); a zero column weighs 1."""
    w = np.linalg.norm(np.asarray(jac, dtype=float), axis=0)
    return np.where(w > 0, w, 1.0)


def secant_update(jac: FloatArray, du: FloatArray, dz: FloatArray,
                  w: FloatArray | None = None, tolerance: float = 0.0) -> FloatArray:
    """Eq. 6.10 / 5.8 in closed form: the J' with ``J' du = dz`` closest to J in |(J'-J) W^-1|_F.

    ``w`` is the diagonal of W (None: identity, the plain Frobenius norm of Eq. 6.10).
    ``tolerance`` > 0 relaxes the constraint to ``|dz - J' du| <= tolerance``: the least change
    is then the same rank-one step shortened by ``tolerance / |r|`` (none when |r| is within it).
    """
    jac, du, dz = (np.asarray(a, dtype=float) for a in (jac, du, dz))
    w2 = np.ones_like(du) if w is None else np.asarray(w, dtype=float) ** 2
    denom = float(du @ (w2 * du))
    if not denom > 0:
        raise ValueError("secant update needs a non-zero du")
    r = dz - jac @ du
    if tolerance > 0:
        r_norm = float(np.linalg.norm(r))
        r = r * max(0.0, 1.0 - tolerance / r_norm) if r_norm > 0 else r
    return jac + np.outer(r, w2 * du) / denom


def jacobian_rank(jac: FloatArray) -> int:
    """Numerical rank of J (m, n): singular values above 1e-9 of the largest (0 if J = 0 or
    not finite)."""
    jac = np.asarray(jac, dtype=float)
    if not np.all(np.isfinite(jac)):
        return 0
    sv = np.linalg.svd(jac, compute_uv=False)
    return int(np.sum(sv > 1e-9 * sv[0])) if len(sv) and sv[0] > 0 else 0


def damped_pinv(jac: FloatArray, damping: float) -> FloatArray:
    """J^T (J J^T + lambda^2 I)^-1 with lambda = damping * sigma_max(J) (n, m)."""
    jac = np.asarray(jac, dtype=float)
    if damping <= 0:
        return np.linalg.pinv(jac)
    lam = damping * float(np.linalg.norm(jac, 2))
    return jac.T @ np.linalg.inv(jac @ jac.T + lam**2 * np.eye(jac.shape[0]))


def limit_step(du: FloatArray, max_step: FloatArray) -> FloatArray:
    """Scale ``du`` as a whole so that every |du_i| <= max_step_i (its direction is kept)."""
    du = np.asarray(du, dtype=float)
    ratio = np.abs(du) / max_step
    worst = float(np.max(ratio)) if len(ratio) else 0.0
    return du / worst if worst > 1.0 else du


# ------------------------------------------------------------------------------ the controller
@dataclass(frozen=True)
class ModelFreeJacobianParams:
    """Scenario table of the model-free Jacobian controller (actuator units, task units)."""

    init_step: tuple[float, ...] = ()
    """Eq. 6.9: the increment du_i for initialising each actuator's column (actuator units)."""
    start_position: tuple[float, ...] = ()
    """Actuator position reached before the initialisation (empty: the plant's initial one);
    also u0 of the null-space pull."""
    kp: float = 1.0
    """Gain on the task error: dz* = kp (z* - z) (Eq. 6.11 with kp = 1)."""
    damping: float = 0.05
    """Damped least squares: lambda = damping * sigma_max(J); 0 = plain pseudo-inverse."""
    weighted: bool = True
    """Use W = diag(|J_i|) of Eq. 5.6-5.8 in the update (False: plain Frobenius, Eq. 6.10)."""
    min_update_motion: float = 2.0
    """Skip the secant update when |W du| (the expected motion, task units) is below this:
    2 px is ~2x the per-step template-matching error on the liver."""
    update: bool = True
    """Update J online (Eq. 6.10); False keeps the initial J."""
    max_task_step: float = math.inf
    """Largest desired motion |dz*| per step (task units): keeps the template in its window."""
    beta: float = 0.0
    """Null-space pull towards start_position (Eq. 6.39's term), 0 = none (thesis Eq. 6.11)."""
    max_step: tuple[float, ...] = ()
    """Largest change of each actuator per control step (actuator units); empty = unbounded."""
    init_settle_steps: int = 0
    """Control steps (with new feedback) each initialisation increment is held, moving
    towards it at ``max_step``, before its displacement is read: with drives and a slewing
    plant the motion takes several steps. Its column is then divided by the increment the
    actuators report (0 = read at the next feedback, divided by ``init_step``)."""
    accumulate_secant: bool = False
    """A skipped update (|W du| < ``min_update_motion``) keeps its reference point, so the
    next secant spans the motion since the last update (True) instead of one step."""
    weighted_inverse: bool = False
    """Invert in the weighted coordinates of Eq. 5.9, ``du = W^-1 (J W^-1)^+ dz*``, so that
    ``damping`` acts on columns of one scale whatever the actuators' units (False: damp J
    itself, where a column 100x smaller than another is damped away first)."""
    secant_tolerance: float = 0.0
    """Noise on a measured secant (task units): the update is the least ``|dJ_hat|_F`` that
    brings ``|dz - J' du|`` within this of the measurement (Eq. 5.8 with the equality relaxed
    to the noise), 0 = the exact secant condition."""
    feedback_origin: tuple[float, ...] = ()
    """Task-space position of a relative feedback's zero (image: the template's start pixel,
    the image centre (200, 200) px); empty = zeros."""

    def __post_init__(self) -> None:
        origin = self.feedback_origin
        if len(origin) not in (0, 2) or not all(math.isfinite(v) for v in origin):
            raise ValueError(f"feedback_origin must be empty or 2 finite values (u, v px: the "
                             f"image feedback's zero), got {list(origin)}")
        for name in ("kp", "max_task_step"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name} must be > 0, got {v}")
        for name in ("damping", "min_update_motion", "beta", "secant_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        if any(s <= 0 for s in self.max_step):
            raise ValueError(f"max_step values must be > 0, got {self.max_step}")
        if self.init_settle_steps < 0:
            raise ValueError(f"init_settle_steps must be >= 0, got {self.init_settle_steps}")
        if not self.init_step or any(s == 0 for s in self.init_step):
            raise ValueError(f"init_step: one non-zero increment per actuator, got "
                             f"{self.init_step}")


def task_position(msg: Any, origin: FloatArray | None) -> FloatArray | None:
    """The task-space position a feedback or target message carries, or None."""
    for name in ("z_px", "pixel_uv", "position_mm"):
        value = getattr(msg, name, None)
        if value is not None:
            pos = np.asarray(value, dtype=float)
            if name == "z_px" and origin is not None and len(origin):
                pos = pos + origin
            return pos if np.all(np.isfinite(pos)) else None
    return None


@dataclass
class _State:
    u: FloatArray
    phase: str = "approach"  # approach -> init -> servo
    jac: FloatArray | None = None
    w: FloatArray | None = None
    init_dz: list[FloatArray] = field(default_factory=list)
    t_feedback_s: float = math.nan
    z_prev: FloatArray | None = None
    u_prev: FloatArray | None = None
    updates: int = 0
    skipped: int = 0
    init_wait: int = 0
    init_goal: FloatArray | None = None
    init_du: list[float] = field(default_factory=list)


class ModelFreeJacobianNode(Node):
    """Model-free Jacobian controller node (Eq. 6.7-6.11)."""

    def __init__(self, name: str, params: ModelFreeJacobianParams, u_initial: FloatArray,
                 lower: FloatArray, upper: FloatArray) -> None:
        super().__init__(name)
        self.params = params
        n = len(u_initial)
        self.u_initial, self.lower, self.upper = u_initial, lower, upper
        self.u0 = np.asarray(params.start_position, dtype=float) if params.start_position \
            else u_initial.copy()
        self.init_step = np.asarray(params.init_step, dtype=float)
        self.max_step = np.asarray(params.max_step, dtype=float) if params.max_step \
            else np.full(n, np.inf)
        self.origin = np.asarray(params.feedback_origin, dtype=float)
        self.declare_input("feedback", Message)  # TipPose or a Motion2dEstimate (z_px)
        self.declare_input("target", Message, on_message=self._on_target)
        self.declare_input("actuator_state", ActuatorState, required=False)
        self.declare_output("command", ActuatorCommand)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _State(u=self.u_initial.copy())

    def _measured_u(self, ctx: Context, s: _State) -> FloatArray:
        m = ctx.latest("actuator_state")
        if isinstance(m, ActuatorState) and np.all(np.isfinite(m.position)):
            return np.asarray(m.position, dtype=float)
        return s.u

    def _send(self, ctx: Context, s: _State, u_next: FloatArray, u_now: FloatArray) -> None:
        u_next = u_now + limit_step(u_next - u_now, self.max_step)
        s.u = np.clip(u_next, self.lower, self.upper)
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=frozen_array(s.u)))

    def _on_target(self, ctx: Context, msg: Message) -> None:
        s: _State = ctx.state
        u_now = self._measured_u(ctx, s)
        if s.phase == "approach":
            self._send(ctx, s, self.u0, u_now)
            if np.allclose(s.u, np.clip(self.u0, self.lower, self.upper)):
                s.phase = "init"
            return
        fb = ctx.latest("feedback")
        z = task_position(fb, self.origin) if fb is not None else None
        t_fb = getattr(fb, "t_sample_s", math.nan)
        if z is None or t_fb == s.t_feedback_s:
            self._send(ctx, s, s.u, u_now)  # no new feedback: hold
            return
        s.t_feedback_s = t_fb
        if s.phase == "init":
            self._init_step(ctx, s, z, u_now)
            if s.phase == "init":
                return
        else:
            self._learn(s, z, u_now)
        goal = task_position(msg, None)
        if goal is None or s.jac is None:
            self._send(ctx, s, s.u, u_now)
            return
        self._servo(ctx, s, z, goal, u_now)

    def _init_step(self, ctx: Context, s: _State, z: FloatArray, u_now: FloatArray) -> None:
        """Eq. 6.9: record the displacement of the last increment, actuate the next DoF."""
        if s.init_wait > 0 and s.init_goal is not None:
            s.init_wait -= 1
            self._send(ctx, s, s.init_goal, u_now)  # hold the increment (reach it first)
            return
        k = len(s.init_dz) if s.z_prev is not None else -1
        if k >= 0:
            s.init_dz.append(z - s.z_prev)
            assert s.u_prev is not None
            s.init_du.append(float(u_now[k] - s.u_prev[k]))
        s.z_prev, s.u_prev = z, u_now
        k += 1
        n = len(self.init_step)
        if k < n:
            step = np.zeros(n)
            step[k] = self.init_step[k]
            s.init_goal, s.init_wait = u_now + step, self.params.init_settle_steps
            self._send(ctx, s, s.init_goal, u_now)
            return
        moved = np.array(s.init_du)
        # with settling, the increment the drives report (a slow or lagging drive may not
        # have made all of it); without, the commanded one (the feedback came first)
        steps = moved if self.params.init_settle_steps > 0 and np.all(
            np.abs(moved) > 0.1 * np.abs(self.init_step)) else self.init_step
        s.jac = initial_jacobian(steps, np.stack(s.init_dz))
        if jacobian_rank(s.jac) < min(s.jac.shape):
            raise HilError(
                f"{self.name}: the initialisation (Eq. 6.9) saw the feedback move in fewer than "
                f"{min(s.jac.shape)} independent directions: displacements "
                f"{np.round(np.stack(s.init_dz), 3).tolist()} for the increments "
                f"{steps.tolist()}; expected each actuator to move it (is the camera or "
                "estimator following the robot? a whole-pixel template at a short "
                "min_interval_s sees no motion between frames; a larger init_step moves more)")
        s.w = weighting(s.jac) if self.params.weighted else None
        s.phase = "servo"

    def _learn(self, s: _State, z: FloatArray, u_now: FloatArray) -> None:
        """Eq. 6.10: secant update with the motion since the previous feedback step."""
        assert s.jac is not None and s.z_prev is not None and s.u_prev is not None
        du, dz = u_now - s.u_prev, z - s.z_prev
        if not self.params.update:
            s.z_prev, s.u_prev = z, u_now
            return
        w = s.w if s.w is not None else np.ones_like(du)
        if float(np.linalg.norm(w * du)) < self.params.min_update_motion:
            s.skipped += 1
            if not self.params.accumulate_secant:
                s.z_prev, s.u_prev = z, u_now
            return
        s.z_prev, s.u_prev = z, u_now
        s.jac = secant_update(s.jac, du, dz, s.w, self.params.secant_tolerance)
        s.updates += 1
        if not np.any(s.jac):
            raise HilError(
                f"{self.name}: the secant updates (Eq. 6.10) made the Jacobian zero after "
                f"{s.updates} updates: the feedback stopped moving while the actuators moved "
                f"(last du {np.round(du, 3).tolist()}, dz {np.round(dz, 3).tolist()}); is the "
                "camera or estimator following the robot?")

    def _servo(self, ctx: Context, s: _State, z: FloatArray, goal: FloatArray,
               u_now: FloatArray) -> None:
        """Eq. 6.11: du = J^+ dz*, plus the optional null-space pull."""
        assert s.jac is not None
        p = self.params
        if goal.shape != z.shape or s.jac.shape[0] != len(z):
            raise HilError(f"{self.name}: target has {goal.shape[0]} task coordinates, "
                           f"feedback {z.shape[0]}, the Jacobian {s.jac.shape[0]}")
        dz_star = p.kp * (goal - z)
        norm = float(np.linalg.norm(dz_star))
        if norm > p.max_task_step:
            dz_star *= p.max_task_step / norm
        if p.weighted_inverse and s.w is not None:
            j_pinv = damped_pinv(s.jac / s.w, p.damping) / s.w[:, None]
        else:
            j_pinv = damped_pinv(s.jac, p.damping)
        du = j_pinv @ dz_star
        if p.beta > 0:
            du += (np.eye(len(u_now)) - j_pinv @ s.jac) @ (p.beta * (self.u0 - u_now))
        self._send(ctx, s, u_now + du, u_now)


class ModelFreeJacobianController(Controller):
    """Model-free Jacobian control: init by actuating each DoF, secant updates (Eq. 6.7-6.11)."""

    Params = ModelFreeJacobianParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        if ctx.plant is None:
            raise HilError("the model_free_jacobian controller needs a plant")
        names = ctx.plant.actuator_names
        n = len(names)
        for key in ("init_step", "start_position", "max_step"):
            value = getattr(params, key)
            if value and len(value) != n:
                raise HilError(f"controller.{key}: expected {n} values (one per actuator: "
                               f"{', '.join(names)}), got {len(value)}")
        lower, upper = np.array(ctx.plant.lower_limits), np.array(ctx.plant.upper_limits)
        if params.start_position and not (np.all(lower <= params.start_position) and
                                          np.all(np.asarray(params.start_position) <= upper)):
            raise HilError(f"controller.start_position {list(params.start_position)} is outside "
                           f"the actuator limits {list(lower)} .. {list(upper)}")
        return ModelFreeJacobianNode(name, params, np.array(ctx.plant.initial_position, float),
                                     lower, upper)
