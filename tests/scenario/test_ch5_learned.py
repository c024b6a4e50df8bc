"""ch5-infinity and ch5-teleop end to end: the learned PCC model calibrated through the devices
(scripted excitation, drives, FBG, shape estimator), then short runs of both scenarios."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from controllers.learned_pcc_calib import main as calibrate_pcc
from controllers.pcc_model import BendBranches, LearnedPccModel
from fusion.fbg_shape_calib import main as calibrate_shape
from hil.cli import main

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")


@pytest.fixture(scope="module")
def pcc_model(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A quick catheter-pcc model: fast excitation, 500 Hz FBG averaged 25 scans."""
    d = tmp_path_factory.mktemp("pcc")
    shape = d / "shape.json"
    assert calibrate_shape(["--out", str(shape), "--fixtures", "0,45,-90", "--dwell-s", "0.5"]) \
        == 0
    model = d / "pcc.json"
    assert calibrate_pcc(["--out", str(model), "--shape-calibration", str(shape),
                          "--turns", "0.25,-0.2,0.1,-0.05", "--speed-rad-s", "0.4",
                          "--rate-hz", "500", "--average-scans", "25", "--hidden", "8,8"]) == 0
    return model


def test_learned_backlash_from_fbg_shapes_reverses_with_the_direction(pcc_model: Path) -> None:
    m = LearnedPccModel.load(pcc_model)
    assert m.info["samples"] > 60
    # learned from the FBG shapes: far better than the nominal CC (transmission, play)
    assert m.info["tip_bend_rms_rad"] < 0.5 * m.info["cc_tip_bend_rms_rad"]
    u = np.linspace(-0.2, 0.2, 9)
    up, down = m.compensation_mm(u, 1.0), m.compensation_mm(u, -1.0)
    mid = 0.5 * (up + down)
    assert np.all(up - mid < 0) and np.all(down - mid > 0)  # the backlash term flips sign
    lo, hi = BendBranches(m).band(0.1)
    assert 0.03 < hi - lo < 0.3  # rad: the plant's play is ~0.12 rad of bend there


def test_ch5_infinity_smoke(pcc_model: Path, tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    assert main(["run", str(ROOT / "scenarios" / "ch5-infinity.toml"), "--quick",
                 "--set", f"controller.model_file={pcc_model}", "--set", "duration_s=15",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    m = doc["metrics"]
    assert m["control_steps"] >= 95  # scored from metrics.start_s = 10 s
    assert m["path_deviation_mean_mm"] < 3.0  # wide: 5 s scored, quick model
    assert set(doc["comparisons"]) == {"no_backlash_compensation", "cc_model"}


def test_ch5_teleop_smoke(tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    assert main(["run", str(ROOT / "scenarios" / "ch5-teleop.toml"), "--quick",
                 "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    m = doc["metrics"]
    assert m["targets_total"] == 121
    assert 0.0 <= m["missed_fraction"] <= 1.0
    assert m["travel_distance_mm"] > 5.0  # the operator moved the tip after start_s
    assert doc["comparisons"]["cc_model"]["metrics"]["targets_total"] == 121
