"""`fusion.residual.RunningResidual`: the reference's own error is taken off the residual.

Synthetic residuals at 40 Hz (an EM tracker's rate): the estimator's error is a slow AR(1)
(1/e time 1.5 s, 0.3 mm per axis), the reference's a known one, white (the datasheet's
0.45 mm per axis) or correlated (0.32 mm per axis, 1/e time 0.1 s), stated as such. The
covariance should be the estimator's own low-passed error, which the old figure (the whole
moment, ``subtract_reference=False``) overstates by the reference's share.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from fusion.residual import RunningResidual, less_reference

RATE_HZ = 40.0
DURATION_S = 600.0
SMOOTHING_S = 0.15


def _ar1(rng: np.random.Generator, n: int, std: float, tau_s: float) -> np.ndarray:
    """(n, 3) stationary AR(1) with per-axis std ``std`` and 1/e time ``tau_s`` (0: white)."""
    rho = math.exp(-1.0 / (RATE_HZ * tau_s)) if tau_s > 0 else 0.0
    w = rng.standard_normal((n, 3)) * std * math.sqrt(1 - rho ** 2)
    x = np.empty((n, 3))
    x[0] = rng.standard_normal(3) * std
    for k in range(1, n):
        x[k] = rho * x[k - 1] + w[k]
    return x


def _run(subtract: bool, est: np.ndarray, ref: np.ndarray, ref_cov: np.ndarray,
         ref_tau_s: float) -> dict[str, float]:
    """Time averages (mean per axis, mm²) of the stated covariance, of ``S - W`` before the
    floor, and of the estimator error's own low-passed moment (what it should state)."""
    res = RunningResidual(np.zeros((3, 3)), SMOOTHING_S, 0.98, 0.1, subtract,
                          reference_correlation_s=ref_tau_s)
    own = RunningResidual(np.zeros((3, 3)), SMOOTHING_S, 0.98, 0.1, False)
    out = {"stated": 0.0, "unfloored": 0.0, "own": 0.0}
    n = 0
    for k in range(len(est)):
        t = k / RATE_HZ
        res.add(t, est[k] - ref[k], ref_cov)
        own.add(t, est[k])
        if k >= 400 and k % 20 == 0:
            n += 1
            out["stated"] += np.trace(res.cov) / 3
            out["unfloored"] += np.trace(res.moment - res.reference_moment) / 3
            out["own"] += np.trace(own.cov) / 3
    return {key: v / n for key, v in out.items()}


@pytest.mark.parametrize(("ref_std", "ref_tau_s"), [(0.45, 0.0), (0.32, 0.1)])
def test_reference_share_is_taken_off(ref_std: float, ref_tau_s: float) -> None:
    rng = np.random.default_rng(7)
    n = int(DURATION_S * RATE_HZ)
    est = _ar1(rng, n, 0.3, 1.5)
    ref = _ar1(rng, n, ref_std, ref_tau_s)
    ref_cov = np.eye(3) * ref_std ** 2
    new = _run(True, est, ref, ref_cov, ref_tau_s)
    old = _run(False, est, ref, ref_cov, ref_tau_s)
    own = new["own"]
    # S - W is the estimator's own: the reference's share is the one taken off
    assert abs(new["unfloored"] / own - 1.0) < 0.06, new
    # the old figure counts the reference's share in; the new one is closer, never below it
    # (the floor C >= W lifts it where the running S scatters low)
    assert old["stated"] / own > 1.15, old
    assert 0.95 * own < new["stated"] < old["stated"], (new, old)

def test_floor_is_the_reference_share() -> None:
    """A perfect estimator cannot be shown better than the reference's low-passed noise."""
    rng = np.random.default_rng(3)
    n = int(60 * RATE_HZ)
    ref_cov = np.eye(3) * 0.2
    res = RunningResidual(np.zeros((3, 3)), SMOOTHING_S, 0.98, 0.1)
    for k, e in enumerate(_ar1(rng, n, math.sqrt(0.2), 0.0)):
        res.add(k / RATE_HZ, -e, ref_cov)
    a = math.exp(-1.0 / (RATE_HZ * SMOOTHING_S))
    share = 0.2 * (1 - a) / (1 + a)
    np.testing.assert_allclose(res.reference_moment, np.eye(3) * share, rtol=1e-6)
    # S scatters around W: where it is below 2 W the figure is W itself, never less
    assert np.all(np.linalg.eigvalsh(res.cov - res.reference_moment) > -1e-12)
    assert np.max(np.linalg.eigvalsh(res.cov)) < 3 * share


def test_less_reference() -> None:
    w = np.diag([0.01, 0.02, 0.04])
    s = np.diag([0.5, 0.03, 0.04])
    np.testing.assert_allclose(less_reference(s, w), np.diag([0.49, 0.02, 0.04]), atol=1e-12)
    np.testing.assert_array_equal(less_reference(s, np.zeros((3, 3))), s)  # nothing known
