"""Camera-FBG weighted image motion (thesis §6.2.2.2, Eq. 6.6) and the image-space scoring.

``fbg_enhanced_motion``: for each template-matching step, the FBG network's motion over the
same interval, and the weighted estimate

    dz_p(k) = alpha·beta(k) · dz_c(k) + (1 - alpha·beta(k)) · dz_w(k)             (Eq. 6.6)

with the coherence beta of the match and alpha = 0.7 (the thesis's value; 0.6-0.8 made no
notable difference there). Its covariance is ``w² C_c + (1 - w)² C_w`` with ``w = alpha·beta``
(the two errors taken as independent). Outputs ``motion`` (dz_p, cumulative z_p) and ``fbg``
(dz_w alone on the same steps, for comparison).

Scoring (`score_motion`, used by every motion estimator's ``metrics`` hook): the true image
motion of a step is where the scene point on the centre ray at the step's start appears at its
end, projected with the true tip poses and the true scene plane (pinhole, like
`hil.tasks.ImageTargetParams.project`; truth is for scoring only). The accumulated error is the
estimated cumulative motion minus the true one, from ``score_start_s``; per path cycle its RMSE
and its final value (drift), as in thesis Fig. 6.8.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fusion.fbg_motion import CameraAlignedFbg, FbgMotionModel, load_model
from fusion.template_motion import Motion2dEstimate, MotionScoring
from hil.components import AssemblyContext, Estimator
from hil.messages import FloatArray, frozen_array
from hil.node import Context

PoseAt = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


# ------------------------------------------------------------------------------ scoring
def true_step_motion(pose_at: PoseAt, t_previous_s: FloatArray, t_s: FloatArray,
                     plane_z_mm: float, focal_px: float) -> FloatArray:
    """True image motion (n, 2) px of each step: the centre-ray scene point at the step's
    start, seen at its end (u right = tip x, v down = tip y). NaN if the ray misses the plane."""
    p0, r0 = pose_at(np.asarray(t_previous_s, dtype=float))
    p1, r1 = pose_at(np.asarray(t_s, dtype=float))
    axis = r0[:, :, 2]  # the optical axis (tip z) in the base frame
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (plane_z_mm - p0[:, 2]) / axis[:, 2]
        depth = np.where(depth > 0, depth, np.nan)
        point = p0 + depth[:, None] * axis
        cam = np.einsum("nji,nj->ni", r1, point - p1)  # R1^T (X - p1)
        return focal_px * cam[:, :2] / cam[:, 2:3]


def accumulated_error(dz_est: FloatArray, dz_true: FloatArray) -> FloatArray:
    """(n, 2) px: estimated minus true cumulative motion after each step."""
    return np.cumsum(np.asarray(dz_est) - np.asarray(dz_true), axis=0)


def score_motion(t_previous_s: FloatArray, t_s: FloatArray, dz_px: FloatArray,
                 pose_at: PoseAt, plane_z_mm: float, focal_px: float, start_s: float = 0.0,
                 cycle_s: float = 0.0) -> dict[str, float]:
    """Accumulated image-space error of a motion estimate against the true motion.

    Steps starting before ``start_s`` are left out; cycles are ``[c·cycle_s, (c+1)·cycle_s)``
    of the step end time (``cycle_s`` = 0: one window). Keys: ``rmse_px`` (RMS of the
    accumulated error norm), ``drift_px`` (its norm after the last step), ``path_px`` (length
    of the true image path), ``cycleN.rmse_px``, ``cycleN.drift_px``, ``steps``.
    """
    t_prev, t = np.asarray(t_previous_s, dtype=float), np.asarray(t_s, dtype=float)
    keep = t_prev >= start_s - 1e-9
    out: dict[str, float] = {"steps": float(np.count_nonzero(keep))}
    if not np.any(keep):
        return out
    t_prev, t, dz = t_prev[keep], t[keep], np.asarray(dz_px, dtype=float)[keep]
    true = true_step_motion(pose_at, t_prev, t, plane_z_mm, focal_px)
    ok = np.all(np.isfinite(true), axis=1) & np.all(np.isfinite(dz), axis=1)
    t, dz, true = t[ok], dz[ok], true[ok]
    if len(t) == 0:
        return out
    err = np.linalg.norm(accumulated_error(dz, true), axis=1)
    out |= {"rmse_px": float(np.sqrt(np.mean(err**2))), "drift_px": float(err[-1]),
            "path_px": float(np.sum(np.linalg.norm(true, axis=1)))}
    if cycle_s > 0:
        cycle = np.floor(t / cycle_s).astype(int)
        for c in np.unique(cycle):
            e = err[cycle == c]
            out[f"cycle{c + 1}.rmse_px"] = float(np.sqrt(np.mean(e**2)))
            out[f"cycle{c + 1}.drift_px"] = float(e[-1])
    return out


def score_messages(msgs: list[Any], pose_at: PoseAt, params: Any) -> dict[str, float]:
    """`score_motion` of a list of Motion2dEstimate with a params' ``truth_*`` / scoring keys."""
    msgs = [m for m in msgs if isinstance(m, Motion2dEstimate)]
    if not msgs:
        return {"steps": 0.0}
    out = score_motion(np.array([m.t_previous_s for m in msgs]),
                       np.array([m.t_sample_s for m in msgs]),
                       np.stack([m.dz_px for m in msgs]), pose_at, params.truth_plane_z_mm,
                       params.truth_focal_px, params.score_start_s, params.cycle_s)
    beta = np.array([m.beta for m in msgs], dtype=float)
    if np.any(np.isfinite(beta)):
        out["beta_mean"] = float(np.nanmean(beta))
        out["beta_min"] = float(np.nanmin(beta))
    return out


def score_run(run: Any, path: str, params: Any) -> dict[str, float]:
    """Score the output ``path`` of a run (`hil.estimates.EstimateRun`)."""
    if len(run.truth_t_s) < 2:
        return {"steps": 0.0}
    return score_messages(run.messages(path), run.truth_pose_at, params)


# ------------------------------------------------------------------- the weighted estimate
def weighted_motion(dz_camera_px: FloatArray, beta: float, dz_fbg_px: FloatArray,
                    alpha: float) -> tuple[FloatArray, float]:
    """Eq. 6.6: (dz_p, w) with w = alpha·beta clipped to [0, 1] (beta NaN counts as 0)."""
    w = alpha * beta if math.isfinite(beta) else 0.0
    w = min(max(w, 0.0), 1.0)
    return w * np.asarray(dz_camera_px) + (1.0 - w) * np.asarray(dz_fbg_px), w


@dataclass(frozen=True)
class FbgEnhancedMotionParams(MotionScoring):
    """Inputs, model file and the weight alpha of Eq. 6.6; ``truth_*`` for scoring only."""

    camera: str = "template.motion"
    """The template-matching output (``<estimator>.motion``)."""
    peaks: str = "fbg.peaks"
    """The helical FBG fiber's interrogator output (``<device>.peaks``)."""
    calibration: str = ""
    """Model file from ``hil calibrate fbg-motion`` (relative to the scenario's folder)."""
    alpha: float = 0.7
    """Share of the coherence in the camera's weight (thesis: 0.7)."""
    latency_s: float = 0.001
    """Processing latency after the camera estimate and its FBG scans are in (s)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if not (math.isfinite(self.alpha) and 0 <= self.alpha <= 1):
            raise ValueError(f"alpha must be in [0, 1], got {self.alpha}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"latency_s must be finite and >= 0, got {self.latency_s}")


class FbgEnhancedMotionNode(CameraAlignedFbg):
    """Template motion + FBG scans in; Eq. 6.6 (``motion``) and FBG-only (``fbg``) out."""

    def __init__(self, name: str, model: FbgMotionModel, alpha: float, latency_s: float) -> None:
        super().__init__(name)
        self.model, self.alpha, self.latency_s = model, alpha, latency_s
        self.cov_w = np.diag(np.asarray(model.residual_px, dtype=float) ** 2)
        self.declare_output("motion", Motion2dEstimate)
        self.declare_output("fbg", Motion2dEstimate)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return super().initial_state(rng) | {"z_p": np.zeros(2), "z_w": np.zeros(2)}

    def on_step(self, ctx: Context, cam: Motion2dEstimate, lambda_pm: FloatArray,
                previous_pm: FloatArray) -> None:
        s = ctx.state
        dz_w = self.model.predict(lambda_pm - previous_pm, lambda_pm)[0]
        dz_p, w = weighted_motion(cam.dz_px, cam.beta, dz_w, self.alpha)
        s["z_p"], s["z_w"] = s["z_p"] + dz_p, s["z_w"] + dz_w
        cov = w**2 * np.asarray(cam.cov_px2) + (1 - w) ** 2 * self.cov_w
        fused = Motion2dEstimate(t_sample_s=cam.t_sample_s, t_previous_s=cam.t_previous_s,
                                 dz_px=frozen_array(dz_p), beta=cam.beta,
                                 z_px=frozen_array(s["z_p"]), cov_px2=frozen_array(cov))
        fbg = Motion2dEstimate(t_sample_s=cam.t_sample_s, t_previous_s=cam.t_previous_s,
                               dz_px=frozen_array(dz_w), beta=math.nan,
                               z_px=frozen_array(s["z_w"]), cov_px2=frozen_array(self.cov_w))

        def emit(c: Context) -> None:
            c.emit("motion", fused)
            c.emit("fbg", fbg)

        ctx.schedule(self.latency_s, emit)


class FbgEnhancedMotion(Estimator):
    """Eq. 6.6: camera motion weighted by alpha·beta, the FBG network's for the rest."""

    Params: ClassVar[type] = FbgEnhancedMotionParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        model = load_model(params.calibration, ctx.scenario_dir, f"estimators.{name}")
        ctx.builder.add(FbgEnhancedMotionNode(name, model, params.alpha, params.latency_s))
        ctx.builder.connect(ctx.output(params.camera, f"estimators.{name}.camera"),
                            f"{name}.camera")
        ctx.builder.connect(ctx.output(params.peaks, f"estimators.{name}.peaks"),
                            f"{name}.peaks")
        return {"motion": f"{name}.motion", "fbg": f"{name}.fbg"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: Any) -> dict[str, float | int | str]:
        """The weighted motion, FBG alone and the camera input, scored on the same truth;
        ``cut_pct``: how much Eq. 6.6 cuts the template-only error (RMSE, per cycle)."""
        if len(run.truth_t_s) < 2:
            return {"steps": 0}
        fused = score_messages(run.messages(f"{name}.motion"), run.truth_pose_at, params)
        fbg = score_messages(run.messages(f"{name}.fbg"), run.truth_pose_at, params)
        cam = score_messages(run.messages(params.camera), run.truth_pose_at, params)
        out: dict[str, float | int | str] = dict(fused)
        out |= {f"fbg_only.{k}": v for k, v in fbg.items()}
        out |= {f"template_only.{k}": v for k, v in cam.items()}
        for key in [k for k in fused if k.endswith("rmse_px") or k.endswith("drift_px")]:
            base = cam.get(key)
            if base:
                out[f"vs_template.{key}"] = fused[key] / base
        if cam.get("rmse_px"):
            out["cut_pct"] = 100.0 * (1.0 - fused["rmse_px"] / cam["rmse_px"])
        return out
