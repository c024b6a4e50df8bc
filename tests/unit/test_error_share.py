"""The slow share of an estimator's error, read from its residual against a noisy reference."""

from __future__ import annotations

import numpy as np

from fusion.error_share import share_metrics, slow_error_share
from hil.messages import PoseEstimate, frozen_array


def _streams(share: float, tau_s: float, seed: int = 1, seconds: float = 600.0):
    """A 30 Hz estimate with error b + e (var(b) = share, var(e) = 1 - share, mm²) and a 40 Hz
    reference with white noise of 0.3 mm² stated (and real)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / 30)
    phi = np.exp(-1 / 30 / tau_s)
    b = np.zeros((len(t), 3))
    b[0] = rng.normal(0, np.sqrt(share), 3)
    for i in range(1, len(t)):
        b[i] = phi * b[i - 1] + rng.normal(0, np.sqrt(share * (1 - phi ** 2)), 3)
    path = np.column_stack([10 * np.sin(0.2 * t), 5 * np.cos(0.1 * t), 0.5 * t])
    est = path + b + rng.normal(0, np.sqrt(1 - share), (len(t), 3))
    rt = np.arange(0, seconds, 1 / 40)
    rpath = np.column_stack([10 * np.sin(0.2 * rt), 5 * np.cos(0.1 * rt), 0.5 * rt])
    ref = rpath + rng.normal(0, np.sqrt(0.3), (len(rt), 3))
    return t, est, rt, ref, np.broadcast_to(np.eye(3) * 0.3, (len(rt), 3, 3))


def test_the_slow_share_and_its_time_are_read_without_truth() -> None:
    for share, tau in ((0.5, 1.0), (0.8, 0.4)):
        fig = slow_error_share(*_streams(share, tau))
        assert np.all(np.abs(fig["share"] - share) < 0.12), fig
        assert np.all(np.abs(fig["correlation_s"] / tau - 1) < 0.35), fig


def test_white_errors_have_no_slow_share_and_gaps_are_skipped() -> None:
    t, est, rt, ref, cov = _streams(1e-6, 1.0)
    keep = (t < 200) | (t > 260)  # a minute without estimates
    fig = slow_error_share(t[keep], est[keep], rt, ref, cov)
    assert np.all(~np.isfinite(fig["share"]) | (fig["share"] < 0.1)), fig


def test_metrics_name_the_axes_and_need_enough_samples() -> None:
    t, est, rt, ref, cov = _streams(0.5, 1.0, seconds=60.0)

    def msgs(ts: np.ndarray, ps: np.ndarray) -> list[PoseEstimate]:
        return [PoseEstimate(t_sample_s=float(a), position_mm=frozen_array(p),
                             rotation=frozen_array(np.eye(3)),
                             position_cov_mm2=frozen_array(np.eye(3) * 0.3))
                for a, p in zip(ts, ps, strict=True)]

    out = share_metrics(msgs(t, est), msgs(rt, ref), start_s=5.0)
    assert set(out) == {f"error_{k}.{a}" for k in ("slow_share", "correlation_s") for a in "xyz"}
    assert share_metrics(msgs(t[:10], est[:10]), msgs(rt, ref)) == {}
