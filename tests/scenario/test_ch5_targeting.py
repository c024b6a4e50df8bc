"""ch5-target and ch5-pvi: --quick smoke runs through the drives on EM feedback, the speed
limit on the true tip, the RF ablation's conditions and the hold/reset seen in the trace."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.catheter_bench import format_rows, mean_ci95
from hil.run import run_scenario
from hil.scenario.loader import load
from hil.tasks import ABLATING, RESET


def _cols(table: dict[str, np.ndarray], prefix: str) -> np.ndarray:
    return np.column_stack([table[f"{prefix}[{i}]"] for i in range(3)])


@pytest.mark.parametrize("name", ["ch5-target", "ch5-pvi"])
def test_scenarios_use_the_drives_and_em_feedback(name: str) -> None:
    for sc in (load(name), load(name, quick=True)):
        assert sc.feedback == "em_tip.pose"
        assert sc.devices["drives"].type == "cia402_drives"
        assert sc.devices["em"].type == "ndi_aurora"
        assert sc.controller.type == "catheter_targeting"
    assert load(name, quick=True).duration_s < load(name).duration_s


def test_ch5_target_quick_reaches_its_target_within_the_speed_limit() -> None:
    sc = load("ch5-target", quick=True)
    r = run_scenario(sc)
    m = r.metrics
    assert m["targets_reached"] == m["targets_total"] == 1
    assert 0 < m["time_per_target_mean_s"] < sc.task.params.timeout_s
    # the speed limit holds on the true tip (0.5 s windows), not only in the model
    assert m["tip_speed_max_mm_s"] <= 1.05 * sc.controller.params.tip_speed_mm_s
    # commands went through the CiA 402 drives (their measured positions are in the trace)
    assert np.isfinite(r.table["dev.drives.state.position[2]"]).any()
    steps = np.abs(np.diff(_cols(r.table, "cmd.position"), axis=0))
    assert np.all(steps <= np.asarray(sc.controller.params.max_step) + 1e-9)


def test_ch5_pvi_quick_ablates_only_with_contact_and_holds_still() -> None:
    sc = load("ch5-pvi", quick=True)
    r = run_scenario(sc)
    m, tab = r.metrics, r.table
    assert m["targets_ablated"] >= 1
    assert m["ablation_impedance_max_ohm"] < 200.0
    phase = tab["target.phase"]
    burning = phase == ABLATING
    assert burning.any() and (phase == RESET).any()
    assert np.all(tab["target.impedance_ohm"][burning] < 200.0)
    cmd = _cols(tab, "cmd.position")
    held = burning[1:] & burning[:-1]
    assert held.any()
    np.testing.assert_array_equal(cmd[1:][held], cmd[:-1][held])  # still while the RF burns
    # during a reset the actuators head back to their start (the plant starts at zero)
    reset = np.flatnonzero((phase[1:] == RESET) & (phase[:-1] == RESET)) + 1
    shrink = np.linalg.norm(cmd[reset], axis=1) <= np.linalg.norm(cmd[reset - 1], axis=1) + 1e-12
    assert shrink.all()


def test_bench_table_prints_thesis_beside_measured() -> None:
    mean, half = mean_ci95([1.0, 2.0, 3.0])
    assert mean == 2.0 and half == pytest.approx(2.4841, abs=1e-3)
    assert mean_ci95([5.0]) == (5.0, 0.0)
    text = format_rows("ch5-pvi", {"": [{"targets_total": 15.0, "targets_ablated": 13.0},
                                        {"targets_total": 15.0, "targets_ablated": 11.0}]})
    assert "targets ablated (of 15)" in text and "12.00" in text and "12.00 ±" in text
