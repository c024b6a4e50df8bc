"""Scoring estimators against ground truth: the estimate log, truth at sample time, APE and NEES.

Every estimator and fuser output of a scenario is logged message by message (not only at
control steps), and the plant's ground truth is sampled at ``metrics.truth_rate_hz``. After the
run an `EstimateRun` gives each estimator's ``metrics`` hook its messages and the truth
interpolated at their *sample* times, so an estimate that arrives late is judged against the
world when its data were taken, not when it arrived.

Figures, as the field reports them:

* position error against truth at the sample time (RMSE / mean / max, mm);
* APE and RPE of the trajectory as defined by ``evo`` (Sturm et al.'s ATE/RPE): APE after an
  SE(3) Umeyama alignment, RPE over a one-second step;
* NEES, the normalised estimation error squared ``eᵀ P⁻¹ e`` (Bar-Shalom §5.4): for a consistent
  estimator its mean over ``n`` independent samples of dimension ``d`` lies in
  ``[χ²(α/2; nd) / n, χ²(1 - α/2; nd) / n]``. Errors of consecutive estimates are correlated
  (a filter or a slow drift), so the samples are thinned to one per autocorrelation time first.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp
from scipy.stats import chi2

from hil.messages import Message, PlantState, PoseEstimate
from hil.node import Context, Node
from hil.trace import Table

FloatArray = NDArray[np.float64]


# ------------------------------------------------------------------------------- NEES


def nees(errors: FloatArray, covs: FloatArray) -> FloatArray:
    """NEES ``eᵀ P⁻¹ e`` per sample: errors (n, d), covariances (n, d, d) -> (n,)."""
    e = np.asarray(errors, dtype=float)
    p = np.asarray(covs, dtype=float)
    if e.ndim != 2 or p.shape != (*e.shape, e.shape[1]):
        raise ValueError(f"nees: expected errors (n, d) and covariances (n, d, d), got "
                         f"{e.shape} and {p.shape}")
    return np.einsum("ni,ni->n", e, np.linalg.solve(p, e[..., None])[..., 0])


def decorrelation_step(errors: FloatArray, max_fraction: float = 0.1) -> int:
    """Samples between roughly independent errors: the first lag where every component's
    autocorrelation drops below 1/e (at most ``max_fraction`` of the samples)."""
    e = np.asarray(errors, dtype=float)
    n = len(e)
    if n < 4:
        return 1
    x = e - e.mean(axis=0)
    limit = max(1, int(n * max_fraction))
    step = 1
    for col in x.T:
        var = float(col @ col)
        if var <= 0:
            continue
        spec = np.fft.rfft(col, 2 * n)
        acf = np.fft.irfft(spec * np.conj(spec))[:n] / var
        below = np.nonzero(acf[1:limit + 1] < 1 / np.e)[0]
        step = max(step, int(below[0]) + 1 if len(below) else limit)
    return step


@dataclass(frozen=True)
class NeesResult:
    """Mean NEES of ``n_used`` thinned samples and its two-sided chi-square bounds."""

    mean: float
    lower: float
    upper: float
    n_used: int
    step: int
    inside: bool

    def as_dict(self, prefix: str = "nees") -> dict[str, float]:
        return {f"{prefix}_mean": self.mean, f"{prefix}_lower_95": self.lower,
                f"{prefix}_upper_95": self.upper, f"{prefix}_samples": float(self.n_used),
                f"{prefix}_consistent": float(self.inside)}


def nees_consistency(errors: FloatArray, covs: FloatArray, alpha: float = 0.05,
                     thin: bool = True) -> NeesResult:
    """Is the covariance consistent with the errors? Chi-square test of the mean NEES.

    ``errors`` (n, d), ``covs`` (n, d, d); samples with a non-finite error or covariance are
    left out. ``thin`` keeps one sample per autocorrelation time (see `decorrelation_step`).
    """
    e = np.asarray(errors, dtype=float)
    p = np.asarray(covs, dtype=float)
    ok = np.isfinite(e).all(axis=1) & np.isfinite(p).all(axis=(1, 2))
    e, p = e[ok], p[ok]
    if len(e) == 0:
        nan = float("nan")
        return NeesResult(nan, nan, nan, 0, 1, False)
    step = decorrelation_step(e) if thin else 1
    e, p = e[::step], p[::step]
    n, d = e.shape
    mean = float(np.mean(nees(e, p)))
    lower = float(chi2.ppf(alpha / 2, n * d) / n)
    upper = float(chi2.ppf(1 - alpha / 2, n * d) / n)
    return NeesResult(mean, lower, upper, n, step, bool(lower <= mean <= upper))


# ------------------------------------------------------------------------ logging node


@dataclass
class _LogState:
    messages: dict[str, list[Message]] = field(default_factory=dict)
    truth: list[PlantState] = field(default_factory=list)


class EstimateLog(Node):
    """Logs every message of the tapped estimate outputs and samples ground truth periodically.

    ``taps`` maps an output path (``"slam.pose"``) to its message type. Ground truth is read
    from the (sampled) plant state every ``1 / truth_rate_hz`` s, from t = 0.
    """

    def __init__(self, name: str, taps: Mapping[str, type[Message]],
                 truth_rate_hz: float) -> None:
        super().__init__(name)
        if not truth_rate_hz > 0:
            raise ValueError(f"truth_rate_hz must be > 0, got {truth_rate_hz}")
        self.ports = {path: self.port_name(path) for path in taps}
        for path, msg_type in taps.items():
            port = self.ports[path]
            self.declare_input(port, msg_type, required=False,
                               on_message=lambda ctx, msg, p=path: ctx.state.messages[p]
                               .append(msg))
        self.declare_input("truth", PlantState)
        self.declare_periodic(1.0 / truth_rate_hz, self._sample_truth)

    @staticmethod
    def port_name(path: str) -> str:
        return "log_" + path.replace(".", "_")

    def initial_state(self, rng: np.random.Generator) -> Any:
        return _LogState({path: [] for path in self.ports})

    def _sample_truth(self, ctx: Context) -> None:
        msg = ctx.latest("truth")
        if isinstance(msg, PlantState):
            ctx.state.truth.append(msg)


# -------------------------------------------------------------------------- the run


class EstimateRun:
    """What an estimator's ``metrics`` hook sees after a run (see module docstring)."""

    def __init__(self, messages: Mapping[str, Sequence[Message]], truth: Sequence[PlantState],
                 table: Table, ports: Mapping[str, Mapping[str, str]],
                 types: Mapping[str, type[Message]], start_s: float = 0.0,
                 scenario_dir: str = ".", states: Mapping[str, Any] | None = None) -> None:
        self._messages = messages
        self.states = dict(states or {})
        """Run-time state of each estimator node named like its estimator (e.g. the factors a
        fuser added, for an offline reference), for its own ``metrics`` hook."""
        self.ports = ports
        """Estimator name -> {output port: path} of every estimator and fuser of the run."""
        self.types = types
        """Output path -> the message type it declares."""
        self.table = table
        self.start_s = start_s
        """Estimates sampled before this time are not scored (``metrics.start_s``)."""
        self.scenario_dir = scenario_dir
        self.truth_t_s = np.array([m.t_sample_s for m in truth], dtype=float)
        if len(truth):
            self.truth_position_mm = np.stack([m.tip_position_mm for m in truth])
            self.truth_rotation = np.stack([m.tip_rotation for m in truth])
            shapes = {m.backbone_mm.shape for m in truth}
            self.truth_backbone_mm = (np.stack([m.backbone_mm for m in truth])
                                      if len(shapes) == 1 else np.empty((0, 0, 3)))
        else:
            self.truth_position_mm = np.empty((0, 3))
            self.truth_rotation = np.empty((0, 3, 3))
            self.truth_backbone_mm = np.empty((0, 0, 3))
        self._slerp: Slerp | None = None

    def messages(self, path: str) -> list[Message]:
        """Every message the output ``path`` (``"name.port"``) emitted, in arrival order."""
        if path not in self._messages:
            raise KeyError(f"no logged output {path!r}; logged: {sorted(self._messages)}")
        return list(self._messages[path])

    def covered(self, t_s: FloatArray) -> NDArray[np.bool_]:
        """Which times lie inside the sampled truth (interpolation, never extrapolation)."""
        t = np.asarray(t_s, dtype=float)
        if len(self.truth_t_s) < 2:
            return np.zeros(t.shape, dtype=bool)
        return (t >= self.truth_t_s[0]) & (t <= self.truth_t_s[-1])

    def truth_pose_at(self, t_s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """True tip position (n, 3) mm and rotation (n, 3, 3) at ``t_s`` (n,), interpolated
        (linear / slerp) between truth samples; times outside the samples are clamped."""
        t = np.clip(np.asarray(t_s, dtype=float), self.truth_t_s[0], self.truth_t_s[-1])
        pos = np.column_stack([np.interp(t, self.truth_t_s, self.truth_position_mm[:, i])
                               for i in range(3)])
        if self._slerp is None:
            self._slerp = Slerp(self.truth_t_s, Rotation.from_matrix(self.truth_rotation))
        return pos, self._slerp(t).as_matrix()


def _trajectory(t: FloatArray, pos: FloatArray, rot: FloatArray) -> Any:
    from evo.core.trajectory import PoseTrajectory3D

    quat_xyzw = Rotation.from_matrix(rot).as_quat()
    return PoseTrajectory3D(positions_xyz=pos, orientations_quat_wxyz=quat_xyzw[:, [3, 0, 1, 2]],
                            timestamps=t)


def trajectory_metrics(t: FloatArray, est_pos: FloatArray, est_rot: FloatArray,
                       ref_pos: FloatArray, ref_rot: FloatArray, prefix: str = "",
                       correct_scale: bool = False) -> dict[str, float]:
    """evo APE (translation, mm, after Umeyama SE(3) or Sim(3) alignment) and RPE over ~1 s.

    Poses are paired by index (``ref`` is the reference at the estimates' sample times). A
    reference without 3-D extent (a still or straight-line motion) cannot be aligned: the APE
    is then taken as it is, and ``ape_aligned`` is 0.
    """
    import copy

    from evo.core import metrics as evo_metrics
    from evo.core.geometry import GeometryException

    if len(t) < 3:
        return {}
    est, ref = _trajectory(t, est_pos, est_rot), _trajectory(t, ref_pos, ref_rot)
    aligned = copy.deepcopy(est)
    out: dict[str, float] = {f"{prefix}ape_aligned": 1.0}
    try:
        aligned.align(ref, correct_scale=correct_scale)
    except GeometryException:
        aligned, out[f"{prefix}ape_aligned"] = est, 0.0
    ape = evo_metrics.APE(evo_metrics.PoseRelation.translation_part)
    ape.process_data((ref, aligned))
    stats = ape.get_all_statistics()
    out |= {f"{prefix}ape_rmse_mm": float(stats["rmse"]), f"{prefix}ape_max_mm":
            float(stats["max"])}
    frames = max(1, int(round((len(t) - 1) / max(t[-1] - t[0], 1e-9))))  # ~1 s of estimates
    if len(t) > frames + 1:
        rpe = evo_metrics.RPE(evo_metrics.PoseRelation.translation_part, delta=frames,
                              delta_unit=evo_metrics.Unit.frames, all_pairs=False)
        rpe.process_data((ref, est))
        out[f"{prefix}rpe_rmse_mm_per_s"] = float(rpe.get_statistic(
            evo_metrics.StatisticsType.rmse))
    return out


def pose_metrics(run: EstimateRun, path: str) -> dict[str, float]:
    """Score the PoseEstimate messages of output ``path`` against truth at their sample times."""
    msgs = [m for m in run.messages(path)
            if isinstance(m, PoseEstimate) and m.t_sample_s >= run.start_s]
    out: dict[str, float] = {"estimates": float(len(msgs))}
    if not msgs:
        return out
    t = np.array([m.t_sample_s for m in msgs])
    keep = run.covered(t)
    if not np.any(keep):
        return out
    msgs = [m for m, k in zip(msgs, keep, strict=True) if k]
    t = t[keep]
    pos = np.stack([m.position_mm for m in msgs])
    rot = np.stack([m.rotation for m in msgs])
    cov = np.stack([m.position_cov_mm2 for m in msgs])
    lat = np.array([m.t_arrival_s - m.t_sample_s for m in msgs])
    true_pos, true_rot = run.truth_pose_at(t)
    err = pos - true_pos
    dist = np.linalg.norm(err, axis=1)
    out |= {"position_rmse_mm": float(np.sqrt(np.mean(dist ** 2))),
            "position_mean_mm": float(np.mean(dist)), "position_max_mm": float(np.max(dist))}
    if np.all(np.isfinite(lat)):
        out["latency_mean_s"] = round(float(np.mean(lat)), 9)  # no -4e-16 s from float sums
    out |= trajectory_metrics(t, pos, rot, true_pos, true_rot)
    out |= nees_consistency(err, cov).as_dict()
    return out


def default_metrics(name: str, run: EstimateRun) -> dict[str, float]:
    """Every PoseEstimate output of estimator ``name`` scored by `pose_metrics`.

    One pose output gives plain keys; several give ``<port>.<key>``.
    """
    ports = run.ports.get(name, {})
    poses = {port: path for port, path in ports.items()
             if issubclass(run.types.get(path, Message), PoseEstimate)}
    out: dict[str, float] = {}
    for port, path in poses.items():
        scores = pose_metrics(run, path)
        out |= scores if len(poses) == 1 else {f"{port}.{k}": v for k, v in scores.items()}
    return out
