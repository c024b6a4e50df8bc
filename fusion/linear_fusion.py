"""``linear_eq6_38``: the thesis's camera-FBG fusion, a weighted linear combination (Eq. 6.38).

With ``e_S`` the SLAM frame's reprojection error (px), ``z_c`` the SLAM pose and ``z_w`` the
FBG-learned (ELM) pose, §6.4.3 takes

    z = z_c                                   e_S <= E_L
    z = w z_w + (1 - w) z_c,  w = K_S (e_S - E_L)   E_L < e_S < E_U
    z = z_w                                   e_S >= E_U

The printed middle case has ``- [1 - K_S (e_S - E_L)] z_c``, which is not a weighted mean and
jumps at both bounds; we take the evident intent, with ``K_S = 1 / (E_U - E_L)`` by default so
that ``w`` runs continuously from 0 to 1. The thesis gives no values for E_L, E_U: the defaults
(1 and 3 px) bracket the reprojection RMS our ``mono_slam`` reports while tracking well and
while failing. A lost or stale SLAM counts as ``e_S >= E_U`` (FBG only); with no FBG pose yet,
SLAM alone. Output at ``rate_hz`` from the latest of each; covariance ``w² P_w + (1 - w)² P_c``
(the thesis gives none; the two are treated as independent).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from fusion.vo.node import SlamStatus
from hil.components import AssemblyContext, Estimator
from hil.estimates import EstimateRun, default_metrics
from hil.messages import FusedPose, Message, PoseEstimate, frozen_array
from hil.node import Context, Node


@dataclass(frozen=True)
class LinearFusionParams:
    """Scenario table of ``linear_eq6_38``."""

    camera: str = "slam.pose"
    """The SLAM pose estimate z_c."""
    camera_status: str = "slam.status"
    """The SLAM's per-frame status (reprojection error e_S, tracking state)."""
    fbg: str = "fbg_elm.pose"
    """The FBG-learned pose estimate z_w."""
    lower_px: float = 1.0
    """E_L: at or below this reprojection error SLAM is trusted entirely (px)."""
    upper_px: float = 3.0
    """E_U: at or above it SLAM is discarded (px)."""
    gain_per_px: float = 0.0
    """K_S (1/px); 0 = 1 / (E_U - E_L), the continuous weight."""
    max_age_s: float = 0.2
    """A SLAM pose or status older than this counts as lost (s)."""
    rate_hz: float = 50.0

    def __post_init__(self) -> None:
        if not (0 <= self.lower_px < self.upper_px and math.isfinite(self.upper_px)):
            raise ValueError(f"lower_px, upper_px: expected 0 <= E_L < E_U, got {self.lower_px},"
                             f" {self.upper_px}")
        if self.gain_per_px < 0 or not self.max_age_s > 0 or not self.rate_hz > 0:
            raise ValueError("gain_per_px must be >= 0, max_age_s and rate_hz > 0")

    @property
    def k_s(self) -> float:
        return self.gain_per_px or 1.0 / (self.upper_px - self.lower_px)


def fbg_weight(e_s_px: float, params: LinearFusionParams) -> float:
    """The FBG share w of Eq. 6.38 for a reprojection error e_S (px); lost SLAM: inf -> 1."""
    if not e_s_px > params.lower_px:
        return 0.0
    if e_s_px >= params.upper_px:
        return 1.0
    return min(1.0, params.k_s * (e_s_px - params.lower_px))


class LinearFusionNode(Node):
    """Latest SLAM pose + status and latest FBG pose in, FusedPose at rate_hz out."""

    def __init__(self, name: str, params: LinearFusionParams) -> None:
        super().__init__(name)
        self.params = params
        self.declare_input("camera", PoseEstimate, feedthrough=False)
        self.declare_input("camera_status", SlamStatus, feedthrough=False)
        self.declare_input("fbg", PoseEstimate, feedthrough=False)
        self.declare_output("pose", FusedPose)
        self.declare_periodic(1.0 / params.rate_hz, self._tick)

    def initial_state(self, rng: np.random.Generator) -> Any:
        return {"weights": []}

    def _fresh(self, msg: Message | None, now: float) -> bool:
        return msg is not None and now - msg.t_sample_s <= self.params.max_age_s

    def _tick(self, ctx: Context) -> None:
        now = ctx.time_s
        cam, status, fbg = ctx.latest("camera"), ctx.latest("camera_status"), ctx.latest("fbg")
        cam_ok = (self._fresh(cam, now) and isinstance(status, SlamStatus)
                  and self._fresh(status, now) and status.state == "tracking")
        fbg_ok = self._fresh(fbg, now)
        if not (cam_ok or fbg_ok):
            return
        e_s = status.reprojection_rms_px if cam_ok and isinstance(status, SlamStatus) else math.inf
        w = fbg_weight(e_s, self.params) if fbg_ok else 0.0
        parts = [(w, fbg), (1.0 - w, cam)]
        pos = sum(wi * np.asarray(m.position_mm) for wi, m in parts if wi > 0 and m is not None)
        cov = sum(wi ** 2 * np.asarray(m.position_cov_mm2) for wi, m in parts
                  if wi > 0 and m is not None)
        main = fbg if w >= 0.5 else cam
        assert isinstance(main, PoseEstimate)
        t_sample = max(m.t_sample_s for wi, m in parts if wi > 0 and m is not None)
        ctx.state["weights"].append(w)
        ctx.emit("pose", FusedPose(t_sample_s=t_sample, position_mm=frozen_array(pos),
                                   rotation=main.rotation, position_cov_mm2=frozen_array(cov),
                                   dead_reckoning_s=0.0))


class LinearEq638(Estimator):
    """The thesis's linear camera-FBG fusion, Eq. 6.38 (registered as ``linear_eq6_38``)."""

    Params: ClassVar[type] = LinearFusionParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(LinearFusionNode(name, params))
        for port, src in (("camera", params.camera), ("camera_status", params.camera_status),
                          ("fbg", params.fbg)):
            ctx.builder.connect(ctx.output(src, f"fusers.{name}.{port}"), f"{name}.{port}")
        return {"pose": f"{name}.pose"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        out: dict[str, Any] = default_metrics(name, run)
        st = run.states.get(name)
        if isinstance(st, dict) and st.get("weights"):
            w = np.asarray(st["weights"])
            out |= {"fbg_weight_mean": float(np.mean(w)),
                    "slam_only_fraction": float(np.mean(w == 0.0)),
                    "fbg_only_fraction": float(np.mean(w == 1.0))}
        return out
