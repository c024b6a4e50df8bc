"""``teleop``: a scripted operator working through the lesions (§5.4.4)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from hil.components import AssemblyContext
from hil.messages import Target, TipPose, frozen_array
from hil.node import Context
from hil.tasks.base import FloatArray
from hil.tasks.lesions import LesionParams, LesionTargetsNode, LesionTask, _Progress, _step_progress


# -- scripted teleoperator ---------------------------------------------------------------------
@dataclass(frozen=True)
class TeleopParams(LesionParams):
    """A scripted operator working through the lesions with a 3D input device (§5.4.4)."""

    reaction_s: float = 0.25
    """The operator acts on what the view showed this long ago (s): human visuomotor delay."""
    hand_speed_mm_s: float = 10.0
    """Fastest set-point motion the operator makes (mm/s)."""
    gain_per_s: float = 2.0
    """How hard the operator corrects the seen error (1/s): set-point speed = gain x error."""
    tremor_mm: float = 0.1
    """Hand tremor: Gaussian noise on each set-point increment (mm, 1 sigma)."""
    max_lead_mm: float = math.inf
    """How far the hand set-point may run ahead of the tip the view shows (mm): an operator
    whose tip does not follow stops pushing rather than winding the hand up to the end of the
    device's workspace (the Falcon's ~100 mm cube, §5.4.3). inf = no bound."""
    start_s: float = 0.0
    """The operator starts (and the first lesion's clock) at this time (s); before it the
    set-point is the measured tip (hold), so a controller can initialise (§5.4.2.2)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for name in ("reaction_s", "tremor_mm", "start_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")
        for name in ("hand_speed_mm_s", "gain_per_s", "max_lead_mm"):
            v = getattr(self, name)
            if not v > 0 or (math.isinf(v) and name != "max_lead_mm"):
                bound = "> 0 (inf: no bound)" if name == "max_lead_mm" else "finite and > 0"
                raise ValueError(f"{name} must be {bound}, got {v}")


@dataclass
class _Operator:
    progress: _Progress = field(default_factory=_Progress)
    setpoint: FloatArray | None = None
    seen: list[tuple[float, FloatArray]] = field(default_factory=list)


class TeleoperatorNode(LesionTargetsNode):
    """The scripted operator: delayed view of the measured tip in, hand set-point out."""

    params: TeleopParams

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _Operator()

    def _tick(self, ctx: Context) -> None:
        op: _Operator = ctx.state
        p, t = self.params, ctx.time_s
        fb = ctx.latest("feedback")
        if t < p.start_s:  # not started: hold the tip where it is
            op.progress.since_s = t
            if isinstance(fb, TipPose):
                ctx.emit("target", Target(t_sample_s=t, position_mm=frozen_array(
                    np.asarray(fb.position_mm, dtype=float)), index=0, cycle=0))
            return
        if isinstance(fb, TipPose):
            op.seen.append((t, np.asarray(fb.position_mm, dtype=float)))
        while len(op.seen) > 1 and op.seen[1][0] <= t - p.reaction_s:
            op.seen.pop(0)  # keep the newest view at least reaction_s old
        view = op.seen[0][1] if op.seen and op.seen[0][0] <= t - p.reaction_s else None
        goal = self.targets[op.progress.index]
        if view is not None:
            if op.setpoint is None:
                op.setpoint = view.copy()
            dt = 1.0 / p.rate_hz
            step = p.gain_per_s * dt * (goal - view)
            norm = float(np.linalg.norm(step))
            if norm > p.hand_speed_mm_s * dt:
                step *= p.hand_speed_mm_s * dt / norm
            op.setpoint = op.setpoint + step + ctx.rng.normal(0.0, p.tremor_mm, 3)
            lead = op.setpoint - view
            lead_norm = float(np.linalg.norm(lead))
            if lead_norm > p.max_lead_mm:
                op.setpoint = view + lead * (p.max_lead_mm / lead_norm)
        if op.setpoint is not None:
            ctx.emit("target", Target(t_sample_s=t, position_mm=frozen_array(op.setpoint),
                                      index=op.progress.index, cycle=0))
        if view is not None:  # the operator judges the dwell on what the view shows
            _step_progress(op.progress, p, len(self.targets), t,
                           float(np.linalg.norm(view - goal)))


class TeleopTask(LesionTask):
    """A scripted operator ablating lesions through the controller (ch5-teleop, Table 5.1).

    The controller follows the operator's set-point; metrics score the true tip against the
    lesions (not against the set-point), as the thesis scores the subjects.
    """

    Params: ClassVar[type] = TeleopParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(TeleoperatorNode(name, params))
        return {"target": f"{name}.target", "feedback": f"{name}.feedback"}
