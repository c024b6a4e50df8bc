"""ch6-occlusion, short: SLAM, the FBG ELM and the three fusers side by side, closed loop on
GTSAM, through a full occlusion of the camera (wide bounds: the figures are in the report)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]
DURATION_S, START_S = 24.0, 14.0
OCCLUSION = """
[[disturbances]]
kind = "occlusion"
start_s = 17.0
end_s = 19.0
coverage = 1.0
"""


def _scenario(tmp_path: Path) -> Path:
    text = (ROOT / "scenarios" / "ch6-occlusion.toml").read_text()
    text = text.split("[[disturbances]]")[0]  # no hand, no variants: only the occlusion above
    text = text.replace("duration_s = 80.0", f"duration_s = {DURATION_S}").replace(
        "start_s = 22.0", f"start_s = {START_S}")
    path = tmp_path / "occlusion.toml"
    path.write_text(text + OCCLUSION)
    return path


def test_the_fused_pose_bridges_a_full_occlusion_and_beats_the_linear_fusion(
        tmp_path: Path) -> None:
    result = run_scenario(load(_scenario(tmp_path)))
    est = result.estimators
    slam, gtsam, ekf, linear = est["slam"], est["gtsam"], est["ekf"], est["linear"]
    # SLAM loses the view for 2 s of the 10 s scored; the fusers put out every state
    assert slam["frames_with_pose_fraction"] < 0.9
    states = int((DURATION_S - START_S) * 50) + 1
    assert gtsam["estimates"] == ekf["estimates"] == states
    assert gtsam["dead_reckoning_max_s"] < 0.5  # the ELM goes on through the occlusion
    assert gtsam["position_rmse_mm"] < 3.0 and gtsam["position_max_mm"] < 8.0
    assert gtsam["position_max_mm"] < linear["position_max_mm"]
    assert gtsam["position_rmse_mm"] < 1.5 * ekf["position_rmse_mm"]
    assert 0.0 < gtsam["batch_rmse_mm"] <= 1.05 * gtsam["position_rmse_mm"]
    assert np.isfinite(gtsam["nees_mean"]) and gtsam["nees_mean"] > 0
    assert gtsam["thesis_full_occlusion_fusion_max_mm"] == 4.747
    # closed loop on the fused pose: the tip follows the circle
    assert result.metrics["tracking_error_rmse_mm"] < 3.0 * gtsam["position_rmse_mm"] + 1.0
