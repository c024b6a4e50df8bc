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
    batch = batch_solve(g.log, {k: g.guess_vector(p) for k, p in out.items()})
    k = max(out)
    assert np.linalg.norm(position_in(batch, k, 6) - out[k]) < 5e-3
    assert np.linalg.norm(position_in(batch, 100, 6) - g.position(100)) < 5e-3


def _biased_run(model: str, motion_sigma: float = 0.3, seconds: float = 20.0,
                lag_s: float = 2.0, relinearize_mm: float = 0.25, kernel: str = "huber"
                ) -> tuple[float, float, FixedLagGraph]:
    """A 30 Hz stream whose error is 80 % a Gauss-Markov bias (tau 1 s) and 20 % white, fused
    with a noisy motion model; returns RMSE (mm), mean NEES and the graph. ``model``: how the
    fuser treats the correlated error, "bias" (a state) or "inflate" (covariance x tau / dt)."""
    rng = np.random.default_rng(3)
    tau, f, sigma = 1.0, 0.8, 0.6
    biased = model == "bias"
    config = FactorGraphConfig(rate_hz=RATE, lag_s=lag_s, kernel=kernel,  # type: ignore[arg-type]
                               relinearize_threshold_mm=relinearize_mm,
                               bias_sources=("slam",) if biased else (),
                               bias_correlation_s=((tau, tau, tau),) if biased else ())
    g = FixedLagGraph(config, _truth(0.0))
    c = np.eye(3) * sigma ** 2
    phi = np.exp(-1 / 30 / tau)
    bias = rng.normal(0, np.sqrt(f) * sigma, 3)
    next_s, err, nees = 0.0, [], []
    for k in range(int(seconds * RATE)):
        t = k / RATE
        dp = _truth(t) - _truth((k - 1) / RATE) + rng.normal(0, motion_sigma, 3) if k else None
        g.add_state(k, dp, np.eye(3) * motion_sigma ** 2 if k else None)
        while next_s <= t:
            bias = phi * bias + rng.normal(0, np.sqrt(f * (1 - phi ** 2)) * sigma, 3)
            z = _truth(next_s) + bias + rng.normal(0, np.sqrt(1 - f) * sigma, 3)
            if biased:
                g.add_position(next_s, z, (1 - f) * c, "slam", bias_cov_mm2=f * c)
            else:
                g.add_position(next_s, z, c * tau * 30, "slam", gate_cov_mm2=c)
            next_s += 1 / 30
        g.update()
        if k >= 100:
            e = g.estimate - _truth(t)
            err.append(e @ e)
            nees.append(e @ np.linalg.solve(g.cov, e))
    return float(np.sqrt(np.mean(err))), float(np.mean(nees)), g


def test_a_bias_state_models_a_correlated_stream_better_than_inflation() -> None:
    rmse_bias, nees_bias, g = _biased_run("bias")
    rmse_inflated, nees_inflated, _ = _biased_run("inflate")
    assert g.state_dim == 6 and set(g.bias_cov) == {"slam"}
    # same measurements: the bias state is more accurate, and its covariance is consistent
    # (NEES ~3) where the inflation's is conservative (~2 here; 5 seeds: 2.0-2.2 vs 2.7-3.2)
    assert rmse_bias < 0.8 * rmse_inflated
    assert 2.3 < nees_bias < 4.5 and nees_inflated < nees_bias


def test_batch_equals_fixed_lag_with_bias_states() -> None:
    for kernel, k, tol in (("none", -1, 1e-6), ("huber", 100, 5e-3)):
        _, _, g = _biased_run("bias", seconds=4.0, lag_s=10.0, relinearize_mm=1e-3,
                              kernel=kernel)
        batch = batch_solve(g.log, {i: g.guess_vector(g.position(i))
                                    for i in range(g.k_latest + 1)})
        # the linear model exactly; with Huber weights, as the white batch test, a few µm
        # inside the window (the newest state's weights have had one Gauss-Newton step)
        k = g.k_latest if k < 0 else k
        assert np.linalg.norm(position_in(batch, k, g.state_dim) - g.position(k)) < tol


def test_a_bias_stream_needs_its_bias_covariance() -> None:
    g = FixedLagGraph(FactorGraphConfig(bias_sources=("slam",),
                                        bias_correlation_s=((1.0, 1.0, 1.0),)), np.zeros(3))
    g.add_state(0)
    with pytest.raises(ValueError, match="slam.*bias_cov_mm2"):
        g.add_position(0.0, np.zeros(3), np.eye(3), "slam")
    with pytest.raises(ValueError, match="bias_correlation_s"):
        FactorGraphConfig(bias_sources=("slam",), bias_correlation_s=())
