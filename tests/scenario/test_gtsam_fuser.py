"""The GTSAM fixed-lag fuser in a run: EM + commanded motion, an EM outage, the batch reference."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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
    em, fused = est["em_tip"], est["fused"]
    assert fused["position_rmse_mm"] < 0.6 * em["position_rmse_mm"]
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
