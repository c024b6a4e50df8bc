"""How much of an estimator's error is slow, read without truth from its residual against a
reference (the EM tracker), for the fusers' bias states (`fusion.fuser_inputs`).

The residual ``r = estimate - reference`` (the reference interpolated at the estimate's sample
times) has the estimator's error ``b + e`` (a slow part ``b``, a white part ``e``) less the
reference's white noise. At lags of two frames and more the white parts have dropped out of
its autocovariance, which is then that of ``b``: ``c(l) ~ var(b) exp(-l dt / tau)``. A
straight-line fit of ``log c(l)`` over ``LAGS`` gives ``var(b)`` (extrapolated to lag 0) and
``tau``. The lag-0 variance less the reference's share (its stated variance, times
``(1-u)² + u²`` for the interpolation weight ``u``) is ``var(b) + var(e)``; their ratio is the
slow share ``f`` that the fusers' ``absolute_bias_fraction`` takes.

Lag 1 is left out: interpolating the reference between two of its samples makes neighbouring
residuals share its noise. Pairs that span a gap in the stream are not used. An axis whose
residual is mostly the reference's noise (the estimator better than the reference there) gives
NaN: the data do not say; one whose autocovariance does not decay over the fitted lags has
``tau = inf`` (slower than they can tell).

The share leans high when the reference's stated noise is larger than its real noise (too
much is taken off the lag-0 variance): a datasheet figure usually is.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from hil.messages import PoseEstimate

FloatArray = NDArray[np.float64]

#: Lags (in estimator samples) of the exponential fit.
LAGS = np.arange(2, 10)


def slow_error_share(t_s: FloatArray, estimate_mm: FloatArray, ref_t_s: FloatArray,
                     ref_mm: FloatArray, ref_cov_mm2: FloatArray, max_ref_gap_s: float = 0.1
                     ) -> dict[str, FloatArray]:
    """Per base-frame axis: ``share`` (the slow share f, 0-1), ``correlation_s`` (tau, s) and
    ``slow_var_mm2`` (var(b)); NaN where unreadable (module doc).

    ``t_s`` (n,), ``estimate_mm`` (n, 3); ``ref_t_s`` (m,) sorted, ``ref_mm`` (m, 3),
    ``ref_cov_mm2`` (m, 3, 3)."""
    nan = np.full(3, np.nan)
    out = {"share": nan.copy(), "correlation_s": nan.copy(), "slow_var_mm2": nan.copy()}
    j = np.searchsorted(ref_t_s, t_s)
    ok = (j > 0) & (j < len(ref_t_s))
    j = np.clip(j, 1, max(len(ref_t_s) - 1, 1))
    gap = ref_t_s[j] - ref_t_s[j - 1] if len(ref_t_s) > 1 else np.full(len(t_s), np.inf)
    ok &= gap <= max_ref_gap_s
    if ok.sum() < 4 * LAGS[-1]:
        return out
    t, est, j = t_s[ok], estimate_mm[ok], j[ok]
    u = ((t - ref_t_s[j - 1]) / (ref_t_s[j] - ref_t_s[j - 1]))[:, None]
    ref = (1 - u) * ref_mm[j - 1] + u * ref_mm[j]
    ref_var = (((1 - u) ** 2 + u ** 2)
               * np.diagonal(ref_cov_mm2, axis1=1, axis2=2)[j]).mean(axis=0)
    r = est - ref
    r = r - r.mean(axis=0)
    dt = float(np.median(np.diff(t)))
    cov0 = np.mean(r ** 2, axis=0)
    lagged = []
    for lag in LAGS:  # only pairs l samples apart in time too (no gap between them)
        pair = np.abs((t[lag:] - t[:-lag]) - lag * dt) < 0.5 * dt
        lagged.append(np.mean(r[lag:][pair] * r[:-lag][pair], axis=0) if pair.sum() > 10
                      else nan)
    c = np.array(lagged)  # (lags, 3)
    for axis in range(3):
        ca = c[:, axis]
        if not np.all(np.isfinite(ca) & (ca > 0)):
            continue
        slope, intercept = np.polyfit(LAGS * dt, np.log(ca), 1)
        total = cov0[axis] - ref_var[axis]
        if total < ref_var[axis]:  # mostly the reference's noise: the estimator is too good
            continue
        # no decay over the fitted lags: slower than they can tell (tau = inf), var(b) = c
        slow = float(np.exp(intercept)) if slope < 0 else float(np.mean(ca))
        out["slow_var_mm2"][axis] = slow
        out["correlation_s"][axis] = -1.0 / slope if slope < 0 else np.inf
        out["share"][axis] = min(slow / total, 1.0)
    return out


def share_metrics(estimates: Sequence[PoseEstimate], reference: Sequence[PoseEstimate],
                  start_s: float = 0.0) -> dict[str, float]:
    """`slow_error_share` of the estimates sampled from ``start_s`` on, against the reference
    stream, as metrics: ``error_slow_share.x`` ... ``error_correlation_s.z`` (NaN: unread)."""
    est = sorted((m for m in estimates if m.t_sample_s >= start_s), key=lambda m: m.t_sample_s)
    ref = sorted(reference, key=lambda m: m.t_sample_s)
    if len(est) < 4 * LAGS[-1] or len(ref) < 2:
        return {}
    fig = slow_error_share(np.array([m.t_sample_s for m in est]),
                           np.stack([m.position_mm for m in est]),
                           np.array([m.t_sample_s for m in ref]),
                           np.stack([m.position_mm for m in ref]),
                           np.stack([m.position_cov_mm2 for m in ref]))
    return {f"error_{label}.{ax}": float(fig[key][i])
            for label, key in (("slow_share", "share"), ("correlation_s", "correlation_s"))
            for i, ax in enumerate("xyz")}
