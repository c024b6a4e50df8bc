"""ch6-liver estimation half, short: template-only and FBG-enhanced image motion through the
devices, the robot driven by the CC model on ground truth (variant ``estimation_half``)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]


def test_ch6_liver_short_run_scores_both_estimates() -> None:
    sc = load(str(ROOT / "scenarios" / "ch6-liver.toml")).variants["estimation_half"]
    # 20 s simulated: the approach plus ~14 s of cycle 1 (about 23 template steps)
    result = run_scenario(dataclasses.replace(sc, duration_s=20.0))
    est = result.estimators
    tm, enh = est["template"], est["enhanced"]
    assert tm["steps"] >= 15 and enh["steps"] >= 15
    assert 0.9 < tm["beta_mean"] <= 1.0
    path = tm["path_px"]
    assert path > 50  # the image moved along the path
    # both estimates follow the image motion roughly (wide bounds): less error than the path
    for scores in (tm, enh, {k[9:]: v for k, v in enh.items() if k.startswith("fbg_only.")}):
        assert 0 <= scores["rmse_px"] < path, scores
        assert scores["drift_px"] < path
    assert enh["template_only.rmse_px"] == tm["rmse_px"]  # same steps, same truth
    assert "cut_pct" in enh and "cycle1.rmse_px" in enh
