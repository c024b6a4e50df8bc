"""ch4-infinity and ch4-force, short: they run on camera feedback and are scored on the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.run import run_scenario
from hil.scenario.loader import load
from hil.tasks import ImageTargetParams

ROOT = Path(__file__).resolve().parents[2]


def _commands(table: dict) -> np.ndarray:
    return np.column_stack([table[f"cmd.position[{i}]"] for i in range(3)])


def test_ch4_infinity_walks_the_path_with_300_samples() -> None:
    # 3 s lead-in + 15 s: a third of cycle 1 (into the right lobe)
    sc = load(str(ROOT / "scenarios" / "ch4-infinity.toml"), ["duration_s=18"])
    assert sc.feedback == "template.motion" and sc.controller.params.pretrain_samples == 300
    result = run_scenario(sc)
    m = result.metrics
    assert m["feature_visible_fraction"] == 1.0
    # measured 7.5 px over these 15 s (the full cycle 9.8 px); the first 300 samples of a walk
    # near u = 0 with a 30-step similarity width stalled short of the lobe: 28.5 px here
    assert 0.0 < m["pixel_error_rmse_px_cycle1"] < 20.0, m
    cmd = _commands(result.table)
    assert np.all(cmd >= 0.0) and np.all(cmd <= 1500.0)  # the plant's limits
    assert np.all(np.abs(np.diff(cmd, axis=0)) <= 50.0 + 1e-9)  # max_step per control step
    assert np.ptp(cmd, axis=0).max() > 100  # it followed the path out, not held still


def test_ch4_force_push_moves_the_view_and_the_loop_brings_it_back() -> None:
    # 20 s: on target, then 7.3 s of the push (from 12.7 s)
    sc = load(str(ROOT / "scenarios" / "ch4-force.toml"), ["duration_s=20"])
    result = run_scenario(sc)
    m = result.metrics
    assert m["target1.final_pixel_error_px"] < 10.0, m  # on target before the push
    assert m["target2.final_pixel_error_px"] < 20.0, m  # held under the push (thesis < 20 px)
    t = np.asarray(result.table["t_s"])
    tip = np.column_stack([result.table[f"gt.tip_position_mm[{i}]"] for i in range(3)])
    rot = np.stack([result.table[f"gt.tip_rotation[{i}]"] for i in range(9)], axis=1)
    seen = ImageTargetParams(feature_mm=(0.0, 0.0, 217.0)).project(tip, rot.reshape(-1, 3, 3))
    err = np.linalg.norm(seen - np.array([240.0, 220.0]), axis=1)
    assert err[(t >= 12.7) & (t < 20.0)].max() > 15.0  # the push did move the view
