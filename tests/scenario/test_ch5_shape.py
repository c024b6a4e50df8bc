"""ch5-shape end to end: fixture calibration through the FBG device, then the held-out grooves."""

from __future__ import annotations

import json
from pathlib import Path

from fusion.fbg_shape_calib import main as calibrate
from hil.cli import main

ROOT = Path(__file__).resolve().parents[2]


def test_calibrated_shape_in_held_out_grooves(tmp_path: Path) -> None:
    cal = tmp_path / "cal.json"
    assert calibrate(["--out", str(cal), "--fixtures", "0,45,-90", "--dwell-s", "0.5"]) == 0
    out = tmp_path / "m.json"
    assert main(["run", str(ROOT / "scenarios" / "ch5-shape.toml"), "--set", "duration_s=2.4",
                 "--set", "plant.fixture_dwell_s=0.6",
                 "--set", f"estimators.shape.calibration={cal}", "--json", str(out)]) == 0
    m = json.loads(out.read_text())["estimators"]["shape"]
    assert m["shape_estimates_scored"] >= 15  # 4 grooves x 6 windows, minus the straddling ones
    # wide bounds: the emulated fiber is ideal (no channel play, no twist), see the report
    assert m["bend_angle_error_mean_deg"] < 1.0
    assert m["along_bend_error_mean_mm"] < 0.5
    assert m["tip_error_mean_mm"] < 1.0
    assert m["thesis_tip_error_mean_mm"] == 1.64
    # the covariance is never overconfident: NEES of the still tips at most its upper bound
    assert m["still_nees_mean"] <= m["still_nees_upper_95"]
