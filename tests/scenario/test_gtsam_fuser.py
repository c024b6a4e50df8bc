"""The GTSAM fixed-lag fuser in a run: EM + commanded motion, an EM outage, the batch reference."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from fusion.fuser_inputs import FuserInputParams, FuserNode
from hil.cc_models import NominalModelParams
from hil.messages import PoseEstimate, frozen_array
from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]
FUSER = """
[devices.em]
type = "ndi_aurora"

[estimators.em_tip]
type = "em_tip"
sensor = "em.sensor0"

[fusers.fused]
type = "gtsam_fixed_lag"
absolute = ["em_tip.pose"]
inputs = { command = "controller.command" }

[fusers.fused.kinematics]
model = "pneumatic_3ch"
length_mm = 90.0
chamber_offset_mm = 4.0
steps_per_mm = [100.0, 100.0, 100.0]

[fusers.ekf]
type = "ekf"
absolute = ["em_tip.pose"]
inputs = { command = "controller.command" }

[fusers.ekf.kinematics]
model = "pneumatic_3ch"
length_mm = 90.0
chamber_offset_mm = 4.0
steps_per_mm = [100.0, 100.0, 100.0]
"""


def _scenario(tmp_path: Path, extra: str = "") -> Path:
    text = (ROOT / "scenarios" / "ch3-cc-circle.toml").read_text().split("[variants.")[0]
    text = text.replace("duration_s = 130.0", "duration_s = 16.0").replace(
        "start_s = 10.0", "start_s = 2.0")
    path = tmp_path / "fused.toml"
    path.write_text(text + FUSER + extra)
    return path


def test_fusing_em_with_the_commanded_motion_beats_em_alone(tmp_path: Path) -> None:
    est = run_scenario(load(_scenario(tmp_path))).estimators
    em, fused, ekf = est["em_tip"], est["fused"], est["ekf"]
    assert fused["position_rmse_mm"] < 0.6 * em["position_rmse_mm"]
    assert ekf["position_rmse_mm"] < 0.8 * em["position_rmse_mm"]  # same inputs, a filter
    assert ekf["estimates"] == fused["estimates"]
    assert fused["estimates"] == 16 * 50 - 2 * 50 + 1  # every state, 50 Hz, from start_s
    assert fused["accepted.em_tip.pose"] > 500
    assert 0.0 < fused["batch_rmse_mm"] <= fused["position_rmse_mm"] * 1.05
    assert fused["dead_reckoning_max_s"] < 0.1  # EM at 40 Hz


def test_an_em_outage_is_bridged_by_the_kinematics(tmp_path: Path) -> None:
    outage = '\n[[disturbances]]\nkind = "em_unplug"\nstart_s = 8.0\nend_s = 11.0\n'
    result = run_scenario(load(_scenario(tmp_path, outage)))
    fused = result.estimators["fused"]
    assert 2.5 < fused["dead_reckoning_max_s"] < 3.5
    # the estimate has no gap: one fused pose per state all through the outage
    assert fused["estimates"] == 16 * 50 - 2 * 50 + 1
    assert fused["position_max_mm"] < 5.0
    assert np.isfinite(fused["position_rmse_mm"])


def test_a_stream_both_absolute_and_relative_is_refused() -> None:
    with pytest.raises(ValueError, match="counted twice"):
        FuserInputParams(absolute=("slam.pose",), relative=("slam.pose",))
    with pytest.raises(ValueError, match="absolute_correlation_s"):
        FuserInputParams(absolute=("slam.pose", "fbg_elm.pose"), absolute_correlation_s=(1.0,))


def test_a_correlated_stream_counts_once_per_correlation_time() -> None:
    """30 Hz poses with a 1 s error correlation: each is worth 1/30 of an independent one."""
    params = FuserInputParams(absolute=("slam.pose", "em_tip.pose"),
                              absolute_correlation_s=(1.0, 0.0))
    node = FuserNode("f", params, None)
    st = node.inputs_state()
    cov = np.eye(3) * 0.25

    def pose(t: float) -> PoseEstimate:
        return PoseEstimate(t_sample_s=t, position_mm=frozen_array(np.zeros(3)),
                            rotation=frozen_array(np.eye(3)), position_cov_mm2=frozen_array(cov))

    assert np.allclose(node.absolute_cov(st, "slam.pose", pose(0.0)), cov)  # the first: 1 tau
    assert np.allclose(node.absolute_cov(st, "slam.pose", pose(1 / 30)), 30 * cov)
    assert np.allclose(node.absolute_cov(st, "slam.pose", pose(3.0)), cov)  # after a gap
    assert np.allclose(node.absolute_cov(st, "em_tip.pose", pose(0.1)), cov)  # white


def test_a_correlation_time_per_axis_scales_the_covariance_per_axis() -> None:
    """tau = [3, 3, 0] s: x and y count once per 3 s, z (white) at every pose: D^1/2 C D^1/2."""
    params = FuserInputParams(absolute=("slam.pose",), absolute_correlation_s=((3.0, 3.0, 0.0),))
    node = FuserNode("f", params, None)
    st = node.inputs_state()
    cov = np.array([[0.25, 0.05, 0.02], [0.05, 0.16, 0.01], [0.02, 0.01, 0.09]])

    def pose(t: float) -> PoseEstimate:
        return PoseEstimate(t_sample_s=t, position_mm=frozen_array(np.zeros(3)),
                            rotation=frozen_array(np.eye(3)), position_cov_mm2=frozen_array(cov))

    node.absolute_cov(st, "slam.pose", pose(0.0))
    d = np.sqrt([90.0, 90.0, 1.0])
    np.testing.assert_allclose(node.absolute_cov(st, "slam.pose", pose(1 / 30)),
                               cov * np.outer(d, d))
    with pytest.raises(ValueError, match="triples"):
        FuserInputParams(absolute=("slam.pose",), absolute_correlation_s=((1.0, 2.0),))


def test_the_predicted_actuator_slews_and_lags_behind_the_command() -> None:
    kin = NominalModelParams(model="pneumatic_3ch", length_mm=95.0, chamber_offset_mm=6.0)
    params = FuserInputParams(absolute=("slam.pose",), kinematics=kin, rate_hz=50.0,
                              actuator_speed_steps_s=(1000.0, 1000.0, 1000.0))
    node = FuserNode("f", params, np.zeros(3))
    st = node.inputs_state()
    st.command = np.array([100.0, 0.0, 0.0])  # 100 steps: 0.1 s at 1000 steps/s
    moved = [node.predicted_motion(st)[0] for _ in range(8)]
    assert np.linalg.norm(moved[0]) > 0 and np.linalg.norm(moved[6]) == 0  # 5 steps of 20
    assert np.allclose(st.actuator, [100.0, 0.0, 0.0])
    lagged = FuserNode("g", replace(params, actuator_lag_s=0.1), np.zeros(3))
    st = lagged.inputs_state()
    st.command = np.array([100.0, 0.0, 0.0])
    for _ in range(5):
        lagged.predicted_motion(st)
    assert 10.0 < st.actuator[0] < 90.0  # still on its way after the slew is done

