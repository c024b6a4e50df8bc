"""The running covariance of an estimator's slowly varying error, from its residuals against
a reference (the FBG ELM and the SLAM both calibrate their stated covariance this way).

Each residual ``e = estimate - reference`` (taken before the estimator learns from that pair,
so out of sample) is low-passed with time constant ``smoothing_s``: the reference's own white
noise mostly averages out, the estimator's error (steady over ~1 mm of travel) stays. Their
exponentially weighted second moment ``S`` (weight ``forgetting`` per residual) is the
covariance of ``estimator error - reference error``, so it holds the reference's error too:
what of the reference's noise the low-pass lets through (``(1-a)/(1+a)`` of a white variance
for a filter step ``a = exp(-dt / smoothing_s)``: ~8 % at 40 Hz, 0.15 s; in ch6-occlusion the
EM's low-passed error is 14 % of the SLAM's ``S`` and 21 % of the ELM's, scored with truth).

So, with ``subtract_reference`` (default), each residual comes with the reference's stated
covariance ``R`` (its ``position_cov_mm2``: for the EM tip the datasheet RMS and the lever-arm
uncertainty, all the lab knows of it), and the same filter is run on it as on a white noise of
that covariance: ``V = a² V + (1-a)² R`` (restarted at ``R`` with the low-pass), weighted into
``W`` as the residuals are into ``S``. ``W`` is the reference's expected share of ``S`` and is
taken off: ``C = S - W``. A reference error known to be correlated in time (AR(1) from step to
step, 1/e time ``reference_correlation_s``) passes more: the recursion then carries the
filter's covariance with the latest reference error too. Why white: a reference error that
stays (a bias, a lever arm, a slow field distortion) is not in the residual, for the estimator
was aligned or trained on that reference and carries it too (it is a real error of the
estimate, which ``S`` cannot see and must not lose more of); only the reference's error that
the estimator does not share shows in ``S``, and the white part of the stated ``R`` is the
most of it a lab can argue without truth. Counting all of ``R`` as white (the lever-arm share
too) takes off a little too much, by ``(1-a)/(1+a)`` of that share.

Floor: in every direction ``C >= W``. A comparison against a reference whose noise leaves
``W`` after the low-pass cannot show an estimator error smaller than that (the residual's
scatter is then the reference's): the estimator never claims to be better than its
calibration can vouch for. In the generalised eigenbasis of ``(S, W)``, with eigenvalues
``mu`` (``S`` in units of ``W``), ``C`` has ``max(mu - 1, 1)``: ``S - W`` where ``S >= 2 W``,
``W`` below. ``subtract_reference = False`` gives ``S`` (the behaviour before).
A gap longer than ``max_gap_s`` between residuals restarts the low-pass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


def less_reference(moment: FloatArray, reference_moment: FloatArray) -> FloatArray:
    """``S - W`` with the floor ``W`` in every direction (module docstring), both (3, 3) mm².

    A ``W`` that is not positive definite (no or a degenerate reference figure) takes nothing
    off: ``S`` is returned, the conservative figure."""
    w = 0.5 * (reference_moment + reference_moment.T)
    try:
        np.linalg.cholesky(w)
    except np.linalg.LinAlgError:
        return moment
    mu, v = scipy.linalg.eigh(0.5 * (moment + moment.T), w)  # v.T w v = I, v.T S v = diag(mu)
    v_inv = np.linalg.inv(v)
    out = v_inv.T @ np.diag(np.maximum(mu - 1.0, 1.0)) @ v_inv
    return 0.5 * (out + out.T)


@dataclass
class RunningResidual:
    """State: the second moment ``S`` (3, 3) of the low-passed residual, the reference's share
    ``W`` of it, the low-passed residual, its reference noise and its time."""

    moment: FloatArray
    """``S``: EW second moment of the low-passed residual (mm²)."""
    smoothing_s: float
    forgetting: float
    max_gap_s: float
    subtract_reference: bool = True
    """Take the reference's expected share ``W`` off ``S`` (module docstring); False: ``S``."""
    reference_moment: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    """``W``: the same EW moment of the reference noise left in the low-passed residual."""
    smooth: FloatArray | None = None
    reference_correlation_s: float = 0.0
    """Correlation time (1/e, s) of the reference's error the estimator does not share, if
    the lab knows it (e.g. from the sensor at rest); 0: white (the EM tip's)."""
    smooth_noise: FloatArray | None = None
    """``V``: covariance of the reference noise in ``smooth`` (mm²)."""
    smooth_cross: FloatArray | None = None
    """Covariance of the reference noise in ``smooth`` with the latest reference noise."""
    last_t_s: float = -math.inf

    @property
    def cov(self) -> FloatArray:
        """The estimator's covariance (3, 3) mm²: ``S`` less the reference's share, floored."""
        if not self.subtract_reference:
            return self.moment
        return less_reference(self.moment, self.reference_moment)

    def restart(self, moment: FloatArray, reference_moment: FloatArray | None = None) -> None:
        """New moments (an estimator refitted on other residuals); the low-pass goes on."""
        self.moment = moment
        self.reference_moment = np.zeros((3, 3)) if reference_moment is None \
            else reference_moment

    def add(self, t_s: float, err: FloatArray, reference_cov: FloatArray | None = None) -> None:
        """One residual (3,) sampled at ``t_s``, with the reference's stated covariance there
        (3, 3) mm² (None: unknown, counted as 0)."""
        r = np.zeros((3, 3)) if reference_cov is None else np.asarray(reference_cov, float)
        dt = t_s - self.last_t_s
        if self.smooth is None or self.smooth_noise is None or self.smooth_cross is None \
                or dt > self.max_gap_s:
            self.smooth, self.smooth_noise, self.smooth_cross = err, r, r  # restart
        else:
            a = math.exp(-dt / self.smoothing_s) if dt > 0 else 1.0
            tau = self.reference_correlation_s
            rho = math.exp(-dt / tau) if tau > 0 and dt > 0 else (1.0 if tau > 0 else 0.0)
            # n_k = rho n_(k-1) + w_k, s_k = a s_(k-1) + (1-a) n_k: E[s_(k-1) n_k] = rho C
            c = rho * self.smooth_cross
            self.smooth_noise = a * a * self.smooth_noise + a * (1 - a) * (c + c.T) \
                + (1 - a) ** 2 * r
            self.smooth_cross = a * c + (1 - a) * r
            self.smooth = a * self.smooth + (1 - a) * err
        self.last_t_s = t_s
        g = self.forgetting
        self.moment = g * self.moment + (1 - g) * np.outer(self.smooth, self.smooth)
        self.reference_moment = g * self.reference_moment + (1 - g) * self.smooth_noise
