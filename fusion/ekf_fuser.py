"""``ekf``: the baseline filter over the same measurements, noise and process model (filterpy).

The state is the tip position (3,) mm with its covariance. Each fusion step predicts with the
nominal model's motion and its covariance (`fusion.fuser_inputs`; a random walk without a
model), then updates with every measurement that arrived since, in sample-time order, each with
its own covariance and the same innovation gate as the smoother. A filter has no past states:
a late measurement updates the present as if it were current (its latency becomes error), and a
relative motion ``Δ`` from a stream's previous estimate at ``t0`` is taken as a measurement
``x̂(t0) + Δ`` of the present with covariance ``cov(Δ) + P(t0)``, the usual loosely-coupled
shortcut that ignores the correlation with ``x̂(t0)``. The process and measurement models are
linear in the position, so the EKF is a linear Kalman filter here; ``filterpy.kalman`` does
the algebra.

With ``motion_scale_error > 0`` the last three states are the model motion's per-axis scale
error ``s`` (``x += (1 + s) ⊙ Δ``), a Gauss-Markov process as in the smoother. Each stream
with an ``absolute_bias_fraction`` adds its bias ``b`` (3,), ``b(k) = φ b(k-1) + v``, measured
as ``z = x + b + e``, as uncertain as the initial guess until the stream's first measurement,
which brings the stream's own bias prior (a pseudo-measurement ``b = 0``, as the smoother's
prior factor).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from filterpy.kalman import KalmanFilter

from fusion.fuser_inputs import (
    FuserInputParams,
    FuserNode,
    InputState,
    connect_fuser,
    counter_figures,
    dead_reckoning_figures,
    initial_actuators,
)
from fusion.gating import InnovationGate
from hil.components import AssemblyContext, Estimator
from hil.estimates import EstimateRun, default_metrics
from hil.messages import FusedPose, frozen_array
from hil.node import Context

#: Past filter states kept for relative measurements (s).
HISTORY_S = 2.0


@dataclass
class EkfState:
    """The filter, its recent past (for relative measurements) and the shared inputs."""

    kf: KalmanFilter
    inputs: InputState
    history: deque[tuple[float, np.ndarray, np.ndarray]] = field(default_factory=deque)
    gate: InnovationGate = field(default_factory=lambda: InnovationGate(0.9999))
    accepted: dict[str, int] = field(default_factory=dict)
    last_absolute_s: float = -np.inf
    bias_cov: dict[str, np.ndarray] = field(default_factory=dict)
    """Each bias stream's stationary bias covariance (mm²), from its newest measurement."""


class EkfNode(FuserNode):
    """Pose estimates + commanded motion in, FusedPose at rate_hz out (Kalman filter)."""

    def __init__(self, name: str, params: FuserInputParams, u0: np.ndarray | None) -> None:
        super().__init__(name, params, u0)
        self.scale_row = 3 if params.motion_scale_error > 0 else None
        first_bias = 3 if self.scale_row is None else 6
        self.bias_row = {src: first_bias + 3 * i for i, src in enumerate(self.biased)}
        dt = 1.0 / params.rate_hz
        self.bias_phi = {src: np.exp(-dt / np.asarray(tau)) for src, (_, tau) in
                         self.biased.items()}
        self.dim = first_bias + 3 * len(self.biased)

    def initial_state(self, rng: np.random.Generator) -> Any:
        n = self.dim
        kf = KalmanFilter(dim_x=n, dim_z=3)
        x = np.zeros(n)
        x[:3] = self.start_position()
        kf.x = x
        kf.P = np.eye(n)
        kf.P[:3, :3] = np.eye(3) * self.params.initial_sigma_mm ** 2
        if self.scale_row is not None:
            r = self.scale_row
            kf.P[r:r + 3, r:r + 3] = np.eye(3) * self.params.motion_scale_error ** 2
        for r in self.bias_row.values():
            kf.P[r:r + 3, r:r + 3] = self.unseen_bias_cov()
        kf.F = np.eye(n)
        kf.H = np.eye(3, n)
        return EkfState(kf, self.inputs_state(), gate=InnovationGate(self.params.gate_probability))

    def _predict(self, st: EkfState, motion: np.ndarray, q: np.ndarray) -> None:
        """The position by the model's motion (and its scale error), the scale error by its
        Gauss-Markov decay."""
        n = st.kf.dim_x
        f, big_q = np.eye(n), np.zeros((n, n))
        big_q[:3, :3] = q
        dt = 1.0 / self.params.rate_hz
        if self.scale_row is not None:
            r, pr = self.scale_row, self.params
            phi = float(np.exp(-dt / pr.motion_error_correlation_s))
            f[:3, r:r + 3] = np.diag(motion)
            f[r:r + 3, r:r + 3] *= phi
            big_q[r:r + 3, r:r + 3] = np.eye(3) * pr.motion_scale_error ** 2 * (1 - phi ** 2)
        for src, r in self.bias_row.items():
            phi_b = self.bias_phi[src]
            f[r:r + 3, r:r + 3] = np.diag(phi_b)
            root = np.sqrt(1.0 - phi_b ** 2)
            big_q[r:r + 3, r:r + 3] = st.bias_cov.get(src, self.unseen_bias_cov()) * np.outer(
                root, root)
        b = np.zeros((n, 3))
        b[:3] = np.eye(3)
        st.kf.predict(u=motion, B=b, F=f, Q=big_q)

    def _update(self, st: EkfState, z: np.ndarray, r: np.ndarray, source: str,
                gate_r: np.ndarray | None = None, bias_cov: np.ndarray | None = None) -> bool:
        """One position measurement ``z = x (+ b) + e``; False when the gate rejects it. A bias
        stream's first measurement first brings its bias prior ``bias_cov``."""
        kf = st.kf
        h = np.eye(3, kf.dim_x)
        row = self.bias_row.get(source)
        if row is not None:
            assert bias_cov is not None
            if source not in st.bias_cov:
                h_b = np.zeros((3, kf.dim_x))
                h_b[:, row:row + 3] = np.eye(3)
                kf.update(np.zeros(3), R=bias_cov, H=h_b)
            st.bias_cov[source] = bias_cov
            h[:, row:row + 3] = np.eye(3)
        innov = z - h @ kf.x
        g_r = r if gate_r is None else gate_r
        if st.gate.rejects(float(innov @ np.linalg.solve(h @ kf.P @ h.T + g_r, innov)), source):
            return False
        kf.update(z, R=r, H=h)
        st.accepted[source] = st.accepted.get(source, 0) + 1
        return True

    def unseen_bias_cov(self) -> np.ndarray:
        """A bias before its stream's first measurement: as uncertain as the initial guess."""
        return np.eye(3) * self.params.initial_sigma_mm ** 2

    def _past(self, st: EkfState, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """The filter's estimate and covariance at the step nearest ``t_s`` (None if gone)."""
        if not st.history or t_s < st.history[0][0] - 0.5 / self.params.rate_hz:
            return None
        times = np.array([h[0] for h in st.history])
        i = int(np.argmin(np.abs(times - t_s)))
        return st.history[i][1], st.history[i][2]

    def step(self, ctx: Context, t_s: float) -> None:
        st: EkfState = ctx.state
        kf, ins = st.kf, st.inputs
        motion, q = self.predicted_motion(ins)
        if motion is None:
            sigma = self.params.random_walk_mm_per_sqrt_s / np.sqrt(self.params.rate_hz)
            motion, q = np.zeros(3), np.eye(3) * sigma ** 2
        self._predict(st, motion, q)
        for p in self.take_pending(ins):
            m = p.msg
            if p.kind == "abs":
                cov, gate_cov, bias_cov = self.absolute_noise(ins, p.source, m)
                if self._update(st, np.asarray(m.position_mm, float), cov, p.source,
                                gate_r=gate_cov, bias_cov=bias_cov):
                    ins.rotation = np.asarray(m.rotation)
                    st.last_absolute_s = max(st.last_absolute_s, m.t_sample_s)
            else:
                assert p.previous is not None
                past = self._past(st, p.previous.t_sample_s)
                if past is not None:
                    d = np.asarray(m.position_mm) - np.asarray(p.previous.position_mm)
                    r = (np.asarray(m.position_cov_mm2) + np.asarray(p.previous.position_cov_mm2)
                         + past[1])
                    self._update(st, past[0] + d, r, p.source)
            self.report(ctx, "rejected", p.source, st.gate.rejected.get(p.source, 0))
        st.history.append((t_s, kf.x[:3].copy(), kf.P[:3, :3].copy()))
        while st.history and st.history[0][0] < t_s - HISTORY_S:
            st.history.popleft()
        self.emit_pose(ctx, FusedPose(
            t_sample_s=t_s, position_mm=frozen_array(kf.x[:3]),
            rotation=frozen_array(ins.rotation),
            position_cov_mm2=frozen_array(0.5 * (kf.P[:3, :3] + kf.P[:3, :3].T)),
            dead_reckoning_s=t_s - st.last_absolute_s))


class Ekf(Estimator):
    """Kalman-filter baseline over the same inputs as the smoother (registered as ``ekf``)."""

    Params: ClassVar[type] = FuserInputParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        return connect_fuser(EkfNode(name, params, initial_actuators(ctx)), name, ctx)

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        out: dict[str, Any] = default_metrics(name, run)
        st = run.states.get(name)
        if isinstance(st, EkfState):
            out |= counter_figures({"accepted": st.accepted, "rejected": st.gate.rejected,
                                    "relocked": st.gate.relocked, "invalid": st.inputs.invalid})
            out |= st.gate.nis_figures()
        out |= dead_reckoning_figures(run.messages(f"{name}.pose"))
        return out
