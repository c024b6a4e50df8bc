"""ch6-liver closed loop, short: model-free visual servoing on template-only and FBG-enhanced
image motion, through the camera and FBG devices, scored by the true projection."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]


def test_ch6_liver_closed_loop_short_run_both_feedbacks() -> None:
    # the 12 s lead-in (pre-extension, Eq. 6.9 initialisation, reaching the first point) and
    # ~4 s (7 points) of cycle 1
    sc = load(str(ROOT / "scenarios" / "ch6-liver.toml"), overrides=["duration_s=16"])
    runs = {"template": run_scenario(sc), "enhanced": run_scenario(sc.variants["fbg_enhanced"])}
    for name, result in runs.items():
        m = result.metrics
        assert m["feature_visible_fraction"] == 1.0, name
        assert m["control_steps"] >= 60, name  # 20 Hz over the scored 4 s
        # the controller reached the path, 162 px from where the template started: what it
        # sees is within a few path intervals (7.9 px), and so is the truth (wide bound)
        assert m["measured_error_rmse_px"] < 25.0, (name, m)
        assert 0 < m["pixel_error_rmse_px"] < 60.0, (name, m)
        assert "pixel_error_rmse_px_cycle1" in m
        cmd = np.column_stack([result.table[f"cmd.position[{i}]"] for i in range(3)])
        assert cmd.min() >= 0.0 and cmd.max() <= 1500.0  # the plant's stepper limits
        assert np.all(np.abs(np.diff(cmd, axis=0)) <= 50.0 + 1e-9)  # max_step per step
    # same seed, other feedback: the runs differ only after the template's first step
    assert runs["template"].metrics != runs["enhanced"].metrics
