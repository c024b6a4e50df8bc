"""Tasks other than path following, inputs by scenario name, several estimators in one run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hil.cli import main
from hil.errors import HilError
from hil.run import run_scenario
from hil.scenario.assemble import assemble
from hil.scenario.loader import load
from hil.tasks import ImageTargetParams, lesion_metrics

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = (ROOT / "scenarios" / "ch3-cc-circle.toml").read_text().split("[variants.")[0]
TARGETS = "[[5.0, 0.0, 94.0], [0.0, 5.0, 94.0], [-5.0, 0.0, 94.0]]"
#: An Aurora with two sensors (8 mm apart) and a tip estimator on each.
TWO_EM_ESTIMATORS = """[devices.em]
type = "ndi_aurora"
n_sensors = 2

[estimators.em_front]
type = "em_tip"
sensor = "em.sensor0"

[estimators.em_back]
type = "em_tip"
sensor = "em.sensor1"
sensor_offset_mm = [0.0, 0.0, -13.0]
"""


def _scenario(tmp_path: Path, task: str, extra: str = "", duration_s: float = 30.0) -> Path:
    text = CIRCLE.replace("duration_s = 130.0", f"duration_s = {duration_s}")
    text = text.replace("[metrics]\nstart_s = 10.0", "[metrics]\nstart_s = 0.0")
    path = tmp_path / "task.toml"
    path.write_text(text + "\n" + task + "\n" + extra)
    return path


def test_lesion_metrics_on_a_known_trace() -> None:
    t = np.arange(0.0, 6.0, 0.5)
    index = np.array([0] * 6 + [1] * 6, dtype=float)
    tip = np.zeros((12, 3))
    tip[2:6, 0] = 0.5  # target 0 at the origin: inside (<= 1 mm) from t = 0 s, dwell 1 s
    tip[6:, 0] = 5.0   # target 1 at x = 1: never within 1 mm -> missed
    table = {"t_s": t, "target.index": index,
             **{f"gt.tip_position_mm[{i}]": tip[:, i] for i in range(3)}}
    m = lesion_metrics(table, np.array([[0.0, 0, 0], [1.0, 0, 0]]), 1.0, 1.0, 0.0)
    assert m["targets_total"] == 2 and m["targets_reached"] == 1
    assert m["missed_fraction"] == 0.5 and m["max_consecutive_missed"] == 1
    assert m["time_per_target_mean_s"] == pytest.approx(1.0)
    assert m["ablation_distance_mean_mm"] == pytest.approx(4 * 0.5 / 6)
    assert m["travel_distance_mm"] == pytest.approx(0.5 + 4.5)


def test_lesion_task_visits_every_target_on_measured_feedback(tmp_path: Path) -> None:
    path = _scenario(tmp_path, f"""[task]
type = "lesions"
targets_mm = {TARGETS}
tolerance_mm = 1.0
dwell_s = 1.0
timeout_s = 8.0""")
    js = tmp_path / "m.json"
    assert main(["run", str(path), "--json", str(js)]) == 0
    m = json.loads(js.read_text())["metrics"]
    assert m["targets_total"] == 3 and m["targets_reached"] == 3 and m["missed_fraction"] == 0
    assert 1.0 <= m["time_per_target_mean_s"] < 8.0
    assert m["ablation_distance_mean_mm"] <= 1.0


def test_scripted_teleoperator_is_reproducible_and_scored_on_truth(tmp_path: Path) -> None:
    path = _scenario(tmp_path, f"""[task]
type = "teleop"
targets_mm = {TARGETS}
tolerance_mm = 1.5
dwell_s = 1.0
timeout_s = 9.0
tremor_mm = 0.05""")
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["run", str(path), "--json", str(a)]) == 0
    assert main(["run", str(path), "--json", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    m = json.loads(a.read_text())["metrics"]
    assert m["targets_total"] == 3 and m["targets_reached"] >= 1
    assert m["travel_distance_mm"] > 5.0


def test_image_target_projection_and_type_check(tmp_path: Path) -> None:
    p = ImageTargetParams(feature_mm=(0.0, 0.0, 150.0))
    uv = p.project(np.array([[0.0, 0.0, 90.0], [10.0, 0.0, 90.0]]), np.stack([np.eye(3)] * 2))
    np.testing.assert_allclose(uv[0], [200.0, 200.0])
    f = 200 * np.sqrt(2)  # 90 deg diagonal FOV on 400 x 400
    np.testing.assert_allclose(uv[1], [200.0 - f * 10.0 / 60.0, 200.0])
    behind = p.project(np.array([[0.0, 0.0, 200.0]]), np.eye(3)[None])
    assert np.all(np.isnan(behind))
    path = _scenario(tmp_path, "[task]\ntype = \"image_targets\"\ntargets_px = [[200, 180]]")
    with pytest.raises(HilError, match="ImageTarget.*cannot feed.*controller.target"):
        assemble(load(str(path)))


def test_inputs_by_name_and_two_estimators_in_one_run(tmp_path: Path) -> None:
    path = _scenario(tmp_path, TWO_EM_ESTIMATORS, duration_s=4.0)
    text = path.read_text().replace('feedback = "ground_truth"', 'feedback = "em_front.pose"')
    path.write_text(text)
    result = run_scenario(load(str(path)))
    t = result.table
    for name in ("em_front", "em_back"):
        est = np.column_stack([t[f"est.{name}.pose.position_mm[{i}]"] for i in range(3)])
        gt = np.column_stack([t[f"gt.tip_position_mm[{i}]"] for i in range(3)])
        ok = np.isfinite(est[:, 0]) & (t["t_s"] > 0.5)
        err = np.linalg.norm(est[ok] - gt[ok], axis=1)
        assert ok.sum() > 20 and np.median(err) < 3.0  # datasheet noise ~0.7 mm per axis
    assert "est.feedback.position_mm[0]" in t  # the controller saw em_front
    # a controller input named in the scenario; a wrong name and a wrong port are clear errors
    ok_path = tmp_path / "named.toml"
    ok_path.write_text(text.replace("[controller]", "[controller]\ninputs = { feedback = "
                                    '"em_back.pose" }'))
    assemble(load(str(ok_path)))
    bad = tmp_path / "bad.toml"
    for inputs, error in (('{ feedback = "em_bak.pose" }', "controller.inputs.feedback.*em_back"),
                          ('{ fedback = "em_back.pose" }', "no input 'fedback'")):
        bad.write_text(text.replace("[controller]", f"[controller]\ninputs = {inputs}"))
        with pytest.raises(HilError, match=error):
            assemble(load(str(bad)))


def test_fuser_tables_are_named_and_checked(tmp_path: Path) -> None:
    base = CIRCLE
    path = tmp_path / "f.toml"
    path.write_text(base + '\n[fusers.gtsam_a]\ntype = "no_such_fuser"\n')
    with pytest.raises(HilError, match=r"fusers\.gtsam_a\.type.*registered fuser"):
        load(str(path))
    path.write_text(base + '\n[fusion]\ntype = "x"\n\n[fusers.fusion]\ntype = "x"\n')
    with pytest.raises(HilError, match="either \\[fusion\\] or \\[fusers.fusion\\]"):
        load(str(path))


def test_two_fusers_side_by_side_one_feeding_the_controller(tmp_path: Path) -> None:
    text = CIRCLE.replace("duration_s = 130.0", "duration_s = 4.0") + "\n" + TWO_EM_ESTIMATORS + """
[fusers.both]
type = "covariance_weighted"
estimates = ["em_front.pose", "em_back.pose"]

[fusers.front_only]
type = "covariance_weighted"
estimates = ["em_front.pose"]
"""
    path = tmp_path / "fusers.toml"
    path.write_text(text.replace('feedback = "ground_truth"', 'feedback = "both.pose"'))
    t = run_scenario(load(str(path))).table
    gt = np.column_stack([t[f"gt.tip_position_mm[{i}]"] for i in range(3)])
    late = t["t_s"] > 1.0
    err = {}
    for name in ("both", "front_only"):
        est = np.column_stack([t[f"est.{name}.pose.position_mm[{i}]"] for i in range(3)])
        err[name] = float(np.sqrt(np.nanmean(np.sum((est[late] - gt[late]) ** 2, axis=1))))
        cov = t[f"est.{name}.pose.position_cov_mm2[0]"][late]
        assert np.all(cov > 0)
    # two independent sensors: the fused covariance is half of one sensor's
    assert np.nanmedian(t["est.both.pose.position_cov_mm2[0]"][late]) == pytest.approx(
        0.5 * np.nanmedian(t["est.front_only.pose.position_cov_mm2[0]"][late]))
    assert err["both"] < err["front_only"] * 1.05  # not worse than one sensor (noise-limited)
    np.testing.assert_allclose(t["est.feedback.position_mm[0]"][late],
                               t["est.both.pose.position_mm[0]"][late])  # what the controller saw
