"""The fixed-lag factor graph: recovers a trajectory, rejects outliers, order-independent,
equals the batch solution when the window covers the run."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.factor_graph import FactorGraphConfig, FixedLagGraph, batch_solve, position_in

RATE = 50.0


def _truth(t: float) -> np.ndarray:
    return np.array([10 * np.sin(0.5 * t), 5 * np.cos(0.3 * t), 90.0 + t])


def _run(measurements: list[tuple[float, np.ndarray]], lag_s: float = 2.0,
         sigma: float = 0.5, order: str = "in", relinearize_mm: float = 0.25
         ) -> tuple[FixedLagGraph, dict[int, np.ndarray]]:
    config = FactorGraphConfig(rate_hz=RATE, lag_s=lag_s, relinearize_threshold_mm=relinearize_mm)
    g = FixedLagGraph(config, _truth(0.0))
    cov = np.eye(3) * sigma ** 2
    out: dict[int, np.ndarray] = {}
    by_tick: dict[int, list[tuple[float, np.ndarray]]] = {}
    for t, z in measurements:  # delivered 2 ticks late, as a slow estimator would be
        by_tick.setdefault(int(np.ceil(t * RATE)) + 2, []).append((t, z))
    for k in range(int(6 * RATE)):
        dp = _truth(k / RATE) - _truth((k - 1) / RATE)
        g.add_state(k, dp if k else None, np.eye(3) * 0.05 ** 2 if k else None)
        batch = by_tick.get(k, [])
        for t, z in (reversed(batch) if order == "reversed" else batch):
            g.add_position(t, z, cov, "sensor")
        g.update()
        out[k] = g.estimate
    return g, out


def _measurements(seed: int = 1, outlier_at: float | None = None) -> list[tuple[float, np.ndarray]]:
    rng = np.random.default_rng(seed)
    ms = []
    for t in np.arange(0.0, 5.9, 1 / 40):
        z = _truth(t) + rng.normal(0, 0.5, 3)
        if outlier_at is not None and abs(t - outlier_at) < 1e-9:
            z = z + [30.0, 0.0, 0.0]
        ms.append((float(t), z))
    return ms


def test_recovers_the_trajectory_within_the_measurement_noise() -> None:
    g, out = _run(_measurements())
    err = [np.linalg.norm(out[k] - _truth(k / RATE)) for k in range(50, len(out))]
    assert np.sqrt(np.mean(np.square(err))) < 0.5  # below one measurement's 0.87 mm 3-D RMS
    cov = g.cov
    assert np.all(np.linalg.eigvalsh(cov) > 0) and np.trace(cov) < 3 * 0.5 ** 2


def test_a_gross_outlier_is_rejected() -> None:
    g, out = _run(_measurements(outlier_at=3.0))
    assert g.gate.rejected == {"sensor": 1}
    err = max(np.linalg.norm(out[k] - _truth(k / RATE)) for k in range(50, len(out)))
    assert err < 2.0


def test_out_of_order_inserts_give_the_in_order_estimate() -> None:
    _, a = _run(_measurements(), order="in")
    _, b = _run(_measurements(), order="reversed")
    assert max(np.linalg.norm(a[k] - b[k]) for k in a) < 1e-6


def test_old_measurements_are_dropped_and_counted() -> None:
    g = FixedLagGraph(FactorGraphConfig(rate_hz=RATE, lag_s=0.5), np.zeros(3))
    for k in range(100):
        g.add_state(k)
    g.update()
    assert not g.add_position(0.2, np.zeros(3), np.eye(3), "late")
    assert g.counters.dropped_late == {"late": 1}
    assert g.add_position(1.9, np.zeros(3), np.eye(3), "fresh")


def test_batch_equals_fixed_lag_when_the_window_covers_the_run() -> None:
    g, out = _run(_measurements(), lag_s=10.0, relinearize_mm=1e-3)
    batch = batch_solve(g.log, out)
    k = max(out)
    # iSAM2 takes one Gauss-Newton step per update (the Huber weights make it nonlinear), LM
    # iterates to convergence: equal to a few µm, against 500 µm of measurement noise
    assert np.linalg.norm(position_in(batch, k) - out[k]) < 5e-3
    assert np.linalg.norm(position_in(batch, 100) - g.position(100)) < 5e-3


def test_config_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="lag_s"):
        FactorGraphConfig(rate_hz=50.0, lag_s=0.01)



def _scaled_run(lag_s: float, scale: float, relinearize_mm: float = 0.25
                ) -> tuple[FixedLagGraph, dict[int, np.ndarray]]:
    """The model's motion 25 % short on x (a wrong gain), a 10 Hz sensor with 0.5 mm noise."""
    rng = np.random.default_rng(2)
    config = FactorGraphConfig(rate_hz=RATE, lag_s=lag_s, relinearize_threshold_mm=relinearize_mm,
                               motion_scale_error=scale, motion_error_correlation_s=5.0)
    g = FixedLagGraph(config, _truth(0.0))
    out: dict[int, np.ndarray] = {}
    for k in range(int(6 * RATE)):
        t = k / RATE
        dp = (_truth(t) - _truth((k - 1) / RATE)) * [0.75, 1.0, 1.0]
        g.add_state(k, dp if k else None, np.eye(3) * 0.02 ** 2 if k else None)
        if k % 5 == 0:
            g.add_position(t, _truth(t) + rng.normal(0, 0.5, 3), np.eye(3) * 0.25, "em")
        g.update()
        out[k] = g.estimate
    return g, out


def test_a_correlated_motion_scale_error_is_estimated() -> None:
    g, out = _scaled_run(2.0, 0.3)
    _, white = _scaled_run(2.0, 0.0)
    err = [np.linalg.norm(out[k] - _truth(k / RATE)) for k in range(100, len(out))]
    err_white = [np.linalg.norm(white[k] - _truth(k / RATE)) for k in range(100, len(out))]
    assert np.sqrt(np.mean(np.square(err))) < 0.6 * np.sqrt(np.mean(np.square(err_white)))
    assert g.state_dim == 6
    assert abs(g.scale[0] - 1 / 0.75 + 1) < 0.15  # the model's motion is 1/0.75 short


def test_batch_equals_fixed_lag_with_scale_states() -> None:
    g, out = _scaled_run(10.0, 0.3, relinearize_mm=1e-3)  # as the white batch test
    batch = batch_solve(g.log, out, g.state_dim)
    k = max(out)
    assert np.linalg.norm(position_in(batch, k, 6) - out[k]) < 5e-3
    assert np.linalg.norm(position_in(batch, 100, 6) - g.position(100)) < 5e-3
