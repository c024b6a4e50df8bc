"""Scenarios whose devices speak their wire protocols over memory links, end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from hil.cli import main
from hil.metrics import xyz
from hil.trace import read_trace

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = (ROOT / "scenarios" / "ch3-cc-circle.toml").read_text()


def test_control_loop_through_cia402_drives_converges_and_is_deterministic(
        tmp_path: Path) -> None:
    scenario = str(ROOT / "scenarios" / "ch3-cc-circle-drives.toml")
    args = ["run", scenario, "--set", "duration_s=20"]
    for name in ("a", "b"):
        assert main([*args, "--json", str(tmp_path / f"{name}.json"),
                     "--trace", str(tmp_path / f"{name}.csv")]) == 0
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    m = json.loads((tmp_path / "a.json").read_text())["metrics"]
    assert m["tracking_error_mean_mm"] < 1.0  # on the circle after the 10 s approach
    table = read_trace(tmp_path / "a.csv")
    measured = np.column_stack([table[f"dev.drives.state.position[{i}]"] for i in range(3)])
    truth = np.column_stack([table[f"gt.actuator_position[{i}]"] for i in range(3)])
    late = table["t_s"] > 5.0
    # the TPDO positions the master reads are the rotor positions the plant moved with
    assert np.max(np.abs(measured[late] - truth[late])) < 60.0  # steps: < one SYNC of motion


def test_sensors_over_their_protocols_are_traced_apart_from_truth(tmp_path: Path) -> None:
    text = CIRCLE.replace("duration_s = 130.0", "duration_s = 3.0").replace("[reference]", '''
[devices.em]
type = "ndi_aurora"

[devices.fbg]
type = "fbg_interrogator"
rate_hz = 200.0

[devices.camera]
type = "tip_camera"
rate_hz = 5.0

[reference]''')
    path = tmp_path / "sensors.toml"
    path.write_text(text)
    trace = tmp_path / "t.csv"
    assert main(["run", str(path), "--trace", str(trace)]) == 0
    table = read_trace(trace)
    for column in ("dev.em.sensor0.position_mm[0]", "dev.fbg.peaks.wavelength_nm[0]",
                   "dev.camera.frames.frame_counter", "gt.tip_position_mm[0]"):
        assert column in table, column
    late = table["t_s"] > 1.0
    em = xyz(table, "dev.em.sensor0.position_mm")[late]
    rot = np.column_stack([table[f"gt.tip_rotation[{i}]"] for i in range(9)])[late]
    # the coil sits 5 mm behind the tip along the tip axis (ndi_aurora's sensor_offset_mm)
    coil = xyz(table, "gt.tip_position_mm")[late] + rot.reshape(-1, 3, 3) @ np.array([0, 0, -5.0])
    err = np.linalg.norm(em - coil, axis=1)
    assert np.all(np.isfinite(err))
    assert 0.3 < np.sqrt(np.mean(err**2)) < 3.0  # Aurora noise (0.7 mm/axis) + 25 ms of motion
    wl = table["dev.fbg.peaks.wavelength_nm[0]"][late]
    assert np.all((wl > 1500) & (wl < 1600))
    assert table["dev.camera.frames.frame_counter"][late].max() >= 5


def test_bit_reproducible_across_processes(tmp_path: Path) -> None:
    """Same scenario + seed in two processes (different hash seeds): identical trace bytes."""
    import os
    import subprocess
    import sys

    text = CIRCLE.split("[variants.")[0].replace("[reference]", '''
[devices.em]
type = "ndi_aurora"

[devices.fbg]
type = "fbg_interrogator"
rate_hz = 500.0

[reference]''')
    path = tmp_path / "s.toml"
    path.write_text(text)
    for k in (1, 2):
        env = os.environ | {"PYTHONHASHSEED": str(k)}
        subprocess.run([sys.executable, "-m", "hil.cli", "run", str(path), "--set",
                        "duration_s=1.5", "--trace", str(tmp_path / f"t{k}.csv")],
                       check=True, capture_output=True, timeout=600, env=env)
    assert (tmp_path / "t1.csv").read_bytes() == (tmp_path / "t2.csv").read_bytes()
