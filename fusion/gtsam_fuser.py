"""``gtsam_fixed_lag``: the tip position fused from every pose estimate, in a factor graph.

Inputs as every fuser's (`fusion.fuser_inputs`). Every ``1 / rate_hz`` s a new state is added
with the predicted motion, the measurements that arrived since are attached at their sample
times (`fusion.factor_graph`), the smoother updates, and the newest position with its marginal
covariance goes out as a `FusedPose` with how long it has been dead-reckoning. Rejected and
too-late measurements go out as `Event` messages. After the run, ``metrics`` adds the counters
and the offline full-batch reference: Levenberg-Marquardt over every factor the run added,
scored at the same grid times.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from fusion.factor_graph import FactorGraphConfig, FixedLagGraph, batch_solve, position_in
from fusion.fuser_inputs import (
    FuserInputParams,
    FuserNode,
    InputState,
    connect_fuser,
    counter_figures,
    dead_reckoning_figures,
    initial_actuators,
)
from hil.components import AssemblyContext, Estimator
from hil.estimates import EstimateRun, default_metrics
from hil.messages import FusedPose, frozen_array
from hil.node import Context


@dataclass(frozen=True)
class GtsamFuserParams(FuserInputParams):
    """Scenario table of ``gtsam_fixed_lag``: the shared inputs plus the smoother's window."""

    lag_s: float = 2.0
    """Smoother window (s): later measurements are inserted at their time, older dropped."""
    kernel: Literal["huber", "cauchy", "none"] = "huber"
    kernel_k: float = 1.345
    """Robust kernel threshold on the whitened error (sigmas)."""
    relinearize_threshold_mm: float = 0.25
    """iSAM2 relinearises a state that moved more than this since its linearisation (mm);
    see `FactorGraphConfig`."""
    batch_reference: bool = True
    """Also solve every factor of the run offline (LM) and report it beside the online result."""
    thesis: Literal["", "occlusion", "lighting"] = ""
    """Print the thesis's SLAM -> Eq. 6.38 figures of §6.6.2.1 / §6.6.2.2 beside ours."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.graph()  # validates the smoother's settings now, with their names

    def graph(self) -> FactorGraphConfig:
        """The smoother's settings."""
        return FactorGraphConfig(
            rate_hz=self.rate_hz, lag_s=self.lag_s, kernel=self.kernel, kernel_k=self.kernel_k,
            gate_probability=self.gate_probability,
            random_walk_mm_per_sqrt_s=self.random_walk_mm_per_sqrt_s,
            initial_sigma_mm=self.initial_sigma_mm, motion_scale_error=self.motion_scale_error,
            motion_error_correlation_s=self.motion_error_correlation_s,
            bias_sources=tuple(self.bias_streams()),
            bias_correlation_s=tuple(tau for _, tau in self.bias_streams().values()),
            relinearize_threshold_mm=self.relinearize_threshold_mm)


#: The thesis's own results, SLAM alone -> its Eq. 6.38 fusion (mm), §6.6.2.1 and §6.6.2.2.
THESIS_FIGURES: dict[str, dict[str, float]] = {
    "occlusion": {"thesis_full_occlusion_slam_max_mm": 38.483,
                  "thesis_full_occlusion_fusion_max_mm": 4.747,
                  "thesis_partial_occlusion_slam_mean_mm": 1.694,
                  "thesis_partial_occlusion_fusion_mean_mm": 1.132},
    "lighting": {"thesis_slam_rmse_mm": 3.116, "thesis_fusion_rmse_mm": 1.324},
}


@dataclass
class FuserState:
    """Run-time state: the graph, the shared inputs, each step's filtered position."""

    graph: FixedLagGraph
    inputs: InputState
    filtered: dict[int, np.ndarray] = field(default_factory=dict)
    smoothed: dict[int, np.ndarray] = field(default_factory=dict)
    """Each state's estimate when it is about to leave the window (fixed-lag smoothed)."""


class GtsamFuserNode(FuserNode):
    """Pose estimates + commanded motion in, FusedPose at rate_hz out (fixed-lag smoothing)."""

    params: GtsamFuserParams

    def initial_state(self, rng: np.random.Generator) -> Any:
        return FuserState(FixedLagGraph(self.params.graph(), self.start_position()),
                          self.inputs_state())

    def step(self, ctx: Context, t_s: float) -> None:
        st: FuserState = ctx.state
        g, ins = st.graph, st.inputs
        k = g.k_latest + 1
        motion, cov = self.predicted_motion(ins) if k > 0 else (None, None)
        g.add_state(k, motion, cov)
        for p in self.take_pending(ins):
            m = p.msg
            if p.kind == "abs":
                cov, gate_cov, bias_cov = self.absolute_noise(ins, p.source, m)
                if g.add_position(m.t_sample_s, m.position_mm, cov, p.source,
                                  gate_cov_mm2=gate_cov, bias_cov_mm2=bias_cov):
                    ins.rotation = np.asarray(m.rotation)
            else:
                assert p.previous is not None
                d = np.asarray(m.position_mm) - np.asarray(p.previous.position_mm)
                c = np.asarray(m.position_cov_mm2) + np.asarray(p.previous.position_cov_mm2)
                g.add_relative(p.previous.t_sample_s, m.t_sample_s, d, c, p.source)
            for kind, table in (("rejected", g.gate.rejected),
                                ("dropped_late", g.counters.dropped_late)):
                self.report(ctx, kind, p.source, table.get(p.source, 0))
        g.update()
        st.filtered[k] = g.estimate.copy()
        oldest = g.oldest_alive()
        if oldest not in st.smoothed and oldest < k:
            st.smoothed[oldest] = g.position(oldest)
        self.emit_pose(ctx, FusedPose(
            t_sample_s=k * g.dt_s, position_mm=frozen_array(g.estimate),
            rotation=frozen_array(ins.rotation), position_cov_mm2=frozen_array(g.cov),
            dead_reckoning_s=k * g.dt_s - g.last_absolute_s))


class GtsamFixedLag(Estimator):
    """GTSAM fixed-lag smoothing of every pose estimate (registered as ``gtsam_fixed_lag``)."""

    Params: ClassVar[type] = GtsamFuserParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        return connect_fuser(GtsamFuserNode(name, params, initial_actuators(ctx)), name, ctx)

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        out: dict[str, Any] = default_metrics(name, run)
        st = run.states.get(name)
        if not isinstance(st, FuserState):
            return out
        c = st.graph.counters
        out |= counter_figures({"accepted": c.accepted, "rejected": st.graph.gate.rejected,
                                "dropped_late": c.dropped_late,
                                "relocked": st.graph.gate.relocked,
                                "invalid": st.inputs.invalid})
        out |= st.graph.gate.nis_figures()
        out |= dead_reckoning_figures(run.messages(f"{name}.pose"))
        out |= THESIS_FIGURES.get(params.thesis, {})
        if params.batch_reference and st.filtered:
            out |= _batch_figures(st, run)
        return out


def _batch_figures(st: FuserState, run: EstimateRun) -> dict[str, float]:
    """Offline LM over every factor, scored at the same grid times as the online output (the
    newest state at each step, what the controller gets) and as the fixed-lag smoothed one (each
    state when it leaves the window)."""
    dim = st.graph.state_dim
    values = batch_solve(st.graph.log, {k: st.graph.guess_vector(p)
                                        for k, p in st.filtered.items()})
    ks = np.array(sorted(st.filtered))
    t = ks * st.graph.dt_s
    keep = (t >= run.start_s) & run.covered(t)
    if not np.any(keep):
        return {}
    ks, t = ks[keep], t[keep]
    truth, _ = run.truth_pose_at(t)
    batch = np.stack([position_in(values, int(k), dim) for k in ks])
    online = np.stack([st.filtered[int(k)] for k in ks])
    rmse_b = _rmse(batch, truth)
    out = {"batch_rmse_mm": rmse_b,
           "online_vs_batch_rmse_ratio": _rmse(online, truth) / max(rmse_b, 1e-12)}
    lagged = [int(k) for k in ks if int(k) in st.smoothed]
    if lagged:  # the window's own smoothing: the estimate as each state leaves it
        sm = np.stack([st.smoothed[k] for k in lagged])
        tr, _ = run.truth_pose_at(np.array(lagged) * st.graph.dt_s)
        out |= {"fixed_lag_rmse_mm": _rmse(sm, tr),
                "fixed_lag_vs_batch_rmse_ratio": _rmse(sm, tr) / max(rmse_b, 1e-12)}
    return out


def _rmse(est: np.ndarray, truth: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((est - truth) ** 2, axis=1))))
