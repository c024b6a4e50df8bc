"""``gtsam_fixed_lag``: the tip position fused from every pose estimate, in a factor graph.

Inputs by scenario name (any subset works):

* ``absolute``: PoseEstimate outputs taken as absolute tip positions with their covariances
  (``em_tip.pose``, the FBG-ELM pose, the FBG shape tip, aligned SLAM);
* ``relative``: PoseEstimate outputs whose consecutive estimates become between factors (VO /
  SLAM: its drift-free short-term motion, without trusting its absolute frame);
* ``command`` (connect with ``inputs = {command = "controller.command"}``) with a nominal
  ``kinematics`` model: the model's predicted motion between states, with an error growing with
  the motion (``motion_error_fraction``, the model's known error). This carries the estimate
  through gaps in every sensor; without it the states follow a random walk.

Every ``1 / rate_hz`` s a new state is added, the measurements that arrived since are attached
at their sample times (`fusion.factor_graph`), the smoother updates, and the newest position with
its marginal covariance goes out as a `FusedPose` with how long it has been dead-reckoning.
Rejected measurements go out as `Event` messages. After the run, ``metrics`` adds the counters
and the offline full-batch reference (LM over every factor the run added).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from fusion.factor_graph import FactorGraphConfig, FixedLagGraph, X, batch_solve
from hil.cc_models import NominalModelParams
from hil.components import AssemblyContext, Estimator
from hil.estimates import EstimateRun, default_metrics
from hil.messages import (
    ActuatorCommand,
    Event,
    FusedPose,
    Message,
    PoseEstimate,
    frozen_array,
)
from hil.node import Context, Node


@dataclass(frozen=True)
class GtsamFuserParams:
    """Scenario table of ``gtsam_fixed_lag``."""

    absolute: tuple[str, ...] = ()
    """PoseEstimate outputs used as absolute positions (``"em_tip.pose"``)."""
    relative: tuple[str, ...] = ()
    """PoseEstimate outputs used for their motion between consecutive estimates."""
    relative_max_gap_s: float = 0.5
    """No relative factor across a longer gap (a relocalised SLAM restarts its chain)."""
    kinematics: NominalModelParams | None = None
    """The nominal model that predicts motion from the ``command`` input; none = random walk."""
    motion_error_fraction: float = 0.3
    """1-sigma error of the predicted motion, as a fraction of its size (model error)."""
    motion_floor_mm: float = 0.02
    """1-sigma error of the predicted motion per state step even when still (mm)."""
    rate_hz: float = 50.0
    lag_s: float = 2.0
    kernel: Literal["huber", "cauchy", "none"] = "huber"
    kernel_k: float = 1.345
    gate_probability: float = 0.9999
    random_walk_mm_per_sqrt_s: float = 20.0
    initial_position_mm: tuple[float, float, float] | None = None
    """Initial guess (mm); default: the kinematic model at the plant's initial actuators."""
    initial_sigma_mm: float = 50.0
    latency_s: float = 0.0
    """Declared processing latency of each fused output (s)."""
    batch_reference: bool = True
    """Also solve every factor of the run offline (LM) and report it beside the online result."""

    def __post_init__(self) -> None:
        for name in ("relative_max_gap_s", "motion_error_fraction", "motion_floor_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"latency_s must be >= 0, got {self.latency_s}")
        if not (self.absolute or self.relative):
            raise ValueError("absolute / relative: name at least one pose estimate output")
        self.graph()  # validates the smoother's settings now, with their names

    def graph(self) -> FactorGraphConfig:
        """The smoother's settings."""
        return FactorGraphConfig(
            rate_hz=self.rate_hz, lag_s=self.lag_s, kernel=self.kernel, kernel_k=self.kernel_k,
            gate_probability=self.gate_probability,
            random_walk_mm_per_sqrt_s=self.random_walk_mm_per_sqrt_s,
            initial_sigma_mm=self.initial_sigma_mm)


@dataclass
class FuserState:
    """Run-time state: the graph, the measurements waiting for the next state, the command."""

    graph: FixedLagGraph
    pending: list[tuple[str, str, Any]] = field(default_factory=list)
    previous: dict[str, PoseEstimate] = field(default_factory=dict)
    command: np.ndarray | None = None
    model_mm: np.ndarray | None = None
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    filtered: dict[int, np.ndarray] = field(default_factory=dict)
    reported: dict[str, int] = field(default_factory=dict)


class GtsamFuserNode(Node):
    """Absolute and relative pose estimates + commanded motion in, FusedPose at rate_hz out."""

    def __init__(self, name: str, params: GtsamFuserParams, u0: np.ndarray | None) -> None:
        super().__init__(name)
        self.params = params
        self.model = params.kinematics.build() if params.kinematics else None
        self.u0 = u0
        self.sources: dict[str, str] = {}
        for i, src in enumerate(params.absolute):
            port = f"absolute{i}"
            self.sources[port] = src
            self.declare_input(port, PoseEstimate, feedthrough=False,
                               on_message=lambda c, m, s=src: self._queue(c, "abs", s, m))
        for i, src in enumerate(params.relative):
            port = f"relative{i}"
            self.sources[port] = src
            self.declare_input(port, PoseEstimate, feedthrough=False,
                               on_message=lambda c, m, s=src: self._queue(c, "rel", s, m))
        self.declare_input("command", ActuatorCommand, required=False, feedthrough=False,
                           on_message=self._on_command)
        self.declare_output("pose", FusedPose)
        self.declare_output("events", Event)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def _model_mm(self, u: np.ndarray) -> np.ndarray:
        assert self.model is not None
        return np.asarray(self.model.tip_position_mm(u), dtype=float)

    def initial_state(self, rng: np.random.Generator) -> Any:
        p = self.params
        if p.initial_position_mm is not None:
            start = np.asarray(p.initial_position_mm, dtype=float)
        elif self.model is not None and self.u0 is not None:
            start = self._model_mm(self.u0)
        else:
            start = np.zeros(3)
        state = FuserState(FixedLagGraph(p.graph(), start))
        if self.model is not None and self.u0 is not None:
            state.command = self.u0.copy()
            state.model_mm = self._model_mm(self.u0)
        return state

    def _queue(self, ctx: Context, kind: str, source: str, msg: Message) -> None:
        assert isinstance(msg, PoseEstimate)
        cov = np.asarray(msg.position_cov_mm2)
        if not (np.isfinite(msg.position_mm).all() and np.isfinite(cov).all()
                and np.all(np.linalg.eigvalsh(0.5 * (cov + cov.T)) > 0)):
            ctx.state.graph.counters.bump(ctx.state.graph.counters.invalid, source)
            return
        ctx.state.pending.append((kind, source, msg))

    def _on_command(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, ActuatorCommand)
        ctx.state.command = np.asarray(msg.position, dtype=float)

    def _motion(self, st: FuserState) -> tuple[np.ndarray | None, np.ndarray | None]:
        if self.model is None or st.command is None:
            return None, None
        now = self._model_mm(st.command)
        before = now if st.model_mm is None else st.model_mm
        st.model_mm = now
        d = now - before
        sigma = self.params.motion_floor_mm + self.params.motion_error_fraction * float(
            np.linalg.norm(d))
        return d, np.eye(3) * sigma ** 2

    def _tick(self, ctx: Context) -> None:
        st: FuserState = ctx.state
        g = st.graph
        k = g.k_latest + 1
        motion, cov = self._motion(st) if k > 0 else (None, None)
        g.add_state(k, motion, cov)
        pending, st.pending = sorted(st.pending, key=lambda x: x[2].t_sample_s), []
        for kind, source, msg in pending:
            if kind == "abs":
                if not g.add_position(msg.t_sample_s, msg.position_mm, msg.position_cov_mm2,
                                      source):
                    self._report(ctx, source)
                else:
                    st.rotation = np.asarray(msg.rotation)
            else:
                self._relative(g, st, source, msg)
        g.update()
        st.filtered[k] = g.estimate.copy()
        fused = FusedPose(t_sample_s=k * g.dt_s, position_mm=frozen_array(g.estimate),
                          rotation=frozen_array(st.rotation),
                          position_cov_mm2=frozen_array(g.cov),
                          dead_reckoning_s=k * g.dt_s - g.last_absolute_s)
        if self.params.latency_s > 0:
            ctx.schedule(self.params.latency_s, lambda c, m=fused: c.emit("pose", m))
        else:
            ctx.emit("pose", fused)

    def _relative(self, g: FixedLagGraph, st: FuserState, source: str,
                  msg: PoseEstimate) -> None:
        prev = st.previous.get(source)
        st.previous[source] = msg
        if prev is None or msg.t_sample_s - prev.t_sample_s > self.params.relative_max_gap_s:
            return
        d = np.asarray(msg.position_mm) - np.asarray(prev.position_mm)
        cov = np.asarray(msg.position_cov_mm2) + np.asarray(prev.position_cov_mm2)
        g.add_relative(prev.t_sample_s, msg.t_sample_s, d, cov, source)

    def _report(self, ctx: Context, source: str) -> None:
        """One event per rejection or late drop (counters are in the graph)."""
        c = ctx.state.graph.counters
        for kind, table in (("rejected", c.rejected), ("dropped_late", c.dropped_late)):
            n = table.get(source, 0)
            key = f"{kind}:{source}"
            if n > ctx.state.reported.get(key, 0):
                ctx.state.reported[key] = n
                ctx.emit("events", Event(t_sample_s=ctx.time_s, kind=kind, source=source,
                                         text=f"{source}: measurement {kind.replace('_', ' ')} "
                                              f"({n} so far)"))


class GtsamFixedLag(Estimator):
    """GTSAM fixed-lag smoothing of every pose estimate (registered as ``gtsam_fixed_lag``)."""

    Params: ClassVar[type] = GtsamFuserParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        u0 = np.array(ctx.plant.initial_position, dtype=float) if ctx.plant else None
        node = GtsamFuserNode(name, params, u0)
        ctx.builder.add(node)
        for port, src in node.sources.items():
            ctx.builder.connect(ctx.output(src, f"fusers.{name}.{port}"), f"{name}.{port}")
        return {"pose": f"{name}.pose", "events": f"{name}.events"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        out: dict[str, Any] = default_metrics(name, run)
        st = run.states.get(name)
        if not isinstance(st, FuserState):
            return out
        c = st.graph.counters
        for label, table in (("accepted", c.accepted), ("rejected", c.rejected),
                             ("dropped_late", c.dropped_late), ("relocked", c.relocked),
                             ("invalid", c.invalid)):
            out |= {f"{label}.{src}": float(n) for src, n in sorted(table.items())}
        poses = [m for m in run.messages(f"{name}.pose") if isinstance(m, FusedPose)]
        if poses:
            dr = np.array([m.dead_reckoning_s for m in poses])
            if np.any(np.isfinite(dr)):
                out["dead_reckoning_max_s"] = float(np.max(dr[np.isfinite(dr)]))
        if params.batch_reference and st.filtered:
            out |= _batch_figures(st, run)
        return out


def _batch_figures(st: FuserState, run: EstimateRun) -> dict[str, float]:
    """Offline LM over every factor, scored like the online output at the same grid times."""
    values = batch_solve(st.graph.log, st.filtered)
    ks = np.array(sorted(st.filtered))
    t = ks * st.graph.dt_s
    keep = (t >= run.start_s) & run.covered(t)
    if not np.any(keep):
        return {}
    ks, t = ks[keep], t[keep]
    truth, _ = run.truth_pose_at(t)
    batch = np.stack([values.atPoint3(X(int(k))) for k in ks])
    online = np.stack([st.filtered[int(k)] for k in ks])
    rmse_b = float(np.sqrt(np.mean(np.sum((batch - truth) ** 2, axis=1))))
    rmse_o = float(np.sqrt(np.mean(np.sum((online - truth) ** 2, axis=1))))
    return {"batch_rmse_mm": rmse_b, "online_vs_batch_rmse_ratio": rmse_o / max(rmse_b, 1e-12)}
