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
* with a correlated model error, the motion as ``X(k) = X(k-1) + (1 + S(k)) ⊙ motion + w``
  with a per-axis scale error ``S(k)`` (a Gauss-Markov state, `FixedLagGraph.add_state`);
  both factors are linear, kept as ``LinearContainerFactor`` (exact).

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



def S(k: int) -> int:  # noqa: N802 - GTSAM's symbol-key convention
    """Symbol key of the model motion's per-axis scale error for the step into grid index k."""
    return int(gtsam.symbol("s", k))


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
    relinearize_threshold_mm: float = 0.05
    """iSAM2 relinearises a state that moved more than this (mm), checked at every update, so
    the robust kernels' weights follow the estimate as a batch solution's would (to a few µm;
    1e-3 mm gets within ~1 µm at 3-5x the cost)."""

    def __post_init__(self) -> None:
        for name in ("rate_hz", "lag_s", "kernel_k", "random_walk_mm_per_sqrt_s",
                     "initial_sigma_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ValueError(f"gate_probability must be in (0.5, 1), got {self.gate_probability}")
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
        self.scale_values: dict[int, FloatArray] = {}
        """Each scale state's initial guess (key -> S), for the batch reference."""
        self._scaled: set[int] = set()
        self._scale_guess = np.zeros(3)
        self.scale_key: int | None = None
        """The newest scale-error state (motion_scale_error), None without."""

    # --------------------------------------------------------------------- grid
    def index(self, t_s: float) -> int:
        """Grid index nearest ``t_s``."""
        return int(round(t_s * self.config.rate_hz))

    def oldest_alive(self) -> int:
        """Oldest grid index still inside the window (measurements there are inserted)."""
        return max(0, self.k_latest - int(self.config.lag_s * self.config.rate_hz) + 1)

    def add_state(self, k: int, motion_mm: FloatArray | None = None,
                  motion_cov_mm2: FloatArray | None = None, scale_sigma: float = 0.0,
                  scale_tau_s: float = 0.0) -> None:
        """Create X(k) = X(k-1) + motion (k = k_latest + 1), with the motion's covariance, or a
        random walk when ``motion_mm`` is None. The first state gets the initial prior.

        ``scale_sigma > 0``: the motion has a per-axis scale error ``S(k)`` (dimensionless),
        ``X(k) = X(k-1) + (1 + S(k)) ⊙ motion + w``, ``S`` a Gauss-Markov process with
        stationary std ``scale_sigma`` and correlation time ``scale_tau_s``; ``motion_cov_mm2``
        is then that of the white ``w`` only."""
        if k > 0 and motion_mm is not None and scale_sigma > 0:
            self._add_scaled_motion(k, np.asarray(motion_mm, float),
                                    np.asarray(motion_cov_mm2, float), scale_sigma, scale_tau_s)
            return
        if k != self.k_latest + 1:
            raise ValueError(f"states are added in order: expected {self.k_latest + 1}, got {k}")
        if k == 0:
            noise = gtsam.noiseModel.Isotropic.Sigma(3, self.config.initial_sigma_mm)
            self._add(gtsam.PriorFactorPoint3(X(0), self.estimate, noise), (0,))
            guess = self.estimate
        else:
            if motion_mm is None:
                sigma = self.config.random_walk_mm_per_sqrt_s * math.sqrt(self.dt_s)
                motion_mm, motion_cov_mm2 = np.zeros(3), np.eye(3) * sigma ** 2
            assert motion_cov_mm2 is not None
            noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(motion_cov_mm2, float))
            motion = np.asarray(motion_mm, dtype=float)
            self._add(gtsam.BetweenFactorPoint3(X(k - 1), X(k), motion, noise), (k - 1, k))
            guess = self.estimate + motion
        self._values.insert(X(k), guess)
        self._stamps[X(k)] = k * self.dt_s
        self.k_latest = k

    def _add_scaled_motion(self, k: int, d: FloatArray, cov: FloatArray, sigma: float,
                           tau_s: float) -> None:
        """X(k) - X(k-1) - diag(d) S = d + w (linear), S the scale state of k's block.

        The scale is held over blocks of tau / 10 (its correlation across a block is 0.9), with
        a Gauss-Markov factor between consecutive blocks (a state per step cost ~1.3x more)."""
        if k != self.k_latest + 1:
            raise ValueError(f"states are added in order: expected {self.k_latest + 1}, got {k}")
        m = max(1, round(0.1 * tau_s / self.dt_s))
        k0 = k - k % m
        if k0 not in self._scaled:
            self._new_scale_block(k0, k0 - m, m * self.dt_s, sigma, tau_s)
        at = gtsam.Values()
        for key in (X(k - 1), X(k), S(k0)):
            at.insert(key, np.zeros(3))
        w = np.linalg.inv(np.linalg.cholesky(cov))
        lin = gtsam.JacobianFactor(X(k - 1), -w, X(k), w, S(k0), -w @ np.diag(d), w @ d,
                                   gtsam.noiseModel.Unit.Create(3))
        self._add(gtsam.LinearContainerFactor(lin, at), (k - 1, k))
        self.scale_key = S(k0)
        self._values.insert(X(k), self.estimate + (1 + self._scale_guess) * d)
        self._stamps[X(k)] = k * self.dt_s
        self.k_latest = k

    def _new_scale_block(self, k0: int, k_prev: int, block_s: float, sigma: float,
                         tau_s: float) -> None:
        """S(k0), chained to the previous block's state if it is still in the window, else
        with the stationary prior N(0, sigma²)."""
        if k_prev in self._scaled and k_prev >= self.oldest_alive():
            phi = math.exp(-block_s / tau_s)
            ws = np.eye(3) / (sigma * math.sqrt(1.0 - phi ** 2))
            at = gtsam.Values()
            at.insert(S(k_prev), np.zeros(3))
            at.insert(S(k0), np.zeros(3))
            gm = gtsam.JacobianFactor(S(k_prev), -phi * ws, S(k0), ws, np.zeros(3),
                                      gtsam.noiseModel.Unit.Create(3))
            self._add(gtsam.LinearContainerFactor(gm, at), (k_prev, k0))
            guess = phi * self._scale_guess
        else:
            self._add(gtsam.PriorFactorPoint3(S(k0), np.zeros(3),
                                              gtsam.noiseModel.Isotropic.Sigma(3, sigma)), (k0,))
            guess = np.zeros(3)
        self._scaled = {k0}
        self._scale_guess = guess
        self.scale_values[S(k0)] = guess
        self._values.insert(S(k0), guess)
        self._stamps[S(k0)] = k0 * self.dt_s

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
        noise = self._robust(gtsam.noiseModel.Gaussian.Covariance(cov))
        self._add(gtsam.PriorFactorPoint3(X(k), z, noise), (k,))
        self.counters.bump(self.counters.accepted, source)
        self.last_absolute_s = max(self.last_absolute_s, t_sample_s)
        return True

    def add_relative(self, t0_s: float, t1_s: float, motion_mm: FloatArray,
                     cov_mm2: FloatArray, source: str) -> bool:
        """Relative motion (mm, base frame) from the state at ``t0_s`` to the one at ``t1_s``."""
        k0, k1 = self._where(t0_s, source), self._where(t1_s, source)
        if k0 is None or k1 is None or k0 == k1:
            return False
        noise = self._robust(gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov_mm2, float)))
        self._add(gtsam.BetweenFactorPoint3(X(k0), X(k1), np.asarray(motion_mm, float), noise),
                  (k0, k1))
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
        if self.scale_key is not None:
            self._scale_guess = np.asarray(
                self.smoother.calculateEstimatePoint3(self.scale_key), dtype=float)
        self.estimate = np.asarray(self.smoother.calculateEstimatePoint3(key), dtype=float)
        self.cov = np.asarray(self.smoother.marginalCovariance(key), dtype=float)


def batch_solve(log: list[LoggedFactor], guesses: dict[int, FloatArray],
                extra: dict[int, FloatArray] | None = None) -> gtsam.Values:
    """Offline reference: Levenberg-Marquardt over every logged factor of the run
    (``guesses``: grid index -> X; ``extra``: key -> S, `FixedLagGraph.scale_values`)."""
    graph = gtsam.NonlinearFactorGraph()
    for f in log:
        graph.add(f.factor)
    values = gtsam.Values()
    for k, p in guesses.items():
        values.insert(X(k), np.asarray(p, dtype=float))
    for key, c in (extra or {}).items():
        values.insert(key, np.asarray(c, dtype=float))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    return gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
