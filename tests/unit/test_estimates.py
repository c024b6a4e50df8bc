"""Scoring estimators: NEES consistency, truth at sample time, evo APE/RPE, the run's JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.estimates import (
    EstimateRun,
    decorrelation_step,
    nees,
    nees_consistency,
    trajectory_metrics,
)
from hil.messages import PlantState, PoseEstimate, frozen_array

ROOT = Path(__file__).resolve().parents[2]


def test_nees_of_known_errors() -> None:
    e = np.array([[1.0, 0.0], [0.0, 2.0]])
    p = np.array([np.eye(2), np.diag([1.0, 4.0])])
    assert nees(e, p) == pytest.approx([1.0, 1.0])
    with pytest.raises(ValueError, match="expected errors"):
        nees(e, p[:, :1])


def test_consistent_covariance_passes_and_a_wrong_one_fails() -> None:
    rng = np.random.default_rng(3)
    cov = np.array([[0.5, 0.1, 0.0], [0.1, 0.3, 0.0], [0.0, 0.0, 0.2]])
    e = rng.multivariate_normal(np.zeros(3), cov, size=2000)
    covs = np.broadcast_to(cov, (2000, 3, 3))
    good = nees_consistency(e, covs)
    assert good.inside and good.lower < 3.0 < good.upper and good.step == 1
    assert not nees_consistency(e, covs / 4).inside  # over-confident: NEES ~ 12
    assert not nees_consistency(e, covs * 4).inside  # pessimistic: NEES ~ 0.75


def test_correlated_errors_are_thinned() -> None:
    rng = np.random.default_rng(4)
    x = np.zeros((3000, 1))
    for k in range(1, 3000):  # AR(1), correlation time ~ 1 / (1 - 0.95) = 20 samples
        x[k] = 0.95 * x[k - 1] + rng.standard_normal() * np.sqrt(1 - 0.95 ** 2)
    step = decorrelation_step(x)
    assert 10 <= step <= 40
    result = nees_consistency(x, np.ones((3000, 1, 1)))
    assert result.n_used == len(range(0, 3000, step))


def _truth(t: np.ndarray) -> list[PlantState]:
    out = []
    for tk in t:
        a = 0.5 * tk
        rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        out.append(PlantState(t_sample_s=float(tk), actuator_position=frozen_array([0.0]),
                              tip_position_mm=frozen_array([2.0 * tk, -tk, 90.0]),
                              tip_rotation=frozen_array(rot),
                              backbone_mm=frozen_array(np.zeros((2, 3)))))
    return out


def test_truth_is_interpolated_at_sample_times() -> None:
    run = EstimateRun({}, _truth(np.arange(0, 2.001, 0.01)), {}, {}, {})
    pos, rot = run.truth_pose_at(np.array([0.005, 1.2345]))
    assert pos == pytest.approx(np.array([[0.01, -0.005, 90.0], [2.469, -1.2345, 90.0]]))
    assert np.arctan2(rot[1, 1, 0], rot[1, 0, 0]) == pytest.approx(0.5 * 1.2345)
    assert list(run.covered(np.array([-0.1, 1.0, 2.5]))) == [False, True, False]


def test_ape_after_alignment_removes_a_rigid_offset() -> None:
    t = np.linspace(0, 10, 200)
    ref = np.column_stack([10 * np.cos(t), 10 * np.sin(t), t])
    rot = np.broadcast_to(np.eye(3), (200, 3, 3))
    figures = trajectory_metrics(t, ref + [1.0, -2.0, 0.5], rot, ref, rot)
    assert figures["ape_rmse_mm"] < 1e-9 and figures["rpe_rmse_mm_per_s"] < 1e-9
    noisy = ref + np.random.default_rng(5).normal(0, 0.3, ref.shape)
    assert trajectory_metrics(t, noisy, rot, ref, rot)["ape_rmse_mm"] == pytest.approx(
        0.3 * np.sqrt(3), rel=0.15)


def test_late_estimates_are_scored_at_their_sample_time() -> None:
    truth = _truth(np.arange(0, 2.001, 0.01))
    exact = [PoseEstimate(t_sample_s=tk, t_arrival_s=tk + 0.3,
                          position_mm=frozen_array([2.0 * tk, -tk, 90.0]),
                          position_cov_mm2=frozen_array(np.eye(3))) for tk in (0.5, 1.0, 1.5)]
    run = EstimateRun({"e.pose": exact}, truth, {}, {"e": {"pose": "e.pose"}},
                      {"e.pose": PoseEstimate})
    from hil.estimates import default_metrics

    figures = default_metrics("e", run)
    assert figures["position_rmse_mm"] < 1e-9
    assert figures["latency_mean_s"] == pytest.approx(0.3)


def test_run_json_scores_every_estimator(tmp_path: Path) -> None:
    text = (ROOT / "scenarios" / "ch3-cc-circle.toml").read_text().split("[variants.")[0]
    text = text.replace("duration_s = 130.0", "duration_s = 12.0").replace(
        "start_s = 10.0", "start_s = 1.0")
    text += '\n[devices.em]\ntype = "ndi_aurora"\n\n[estimators.em_tip]\ntype = "em_tip"\n' \
            'sensor = "em.sensor0"\n'
    scenario = tmp_path / "em.toml"
    scenario.write_text(text)
    out = tmp_path / "m.json"
    assert main(["run", str(scenario), "--json", str(out)]) == 0
    em = json.loads(out.read_text())["estimators"]["em_tip"]
    assert em["estimates"] == pytest.approx(11 * 40, abs=2)  # 40 Hz after start_s
    assert 0.3 < em["position_rmse_mm"] < 1.5  # 0.7 mm 3-D RMS datasheet noise
    assert em["nees_lower_95"] < em["nees_upper_95"]
    assert em["ape_rmse_mm"] <= em["position_rmse_mm"] + 1e-9
