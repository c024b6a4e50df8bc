"""The running covariance of an estimator's slowly varying error, from its residuals against
a reference (the FBG ELM and the SLAM both calibrate their stated covariance this way).

Each residual ``e = estimate - reference`` (taken before the estimator learns from that pair,
so out of sample) is low-passed with time constant ``smoothing_s``: the reference's own white
noise averages out, the estimator's error (steady over ~1 mm of travel) stays. Their
exponentially weighted second moment (weight ``forgetting`` per residual) is the covariance.
A gap longer than ``max_gap_s`` between residuals restarts the low-pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass
class RunningResidual:
    """State: the covariance (3, 3), the low-passed residual and its time."""

    cov: FloatArray
    smoothing_s: float
    forgetting: float
    max_gap_s: float
    smooth: FloatArray | None = None
    last_t_s: float = -math.inf

    def add(self, t_s: float, err: FloatArray) -> None:
        """One residual (3,) sampled at ``t_s``."""
        dt = t_s - self.last_t_s
        if self.smooth is None or dt > self.max_gap_s:
            self.smooth = err  # a gap in the reference: restart the smoothing
        else:
            a = math.exp(-dt / self.smoothing_s) if dt > 0 else 1.0
            self.smooth = a * self.smooth + (1 - a) * err
        self.last_t_s = t_s
        g = self.forgetting
        self.cov = g * self.cov + (1 - g) * np.outer(self.smooth, self.smooth)
