"""``covariance_weighted``: fuse the latest tip-position estimates by their covariances.

The static information filter of independent estimates of one position:
``P = (sum_i P_i^-1)^-1``, ``p = P sum_i P_i^-1 p_i`` — the linear fusion that Eq. 6.38 weights
by hand (SLAM vs FBG), here weighted by each estimator's own covariance. Only estimates whose
sample time is within ``max_age_s`` of the newest one take part, so a source that has stopped
(an occluded camera, a sensor out of volume) drops out instead of pulling the fused pose back.
Rotation is taken from the most certain estimate (smallest covariance trace). It publishes
whenever one of its inputs does, with the newest sample time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from hil.components import AssemblyContext, Estimator
from hil.messages import Message, PoseEstimate, frozen_array
from hil.node import Context, Node


@dataclass(frozen=True)
class WeightedParams:
    """Which estimates to fuse (scenario names) and how old one may be."""

    estimates: tuple[str, ...] = ()
    """Outputs to fuse, e.g. ``["em_front.pose", "em_back.pose"]`` (PoseEstimate each)."""
    max_age_s: float = 0.1
    """An estimate older than this, relative to the newest one, is left out (s)."""

    def __post_init__(self) -> None:
        if len(self.estimates) < 1:
            raise ValueError("estimates must name at least one PoseEstimate output")
        if not (math.isfinite(self.max_age_s) and self.max_age_s > 0):
            raise ValueError(f"max_age_s must be finite and > 0, got {self.max_age_s}")


class WeightedNode(Node):
    """Inputs ``in0`` ... ``in{n-1}`` (PoseEstimate), output ``pose`` (PoseEstimate)."""

    def __init__(self, name: str, n: int, max_age_s: float) -> None:
        super().__init__(name)
        self.n, self.max_age_s = n, max_age_s
        for i in range(n):
            self.declare_input(f"in{i}", PoseEstimate, on_message=self._on_estimate)
        self.declare_output("pose", PoseEstimate)

    def _on_estimate(self, ctx: Context, msg: Message) -> None:
        latest = [ctx.latest(f"in{i}") for i in range(self.n)]
        est = [m for m in latest if isinstance(m, PoseEstimate)
               and np.all(np.isfinite(m.position_cov_mm2))]
        if not est:
            return
        newest = max(m.t_sample_s for m in est)
        used = [m for m in est if newest - m.t_sample_s <= self.max_age_s]
        info = sum(np.linalg.inv(m.position_cov_mm2) for m in used)
        cov = np.linalg.inv(info)
        pos = cov @ sum(np.linalg.inv(m.position_cov_mm2) @ m.position_mm for m in used)
        best = min(used, key=lambda m: float(np.trace(m.position_cov_mm2)))
        ctx.emit("pose", PoseEstimate(t_sample_s=newest, position_mm=frozen_array(pos),
                                      rotation=best.rotation,
                                      position_cov_mm2=frozen_array(0.5 * (cov + cov.T))))


class CovarianceWeighted(Estimator):
    """Covariance-weighted fusion of tip positions (registered as a fuser)."""

    Params: ClassVar[type] = WeightedParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(WeightedNode(name, len(params.estimates), params.max_age_s))
        for i, src in enumerate(params.estimates):
            ctx.builder.connect(ctx.output(src, f"fusers.{name}.estimates[{i}]"), f"{name}.in{i}")
        return {"pose": f"{name}.pose"}
