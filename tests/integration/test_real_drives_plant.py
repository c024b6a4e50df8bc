"""Real actuators, simulated robot: ch3-cc-circle-drives with its drives on a real socketcand
bus (``hil can-hub`` + ``hil serve stepper`` as their own processes). The simulated plant must
follow the position actual the drives report, so the tip tracks the circle; before, the plant
stayed frozen while the commands ramped up and the run still exited 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.cli import main
from hil.process import served
from hil.trace import read_trace

ROOT = Path(__file__).resolve().parents[2]
DRIVES = (ROOT / "scenarios" / "ch3-cc-circle-drives.toml").read_text()


def test_plant_follows_real_drives_and_tracks(tmp_path: Path) -> None:
    with served("devices.can_stepper.hub", "--port", "0") as (_, hub), \
            served("devices.can_stepper.serve", "--can", f"socketcand://{hub}/can0",
                   "--nodes", "3"):
        scen = tmp_path / "drives.toml"
        link = f'link = "socketcand://{hub}/can0"\n'
        scen.write_text(DRIVES.replace('type = "cia402_drives"\n',
                                       'type = "cia402_drives"\n' + link))
        trace = tmp_path / "t.csv"
        # a fast, small circle close to straight, so that a few seconds show tracking
        assert main(["run", str(scen), "--realtime", "--set", "duration_s=8",
                     "--set", "reference.size_mm=6", "--set", "reference.period_s=6",
                     "--set", "reference.offset_mm=[-3.0, 0.0, 98.0]",
                     "--trace", str(trace)]) == 0
    t = read_trace(trace)
    measured = t["dev.drives.state.position[0]"]
    plant = t["gt.actuator_position[0]"]
    ok = np.isfinite(measured)
    assert ok.sum() > 10 and np.nanmax(measured) > 10.0  # the real drives moved (steps)
    # the simulated plant follows the drives' reported positions (within one SYNC of motion:
    # 1000 steps/s x 50 ms), it does not stay frozen at its start
    assert np.nanmax(plant) > 10.0
    late = ok & (t["t_s"] > 2.0)
    assert np.max(np.abs(plant[late] - measured[late])) < 60.0
    err = np.linalg.norm(np.stack([t[f"gt.tip_position_mm[{i}]"] - t[f"target.position_mm[{i}]"]
                                   for i in range(3)]), axis=0)
    # the tip reaches the moving target: early error (straight robot, target 3 mm off axis)
    # shrinks to a fraction of it
    assert np.median(err[t["t_s"] > 5.0]) < 0.5 * np.median(err[t["t_s"] < 1.0])
