"""Fixed-lag factor-graph smoothing of the tip pose (GTSAM), measurement by measurement.

States are tip positions ``X(k)`` (``gtsam.Point3``, mm, base frame) on a fixed time grid
``t_k = k / rate_hz``. Every sensor of the thesis measures the tip position (the EM sensor also
its orientation, which the controllers do not use), and a position state keeps the motion
factors in the base frame, so an unobserved orientation cannot leak into the position.
Each step adds only the new factors (GTSAM's python examples): the motion between the two
newest states, and the measurements that arrived since, each attached to the state nearest
its *sample* time, so a late measurement lands where its data were taken:

* absolute positions (EM, FBG-ELM, FBG shape tip, aligned SLAM): ``PriorFactorPoint3`` on X(k);
* relative motion (consecutive SLAM/VO poses, the kinematic model's predicted motion from the
  actuators): ``BetweenFactorPoint3``;
* with a correlated model error (``motion_scale_error``), each state is ``[x, s]`` (6,): the
  position and the model motion's per-axis scale error, ``x(k) = x(k-1) + (1 + s(k)) ⊙ motion
  + w`` and ``s(k) = φ s(k-1) + v``, a Gauss-Markov process discretised exactly per step (the
  EKF's model). That factor is linear, kept as a ``LinearContainerFactor`` (exact); one key
  per step keeps the graph a chain, as cheap to eliminate as the position-only one. Position
  factors on such a state leave ``s`` free (`FREE_SIGMA`).
* with ``bias_sources``, each such absolute stream's error is ``b + e``: a slowly varying bias
  ``b`` (a SLAM map error, a learned model's error over a stretch of the path) plus white ``e``.
  The state then also holds, per stream, ``y = x + b``, what that stream would read without its
  white noise, with ``b = y - x`` a Gauss-Markov process of per-axis time constant tau
  (``b(k) = φ b(k-1) + v``, stationary covariance the stream's stated bias share). Its
  measurement is a prior on ``y`` alone, with the white covariance, so the robust kernel and
  the gate work as on any position; the gate then tests the innovation against ``ŷ``. Until a
  stream's first measurement its bias is as uncertain as the initial guess (stationary,
  ``initial_sigma_mm``); that measurement brings the stream's own bias prior.

Absolute factors carry a robust kernel (Huber or Cauchy) and are first gated on their
innovation: a measurement whose Mahalanobis distance to the current estimate exceeds the
``gate`` quantile is rejected and logged, not averaged in (a SLAM jump after relocalisation, an
EM sensor at the edge of the field). A measurement older than the smoother's window is counted
and dropped. The smoother is ``gtsam.IncrementalFixedLagSmoother`` (iSAM2 underneath); the
output is the newest state with its marginal covariance. Every factor is also kept (``log``) so
that an offline full-batch Levenberg-Marquardt over the whole run can be the reference.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np
from numpy.typing import NDArray

from fusion.gating import InnovationGate

FloatArray = NDArray[np.float64]


def X(k: int) -> int:  # noqa: N802 - GTSAM's symbol-key convention
    """Symbol key of the state at grid index ``k``."""
    return int(gtsam.symbol("x", k))



#: 1-sigma (dimensionless) a position factor on an ``[x, s]`` state gives its scale part:
#: information 1e-12 against the scale prior's ~25, so none in double precision terms.
FREE_SIGMA = 1e6


@dataclass(frozen=True)
class FactorGraphConfig:
    """Grid, window, robustness and the motion prior between states."""

    rate_hz: float = 50.0
    """State (and output) rate (Hz); a measurement attaches to the nearest grid time."""
    lag_s: float = 2.0
    """Smoother window (s): later measurements are inserted, older ones dropped."""
    kernel: Literal["huber", "cauchy", "none"] = "huber"
    kernel_k: float = 1.345
    """Robust kernel threshold on the whitened error (sigmas)."""
    gate_probability: float = 0.9999
    """Absolute measurements beyond this chi-square quantile of their innovation are rejected."""
    relock_after: int = 10
    """After this many rejections in a row from one source, its next measurement is taken
    anyway (the estimate, not the sensor, may be what went wrong)."""
    random_walk_mm_per_sqrt_s: float = 20.0
    """Position random walk between states when no motion is known (mm/√s)."""
    initial_sigma_mm: float = 50.0
    """Prior on the first state, about the initial guess (mm, per axis)."""
    motion_scale_error: float = 0.0
    """Stationary 1-sigma of the model motion's per-axis scale error (dimensionless), a state
    beside each position; 0 = no such state (position-only states)."""
    motion_error_correlation_s: float = 1.0
    """Correlation time of that scale error (s)."""
    bias_sources: tuple[str, ...] = ()
    """Absolute streams whose error has a Gauss-Markov bias state (module doc)."""
    bias_correlation_s: tuple[tuple[float, float, float], ...] = ()
    """Their bias correlation times per base-frame axis (s), in the same order."""
    relinearize_threshold_mm: float = 0.25
    """iSAM2 relinearises a state that moved more than this (mm), checked at every update.
    Every factor but the robust kernels is linear, so relinearising only refreshes the
    kernels' weights, which a move of half the finest sensor's sigma (~0.5 mm) barely changes:
    on ch6-lighting 0.05 -> 1 mm moves the fused RMSE by 0.5 µm, while 0.05 mm re-eliminates
    most of the window at every step (2x the mean update time, 4x the p99). The batch test
    uses 1e-3 mm to match Levenberg-Marquardt to ~1 µm."""

    def __post_init__(self) -> None:
        for name in ("rate_hz", "lag_s", "kernel_k", "random_walk_mm_per_sqrt_s",
                     "initial_sigma_mm", "motion_error_correlation_s",
                     "relinearize_threshold_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.gate_probability}")
        if not (math.isfinite(self.motion_scale_error) and self.motion_scale_error >= 0):
            raise ValueError(f"motion_scale_error must be finite and >= 0, got "
                             f"{self.motion_scale_error}")
        if len(self.bias_correlation_s) != len(self.bias_sources) or not all(
                len(t) == 3 and all(math.isfinite(v) and v > 0 for v in t)
                for t in self.bias_correlation_s):
            raise ValueError(f"bias_correlation_s: expected one [x, y, z] triple of times > 0 (s) "
                             f"per bias source {list(self.bias_sources)}, got "
                             f"{self.bias_correlation_s}")
        if self.lag_s * self.rate_hz < 2:
            raise ValueError(f"lag_s ({self.lag_s} s) must span at least 2 states at "
                             f"{self.rate_hz} Hz")


@dataclass
class Counters:
    """What happened to the measurements, per source name (rejections: ``FixedLagGraph.gate``)."""

    accepted: dict[str, int] = field(default_factory=dict)
    dropped_late: dict[str, int] = field(default_factory=dict)

    def bump(self, table: dict[str, int], source: str) -> None:
        table[source] = table.get(source, 0) + 1


@dataclass(frozen=True)
class LoggedFactor:
    """One factor as added (for the offline batch): its keys' grid indices and the factor."""

    ks: tuple[int, ...]
    factor: gtsam.NonlinearFactor


class FixedLagGraph:
    """The smoother and its bookkeeping: grid states, gates and counters."""

    def __init__(self, config: FactorGraphConfig, initial_mm: FloatArray) -> None:
        self.config = config
        self.dt_s = 1.0 / config.rate_hz
        isam = gtsam.ISAM2Params()
        isam.relinearizeSkip = 1
        isam.setRelinearizeThreshold(config.relinearize_threshold_mm)
        self.smoother = gtsam.IncrementalFixedLagSmoother(config.lag_s, isam)
        self.scaled = config.motion_scale_error > 0
        first_bias = 6 if self.scaled else 3
        self.bias_offset = {src: first_bias + 3 * i for i, src in enumerate(config.bias_sources)}
        """Where each bias stream's ``y`` block starts in the state vector."""
        self.bias_phi = {src: np.exp(-self.dt_s / np.asarray(tau, dtype=float))
                         for src, tau in zip(config.bias_sources, config.bias_correlation_s,
                                             strict=True)}
        self.state_dim = first_bias + 3 * len(config.bias_sources)
        """3: position states; + 3 for the motion's scale error; + 3 per bias stream."""
        self.vector = self.state_dim > 3
        self.bias_cov: dict[str, FloatArray] = {}
        """Each bias stream's stationary bias covariance (mm²), from its newest measurement."""
        self.k_latest = -1
        self.estimate = np.asarray(initial_mm, dtype=float).copy()
        self.cov = np.eye(3) * config.initial_sigma_mm ** 2
        self.counters = Counters()
        self.log: list[LoggedFactor] = []
        self.last_absolute_s = -math.inf
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._stamps: dict[int, float] = {}
        self.gate = InnovationGate(config.gate_probability, 3, config.relock_after)
        self.scale = np.zeros(3)
        """The newest state's scale-error estimate (zeros without ``motion_scale_error``)."""
        self.full = self.guess_vector(self.estimate)
        """The newest state's whole estimate (``state_dim``,)."""
        self.full_cov = np.eye(self.state_dim) * config.initial_sigma_mm ** 2

    # --------------------------------------------------------------------- grid
    def index(self, t_s: float) -> int:
        """Grid index nearest ``t_s``."""
        return int(round(t_s * self.config.rate_hz))

    def oldest_alive(self) -> int:
        """Oldest grid index still inside the window (measurements there are inserted)."""
        return max(0, self.k_latest - int(self.config.lag_s * self.config.rate_hz) + 1)

    def add_state(self, k: int, motion_mm: FloatArray | None = None,
                  motion_cov_mm2: FloatArray | None = None) -> None:
        """Create X(k) = X(k-1) + motion (k = k_latest + 1), with the motion's covariance, or a
        random walk when ``motion_mm`` is None. The first state gets the initial prior.

        With ``motion_scale_error`` the motion is scaled by the state's ``1 + s`` and
        ``motion_cov_mm2`` is that of the white error only."""
        if k != self.k_latest + 1:
            raise ValueError(f"states are added in order: expected {self.k_latest + 1}, got {k}")
        c = self.config
        if k > 0 and motion_mm is None:
            sigma = c.random_walk_mm_per_sqrt_s * math.sqrt(self.dt_s)
            motion_mm, motion_cov_mm2 = np.zeros(3), np.eye(3) * sigma ** 2
        if k == 0:
            sd = np.full(self.state_dim, FREE_SIGMA)  # each y: by its bias prior, below
            sd[:3] = c.initial_sigma_mm
            if self.scaled:
                sd[3:6] = c.motion_scale_error
            guess = self.guess_vector(self.estimate)
            noise = gtsam.noiseModel.Diagonal.Sigmas(sd)
            prior = (gtsam.PriorFactorVector(X(0), guess, noise) if self.vector
                     else gtsam.PriorFactorPoint3(X(0), guess, noise))
            self._add(prior, (0,))
            for at in self.bias_offset.values():
                self._bias_prior(0, at, self.unseen_bias_cov())
        else:
            assert motion_cov_mm2 is not None
            d = np.asarray(motion_mm, dtype=float)
            cov = np.asarray(motion_cov_mm2, float)
            if self.vector:
                self._add(self._vector_motion(k, d, cov), (k - 1, k))
                phi = math.exp(-self.dt_s / c.motion_error_correlation_s)
                s_next = phi * self.scale
                x_next = self.estimate + (1 + s_next) * d
                guess = self.guess_vector(x_next, s_next)
                for src, o in self.bias_offset.items():  # y = x + φ b
                    guess[o:o + 3] = x_next + self.bias_phi[src] * (
                        self.full[o:o + 3] - self.estimate)
            else:
                noise = gtsam.noiseModel.Gaussian.Covariance(cov)
                self._add(gtsam.BetweenFactorPoint3(X(k - 1), X(k), d, noise), (k - 1, k))
                guess = self.estimate + d
        self._values.insert(X(k), guess)
        self._stamps[X(k)] = k * self.dt_s
        self.k_latest = k

    def _vector_motion(self, k: int, d: FloatArray, cov: FloatArray) -> gtsam.NonlinearFactor:
        """state(k-1) -> state(k), whitened rows, linear in both states:
        ``x(k) - x(k-1) - diag(d) s(k) = d + w``, ``s(k) - φ s(k-1) = v`` and per bias stream
        ``(y - x)(k) - φ (y - x)(k-1) = v_b`` (its newest stated bias; `unseen_bias_cov`
        before any)."""
        c, n = self.config, self.state_dim
        w = np.linalg.inv(np.linalg.cholesky(cov))
        a, b, rhs = np.zeros((n, n)), np.zeros((n, n)), np.zeros(n)
        a[:3, :3], b[:3, :3], rhs[:3] = -w, w, w @ d
        if self.scaled:
            phi = math.exp(-self.dt_s / c.motion_error_correlation_s)
            ws = 1.0 / (c.motion_scale_error * math.sqrt(1.0 - phi ** 2))
            b[:3, 3:6] = -w * d
            a[3:6, 3:6], b[3:6, 3:6] = -phi * ws * np.eye(3), ws * np.eye(3)
        for src, o in self.bias_offset.items():
            phi_b = self.bias_phi[src]
            root = np.sqrt(1.0 - phi_b ** 2)
            q = self.bias_cov.get(src, self.unseen_bias_cov()) * np.outer(root, root)
            wb = np.linalg.inv(np.linalg.cholesky(q))
            rows = slice(o, o + 3)
            b[rows, o:o + 3], b[rows, :3] = wb, -wb
            a[rows, o:o + 3], a[rows, :3] = -wb * phi_b, wb * phi_b
        return self._linear([(k - 1, a), (k, b)], rhs)

    def _linear(self, blocks: list[tuple[int, FloatArray]], rhs: FloatArray
                ) -> gtsam.NonlinearFactor:
        """The whitened linear factor ``sum_i A_i state(k_i) = rhs`` on one or two states, kept
        exact (`LinearContainerFactor`: every state is a vector space)."""
        at = gtsam.Values()
        for k, _ in blocks:
            at.insert(X(k), np.zeros(self.state_dim))
        unit = gtsam.noiseModel.Unit.Create(len(rhs))
        if len(blocks) == 1:
            lin = gtsam.JacobianFactor(X(blocks[0][0]), blocks[0][1], rhs, unit)
        else:
            (k0, a0), (k1, a1) = blocks
            lin = gtsam.JacobianFactor(X(k0), a0, X(k1), a1, rhs, unit)
        return gtsam.LinearContainerFactor(lin, at)

    def unseen_bias_cov(self) -> FloatArray:
        """A bias stream's bias covariance before its first measurement (mm²): as uncertain as
        the initial guess, so that it neither constrains nor goes indeterminate."""
        return np.eye(3) * self.config.initial_sigma_mm ** 2

    def _bias_prior(self, k: int, at: int, cov_mm2: FloatArray) -> None:
        """``b = y - x ~ N(0, cov)`` on state k, for the bias block at ``at``."""
        lb = np.linalg.inv(np.linalg.cholesky(cov_mm2))
        a = np.zeros((3, self.state_dim))
        a[:, at:at + 3], a[:, :3] = lb, -lb
        self._add(self._linear([(k, a)], np.zeros(3)), (k,))

    def guess_vector(self, position: FloatArray, scale: FloatArray | None = None) -> FloatArray:
        """A whole state from a position: scale error ``scale`` (default 0), every ``y`` at the
        position (no bias)."""
        p = np.asarray(position, dtype=float)
        if not self.vector:
            return p.copy()
        v = np.tile(p, self.state_dim // 3)
        if self.scaled:
            v[3:6] = 0.0 if scale is None else scale
        return v

    def _position_noise(self, cov_mm2: FloatArray, at: int = 0) -> gtsam.noiseModel.Base:
        """A position covariance as a state's noise on the block starting at ``at`` (x: 0, a
        bias stream's y: its offset), the rest free."""
        if not self.vector:
            return gtsam.noiseModel.Gaussian.Covariance(cov_mm2)
        full = np.eye(self.state_dim) * FREE_SIGMA ** 2
        full[at:at + 3, at:at + 3] = cov_mm2
        return gtsam.noiseModel.Gaussian.Covariance(full)

    # -------------------------------------------------------------- measurements
    def _where(self, t_sample_s: float, source: str) -> int | None:
        """The grid index a measurement sampled at ``t_sample_s`` attaches to, or None (too old:
        counted as dropped). Measurements ahead of the newest state attach to it."""
        k = min(self.index(t_sample_s), self.k_latest)
        if k < self.oldest_alive() or k < 0:
            self.counters.bump(self.counters.dropped_late, source)
            return None
        return k

    def _robust(self, base: gtsam.noiseModel.Base) -> gtsam.noiseModel.Base:
        c = self.config
        if c.kernel == "none":
            return base
        m = (gtsam.noiseModel.mEstimator.Huber.Create(c.kernel_k) if c.kernel == "huber"
             else gtsam.noiseModel.mEstimator.Cauchy.Create(c.kernel_k))
        return gtsam.noiseModel.Robust.Create(m, base)

    def add_position(self, t_sample_s: float, position_mm: FloatArray, cov_mm2: FloatArray,
                     source: str, gate_cov_mm2: FloatArray | None = None,
                     bias_cov_mm2: FloatArray | None = None) -> bool:
        """An absolute tip position; False when rejected (gate) or dropped (too old).

        ``gate_cov_mm2``: the measurement's own error covariance for the innovation gate, when
        the factor's ``cov_mm2`` is larger for being correlated with its neighbours. For a bias
        stream (``bias_sources``) ``cov_mm2`` is its white share and ``bias_cov_mm2`` its
        stationary bias covariance (required)."""
        at = self.bias_offset.get(source, 0)
        if at and bias_cov_mm2 is None:
            raise ValueError(f"{source}: a bias stream's measurement needs its bias_cov_mm2")
        k = self._where(t_sample_s, source)
        if k is None:
            return False
        z = np.asarray(position_mm, dtype=float)
        cov = np.asarray(cov_mm2, dtype=float)
        g_cov = cov if gate_cov_mm2 is None else np.asarray(gate_cov_mm2, dtype=float)
        first = at > 0 and source not in self.bias_cov
        if at and not first:  # against what the stream should read, its bias included
            innov, p = z - self.full[at:at + 3], self.full_cov[at:at + 3, at:at + 3]
        else:
            innov, p = z - self.estimate, self.cov
        if at:
            bias = np.asarray(bias_cov_mm2, dtype=float)
            if first:  # the stream's own bias prior, b = y - x ~ N(0, B), from its first arrival
                self._bias_prior(k, at, bias)
                p = p + bias
            self.bias_cov[source] = bias
        if self.gate.rejects(float(innov @ np.linalg.solve(g_cov + p, innov)), source):
            return False
        noise = self._robust(self._position_noise(cov, at))
        if self.vector:
            m = np.zeros(self.state_dim)
            m[at:at + 3] = z
            factor = gtsam.PriorFactorVector(X(k), m, noise)
        else:
            factor = gtsam.PriorFactorPoint3(X(k), z, noise)
        self._add(factor, (k,))
        self.counters.bump(self.counters.accepted, source)
        self.last_absolute_s = max(self.last_absolute_s, t_sample_s)
        return True

    def add_relative(self, t0_s: float, t1_s: float, motion_mm: FloatArray,
                     cov_mm2: FloatArray, source: str) -> bool:
        """Relative motion (mm, base frame) from the state at ``t0_s`` to the one at ``t1_s``."""
        k0, k1 = self._where(t0_s, source), self._where(t1_s, source)
        if k0 is None or k1 is None or k0 == k1:
            return False
        noise = self._robust(self._position_noise(np.asarray(cov_mm2, float)))
        d = np.asarray(motion_mm, float)
        if self.vector:
            m = np.zeros(self.state_dim)
            m[:3] = d
            factor = gtsam.BetweenFactorVector(X(k0), X(k1), m, noise)
        else:
            factor = gtsam.BetweenFactorPoint3(X(k0), X(k1), d, noise)
        self._add(factor, (k0, k1))
        self.counters.bump(self.counters.accepted, source)
        return True

    def _add(self, factor: gtsam.NonlinearFactor, ks: tuple[int, ...]) -> None:
        self._graph.add(factor)
        self.log.append(LoggedFactor(ks, factor))

    # -------------------------------------------------------------------- solve
    def update(self) -> None:
        """Send the pending factors and states to the smoother; refresh the newest estimate."""
        if self.k_latest < 0:
            return
        stamps = gtsam.FixedLagSmootherKeyTimestampMap()
        for key, t in self._stamps.items():
            stamps.insert((key, t))
        self.smoother.update(self._graph, self._values, stamps)
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._stamps = {}
        key = X(self.k_latest)
        if self.vector:
            self.full = np.asarray(self.smoother.calculateEstimateVector(key), dtype=float)
            self.estimate = self.full[:3]
            if self.scaled:
                self.scale = self.full[3:6]
            self.full_cov = np.asarray(self.smoother.marginalCovariance(key), dtype=float)
            self.cov = self.full_cov[:3, :3]
        else:
            self.estimate = np.asarray(self.smoother.calculateEstimatePoint3(key), dtype=float)
            self.cov = np.asarray(self.smoother.marginalCovariance(key), dtype=float)
            self.full, self.full_cov = self.estimate, self.cov

    def position(self, k: int) -> FloatArray:
        """The smoother's current estimate of state k's position (inside the window)."""
        if self.vector:
            return np.asarray(self.smoother.calculateEstimateVector(X(k)), dtype=float)[:3]
        return np.asarray(self.smoother.calculateEstimatePoint3(X(k)), dtype=float)


def batch_solve(log: list[LoggedFactor], guesses: dict[int, FloatArray]) -> gtsam.Values:
    """Offline reference: Levenberg-Marquardt over every logged factor of the run
    (``guesses``: grid index -> whole state, `FixedLagGraph.guess_vector`)."""
    graph = gtsam.NonlinearFactorGraph()
    for f in log:
        graph.add(f.factor)
    values = gtsam.Values()
    for k, v in guesses.items():
        values.insert(X(k), np.asarray(v, dtype=float))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def position_in(values: gtsam.Values, k: int, state_dim: int = 3) -> FloatArray:
    """State k's position in a solution (`batch_solve`)."""
    if state_dim == 3:
        return np.asarray(values.atPoint3(X(k)), dtype=float)
    return np.asarray(values.atVector(X(k)), dtype=float)[:3]
