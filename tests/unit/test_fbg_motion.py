"""The FBG motion network (Eq. 6.4): fit, predict, model file, wavelengths over time."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from devices.fbg.messages import FbgPeaks
from fusion.fbg_motion import FbgHistory, FbgMotionModel, load_model
from fusion.fbg_motion_train import fit
from hil.errors import HilError


def _synthetic(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """dz = J(lambda) d_lambda with a smooth, configuration-dependent J (16 gratings)."""
    rng = np.random.default_rng(seed)
    lam = rng.uniform(-300, 300, (n, 16))
    dlam = rng.normal(0, 20, (n, 16))
    base = np.random.default_rng(99).normal(0, 0.05, (16, 2))
    gain = 1.0 + 0.3 * np.tanh(lam[:, :1] / 300)
    return dlam, lam, gain * (dlam @ base)


def test_network_trains_and_predicts_unseen_synthetic_motion() -> None:
    dlam, lam, dz = _synthetic(1500, 0)
    model = fit(dlam, lam, dz, step_s=0.6, hidden=(32,), seed=0)
    t_dlam, t_lam, t_dz = _synthetic(300, 1)
    err = model.predict(t_dlam, t_lam) - t_dz
    rms = np.sqrt(np.mean(err**2, axis=0))
    spread = np.std(t_dz, axis=0)
    assert np.all(rms < 0.15 * spread), (rms, spread)
    assert np.all(model.residual_px < 0.15 * spread)  # its own held-out residual agrees
    assert np.all(model.residual_px > 0)


def test_model_file_round_trip_and_clear_errors(tmp_path: Path) -> None:
    dlam, lam, dz = _synthetic(200, 2)
    model = fit(dlam, lam, dz, step_s=0.6, hidden=(8,), seed=0)
    path = tmp_path / "m.json"
    model.save(path)
    again = load_model("m.json", str(tmp_path), "estimators.x")
    assert np.array_equal(again.predict(dlam[:5], lam[:5]), model.predict(dlam[:5], lam[:5]))
    with pytest.raises(HilError, match="no such file"):
        load_model("missing.json", str(tmp_path), "estimators.x")
    with pytest.raises(HilError, match="calibration is empty"):
        load_model("", str(tmp_path), "estimators.x")
    doc = json.loads(path.read_text())
    del doc["weights"]
    path.write_text(json.dumps(doc))
    with pytest.raises(HilError, match="'weights'"):
        FbgMotionModel.load(path)
    path.write_text("{")
    with pytest.raises(HilError, match="not a JSON"):
        FbgMotionModel.load(path)


def test_fbg_history_interpolates_shifts_from_the_first_scan() -> None:
    h = FbgHistory(keep_s=1.0)
    for k in range(5):
        lam = np.full((1, 16), 1550.0 + 0.001 * k)  # +1 pm per 10 ms
        h.add(FbgPeaks(t_sample_s=0.01 * k, wavelength_nm=lam, frame_counter=k))
    assert np.allclose(h.at(0.025), 2.5)  # pm, relative to the first scan
    assert h.at(0.05) is None and h.at(-0.01) is None
    nan = np.full((1, 16), np.nan)
    h.add(FbgPeaks(t_sample_s=0.05, wavelength_nm=nan, frame_counter=5))
    assert h.latest_s == pytest.approx(0.04)  # a scan with a missing peak is skipped


def test_training_pairs_drop_the_approach_and_clipped_matches() -> None:
    from fusion.fbg_motion import FbgMotionPair
    from fusion.fbg_motion_train import usable

    z = np.zeros(16)

    def pair(t0: float, dz: tuple[float, float]) -> FbgMotionPair:
        return FbgMotionPair(t_sample_s=t0 + 0.6, t_previous_s=t0, lambda_pm=z,
                             previous_lambda_pm=z, dz_px=np.array(dz), beta=0.99)

    pairs = [pair(1.0, (3, 4)), pair(6.0, (3, 4)), pair(7.0, (-40, 2)), pair(8.0, (39, -39))]
    assert usable(pairs, settle_s=6.0, search_px=40) == [False, True, False, True]


def test_short_training_sweep_writes_a_loadable_model(tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]) -> None:
    """The calibration through the devices (pattern card at 30 mm), on a short small sweep."""
    from fusion.fbg_motion_train import main

    out = tmp_path / "fbg-motion.json"
    assert main(["--out", str(out), "--duration-s", "20", "--radius-steps", "60"]) == 0
    assert "pattern at 30 mm" in capsys.readouterr().out
    model = load_model(out.name, str(tmp_path), "estimators.x")
    assert model.gratings == 16 and model.step_s == pytest.approx(0.598)
    info = model.info
    assert info["scene"] == "pattern" and info["scene_distance_mm"] == 30.0
    assert info["command"].startswith("hil calibrate fbg-motion --out")
    assert 0 < info["coverage"]["tip_radius_max_mm"] < 10  # 60 steps: a small bend
    assert info["steps_fit"] + info["steps_validation"] >= 20
    assert np.all(np.isfinite(model.residual_px)) and np.all(model.residual_px > 0)
    label = np.array(info["label_error_px"])
    assert np.all(label < np.array(info["label_step_rms_px"]))  # labels follow the motion
    assert model.predict(np.zeros(16), np.zeros(16)).shape == (1, 2)
    for bad in (["--scene-distance-mm", "0"], ["--common-steps", "600", "500"],
                ["--hidden", "32,x"]):
        assert _exit_code(main, ["--out", str(out), *bad]) == 2


def _exit_code(main: Callable[[list[str]], int], argv: list[str]) -> int:
    """main's return value, or the code of argparse's usage error."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def test_actuation_sweep_covers_its_disc_at_every_speed_from_rest() -> None:
    """U of Eq. 6.1: from rest, straight to the start, then a walk inside the disc and the
    common-mode range, at speeds from ~0 to the bound, every heading; reproducible per seed."""
    from fusion.fbg_motion_train import DIFFERENTIAL_BASIS, ActuationSweep

    sweep = ActuationSweep(radius_steps=300.0, common_steps=(480.0, 580.0),
                           max_speed_steps_s=60.0, settle_s=6.0)
    rows = sweep.waypoints(600.0, seed=3)
    assert np.array_equal(rows, sweep.waypoints(600.0, seed=3))
    assert not np.array_equal(rows, sweep.waypoints(600.0, seed=4))
    assert np.allclose(rows[0], 0.0) and np.allclose(rows[1], [5.0, 500.0, 500.0, 500.0])
    assert rows[-1, 0] >= 600.0 and np.all(np.diff(rows[:, 0]) > 0)
    u = rows[1:, 1:]
    common = u.mean(axis=1)
    bend = u @ DIFFERENTIAL_BASIS.T  # (n, 2) steps in the zero-sum plane
    assert np.all((common >= 480.0 - 1e-9) & (common <= 580.0 + 1e-9))
    radius = np.linalg.norm(bend, axis=1)
    assert radius.max() <= 300.0 + 1e-6 and radius.max() > 0.8 * 300.0
    speed = np.linalg.norm(np.diff(bend, axis=0), axis=1) / np.diff(rows[1:, 0])
    assert speed.max() <= 60.0 + 1e-6 and speed.min() < 6.0 and speed.max() > 50.0
    heading = np.arctan2(*np.diff(bend, axis=0).T[::-1])
    assert np.histogram(heading, bins=8, range=(-np.pi, np.pi))[0].min() > 0


def test_push_sweep_moves_a_bounded_lateral_force_between_random_targets() -> None:
    """The optional loads: changes of target that sum (in the plant) to each target in turn,
    lateral, within the bound, every heading; none by default; a seed's walk is unchanged."""
    import tomllib

    from devices.physics import disturbances as dist
    from fusion.fbg_motion_train import PushSweep
    from hil.scenario.model import Disturbance

    assert PushSweep().pushes(600.0, seed=3) == [] and PushSweep().toml(600.0, 3) == ""
    sweep = PushSweep(max_force_n=0.1, start_s=6.0)
    rows = np.array(sweep.pushes(600.0, seed=3))
    assert np.array_equal(rows, np.array(sweep.pushes(600.0, seed=3)))
    assert rows[0, 0] == 6.0 and rows[-1, 0] < 600.0 and np.all(np.diff(rows[:, 0]) >= 5.0)
    targets = np.cumsum(rows[:, 1:], axis=0)
    magnitude = np.linalg.norm(targets, axis=1)
    assert magnitude.max() <= 0.1 and magnitude.max() > 0.08
    assert np.histogram(np.arctan2(targets[:, 1], targets[:, 0]), bins=8,
                        range=(-np.pi, np.pi))[0].min() > 0
    tables = tomllib.loads(sweep.toml(600.0, 3))["disturbances"]
    events = dist.parse({"push": [Disturbance(t["kind"], t["start_s"], t["end_s"],
                                              {"force_n": t["force_n"], "ramp_s": t["ramp_s"]})
                                  for t in tables]}, ["push"])
    k = 5  # after its ramp, the plant's summed force is target k, in the base x-y plane
    force = dist.soft_robot_loads(events, rows[k, 0] + 4.5, np.zeros(3)).tip_force_n
    assert np.allclose(force, [*targets[k], 0.0], atol=1e-5)
