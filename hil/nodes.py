"""Core graph nodes every scenario uses: the reference, a perfect pose sensor, the recorder."""

from __future__ import annotations

from bisect import bisect_right
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.messages import ActuatorCommand, Message, PlantState, Target, TipPose
from hil.node import Context, Node
from hil.scenario.model import ReferenceSpec
from hil.trace import Recording


class ReferenceNode(Node):
    """Publishes the current target at ``rate_hz``: moving along the path, or waypoint by waypoint.

    Moving: the target advances at constant speed along the polyline's arc length, one cycle per
    ``period_s`` (cycle 1 ``approach_s`` longer); after the last cycle it holds where it ended.
    Waypoints: each point is held for
    ``dwell_s``.
    """

    def __init__(self, name: str, path_mm: NDArray[np.float64], closed: bool,
                 spec: ReferenceSpec) -> None:
        super().__init__(name)
        self.path_mm = path_mm
        self.closed = closed
        self.spec = spec
        pts = np.vstack([path_mm, path_mm[:1]]) if closed else path_mm
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        self._walk = pts
        self._s = np.concatenate([[0.0], np.cumsum(seg)])
        self._s_list: list[float] = self._s.tolist()  # bisect on floats: no numpy per call
        self.declare_output("target", Target)
        self.declare_periodic(1.0 / spec.rate_hz, self._tick)

    def target_at(self, t_s: float) -> tuple[NDArray[np.float64], int, int]:
        """(position (3,) mm, path index, cycle) at time ``t_s``."""
        spec, n = self.spec, len(self.path_mm)
        if spec.mode == "waypoints":
            k = min(int(t_s // spec.dwell_s), n * spec.cycles - 1)
            return self.path_mm[k % n], k % n, k // n
        if spec.approach_s:  # the walk as below; cycle 1 holds the approach too
            t_walk = min(t_s, spec.approach_s + spec.cycles * spec.period_s)
            cycle = min(max(int((t_walk - spec.approach_s) // spec.period_s), 0),
                        spec.cycles - 1)
            s = (t_walk / spec.period_s - int(t_walk // spec.period_s)) * self._s_list[-1]
            pos, index = self._point(s)
            return pos, index, cycle
        cycle = int(t_s // spec.period_s)
        if cycle >= spec.cycles:
            return self._walk[-1], n - 1 if not self.closed else 0, spec.cycles - 1
        s = (t_s / spec.period_s - cycle) * self._s_list[-1]
        pos, index = self._point(s)
        return pos, index, cycle

    def _point(self, s: float) -> tuple[NDArray[np.float64], int]:
        """(position (3,) mm, path index) at arc length ``s`` mm along the walk."""
        arc = self._s_list
        i = min(max(bisect_right(arc, s) - 1, 0), len(arc) - 2)
        f = (s - arc[i]) / max(arc[i + 1] - arc[i], 1e-12)
        return self._walk[i] * (1 - f) + self._walk[i + 1] * f, i % len(self.path_mm)

    def _tick(self, ctx: Context) -> None:
        pos, index, cycle = self.target_at(ctx.time_s)
        ctx.emit("target", Target(t_sample_s=ctx.time_s, position_mm=pos, index=index, cycle=cycle))


class GroundTruthPose(Node):
    """A perfect tip-pose sensor: the plant's ground-truth pose as a TipPose, sampled."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("plant", PlantState)
        self.declare_output("pose", TipPose, calc=self._pose)

    def _pose(self, ctx: Context) -> TipPose:
        msg = ctx.latest("plant")
        assert isinstance(msg, PlantState)
        return TipPose(t_sample_s=msg.t_sample_s, t_arrival_s=msg.t_arrival_s,
                       position_mm=msg.tip_position_mm, rotation=msg.tip_rotation)


class TraceRecorder(Node):
    """One row per control step (on each command): target, ground truth, estimates, actuators.

    Ground truth columns are prefixed ``gt.``, the target ``target.``, the command ``cmd.``;
    every other tapped output gets the prefix it is tapped under (``est.<name>`` for estimates,
    ``dev.<device>.<output>`` for device measurements), so estimates never mix with the truth.
    """

    def __init__(self, name: str, taps: dict[str, type[Message]],
                 target_type: type[Message] = Target) -> None:
        super().__init__(name)
        self.taps = {prefix: self.port_name(prefix) for prefix in taps}
        self.declare_input("command", ActuatorCommand, on_message=self._on_command)
        self.declare_input("target", target_type)
        self.declare_input("ground_truth", PlantState)
        for prefix, msg_type in taps.items():
            self.declare_input(self.taps[prefix], msg_type, required=False)

    @staticmethod
    def port_name(prefix: str) -> str:
        """The input port that records under ``prefix`` (dots are not allowed in port names)."""
        return "tap_" + prefix.replace(".", "_")

    def initial_state(self, rng: np.random.Generator) -> Any:
        return Recording(["target", "gt", *self.taps, "cmd"])

    def _on_command(self, ctx: Context, msg: Message) -> None:
        latest = ctx.latest
        ctx.state.append(ctx.time_s, [latest("target"), latest("ground_truth"),
                                      *(latest(port) for port in self.taps.values()), msg])
