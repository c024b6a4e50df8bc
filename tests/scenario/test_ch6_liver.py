"""ch6-liver, short: template-only and FBG-enhanced image motion through the devices."""

from __future__ import annotations

import json
from pathlib import Path

from hil.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_ch6_liver_short_run_scores_both_estimates(tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    # 20 s simulated: the approach plus ~14 s of cycle 1 (about 23 template steps)
    assert main(["run", str(ROOT / "scenarios" / "ch6-liver.toml"), "--set", "duration_s=20",
                 "--json", str(out)]) == 0
    est = json.loads(out.read_text())["estimators"]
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
