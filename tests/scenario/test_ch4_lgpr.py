"""ch4-p2p, short: LGPR visual servoing on camera feedback reaches its first image targets."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]


def test_ch4_p2p_first_targets_within_10_px_on_camera_feedback() -> None:
    # 16 s simulated: two targets of 8 s; 300 pre-training samples (ch4-infinity's scarce set)
    sc = load(str(ROOT / "scenarios" / "ch4-p2p.toml"),
              ["duration_s=16", "controller.pretrain_samples=300"])
    assert sc.feedback == "template.motion"  # camera feedback, not ground truth
    result = run_scenario(sc)
    m = result.metrics
    assert m["feature_visible_fraction"] == 1.0
    for k in (1, 2):  # scored on the TRUE projection of the scene point
        assert m[f"target{k}.final_pixel_error_px"] < 10.0, m
    # the journey between targets is real (the targets are 60-70 px apart)
    assert m["pixel_error_max_px"] > 40.0
    cmd = np.column_stack([result.table[f"cmd.position[{i}]"] for i in range(3)])
    assert np.all(cmd >= 0.0) and np.all(cmd <= 1500.0)  # the plant's limits
    assert np.all(np.abs(np.diff(cmd, axis=0)) <= 50.0 + 1e-9)  # max_step per control step
    assert np.ptp(cmd, axis=0).max() > 100  # it did move
