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
        self.state_dim = 6 if self.scaled else 3
        """3: position states; 6: position and the motion's scale error."""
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
            sd = np.full(self.state_dim, c.initial_sigma_mm)
            sd[3:] = c.motion_scale_error
            guess = self._state(self.estimate, np.zeros(3))
            noise = gtsam.noiseModel.Diagonal.Sigmas(sd)
            prior = (gtsam.PriorFactorVector(X(0), guess, noise) if self.scaled
                     else gtsam.PriorFactorPoint3(X(0), guess, noise))
            self._add(prior, (0,))
        else:
            assert motion_cov_mm2 is not None
            d = np.asarray(motion_mm, dtype=float)
            cov = np.asarray(motion_cov_mm2, float)
            if self.scaled:
                self._add(self._scaled_motion(k, d, cov), (k - 1, k))
                phi = math.exp(-self.dt_s / c.motion_error_correlation_s)
                guess = self._state(self.estimate + (1 + phi * self.scale) * d, phi * self.scale)
            else:
                noise = gtsam.noiseModel.Gaussian.Covariance(cov)
                self._add(gtsam.BetweenFactorPoint3(X(k - 1), X(k), d, noise), (k - 1, k))
                guess = self.estimate + d
        self._values.insert(X(k), guess)
        self._stamps[X(k)] = k * self.dt_s
        self.k_latest = k

    def _scaled_motion(self, k: int, d: FloatArray, cov: FloatArray) -> gtsam.NonlinearFactor:
        """[x, s](k-1) -> [x, s](k): x(k) - x(k-1) - diag(d) s(k) = d + w and
        s(k) - φ s(k-1) = v (whitened rows), linear in both states."""
        c = self.config
        phi = math.exp(-self.dt_s / c.motion_error_correlation_s)
        w = np.linalg.inv(np.linalg.cholesky(cov))
        ws = 1.0 / (c.motion_scale_error * math.sqrt(1.0 - phi ** 2))
        a, b, rhs = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6)
        a[:3, :3], b[:3, :3], b[:3, 3:], rhs[:3] = -w, w, -w * d, w @ d
        a[3:, 3:], b[3:, 3:] = -phi * ws * np.eye(3), ws * np.eye(3)
        at = gtsam.Values()
        at.insert(X(k - 1), np.zeros(6))
        at.insert(X(k), np.zeros(6))
        lin = gtsam.JacobianFactor(X(k - 1), a, X(k), b, rhs, gtsam.noiseModel.Unit.Create(6))
        return gtsam.LinearContainerFactor(lin, at)

    def _state(self, position: FloatArray, scale: FloatArray) -> FloatArray:
        return np.concatenate([position, scale]) if self.scaled else np.asarray(position, float)

    def _position_noise(self, cov_mm2: FloatArray) -> gtsam.noiseModel.Base:
        """A position covariance as a state's noise (the scale part free)."""
        if not self.scaled:
            return gtsam.noiseModel.Gaussian.Covariance(cov_mm2)
        full = np.eye(6) * FREE_SIGMA ** 2
        full[:3, :3] = cov_mm2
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
                     source: str, gate_cov_mm2: FloatArray | None = None) -> bool:
        """An absolute tip position; False when rejected (gate) or dropped (too old).

        ``gate_cov_mm2``: the measurement's own error covariance for the innovation gate, when
        the factor's ``cov_mm2`` is larger for being correlated with its neighbours."""
        k = self._where(t_sample_s, source)
        if k is None:
            return False
        z = np.asarray(position_mm, dtype=float)
        cov = np.asarray(cov_mm2, dtype=float)
        innov = z - self.estimate
        g_cov = cov if gate_cov_mm2 is None else np.asarray(gate_cov_mm2, dtype=float)
        if self.gate.rejects(float(innov @ np.linalg.solve(g_cov + self.cov, innov)), source):
            return False
        noise = self._robust(self._position_noise(cov))
        factor = (gtsam.PriorFactorVector(X(k), self._state(z, np.zeros(3)), noise) if self.scaled
                  else gtsam.PriorFactorPoint3(X(k), z, noise))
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
        factor = (gtsam.BetweenFactorVector(X(k0), X(k1), self._state(d, np.zeros(3)), noise)
                  if self.scaled else gtsam.BetweenFactorPoint3(X(k0), X(k1), d, noise))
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
        if self.scaled:
            full = np.asarray(self.smoother.calculateEstimateVector(key), dtype=float)
            self.estimate, self.scale = full[:3], full[3:]
        else:
            self.estimate = np.asarray(self.smoother.calculateEstimatePoint3(key), dtype=float)
        self.cov = np.asarray(self.smoother.marginalCovariance(key), dtype=float)[:3, :3]

    def position(self, k: int) -> FloatArray:
        """The smoother's current estimate of state k's position (inside the window)."""
        if self.scaled:
            return np.asarray(self.smoother.calculateEstimateVector(X(k)), dtype=float)[:3]
        return np.asarray(self.smoother.calculateEstimatePoint3(X(k)), dtype=float)


def batch_solve(log: list[LoggedFactor], guesses: dict[int, FloatArray],
                state_dim: int = 3) -> gtsam.Values:
    """Offline reference: Levenberg-Marquardt over every logged factor of the run
    (``guesses``: grid index -> position; a 6-D state's scale part starts at zero)."""
    graph = gtsam.NonlinearFactorGraph()
    for f in log:
        graph.add(f.factor)
    values = gtsam.Values()
    for k, p in guesses.items():
        p = np.asarray(p, dtype=float)
        values.insert(X(k), p if state_dim == 3 else np.concatenate([p, np.zeros(3)]))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()


def position_in(values: gtsam.Values, k: int, state_dim: int = 3) -> FloatArray:
    """State k's position in a solution (`batch_solve`)."""
    if state_dim == 3:
        return np.asarray(values.atPoint3(X(k)), dtype=float)
    return np.asarray(values.atVector(X(k)), dtype=float)[:3]
