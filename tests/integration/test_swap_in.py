"""The swap-in contract: one scenario, only the device's ``link`` changed, run in real time
against the emulator started as its own process on a real transport (as a real device would be).

The runs are short and of fixed length (a CLI run), so the checks look at the samples after the
device's start-up (the first one it delivered), never at a fixed instant: on a slow or busy
machine the start-up (a serial init, a CANopen bring-up of ~30 SDOs per drive) takes longer.
"""

from __future__ import annotations

import socket
import urllib.request
from pathlib import Path

import numpy as np

from hil.cli import main
from hil.process import served
from hil.trace import read_trace

ROOT = Path(__file__).resolve().parents[2]
BASE = (ROOT / "scenarios" / "ch3-cc-circle.toml").read_text().split("[variants.")[0]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


#: Wall time of each real-time run (s): start-up + enough samples on a slow, busy machine.
DURATION_S = 4.0


def _run(tmp_path: Path, device: str, duration_s: float = DURATION_S) -> dict[str, np.ndarray]:
    path = tmp_path / "rt.toml"
    path.write_text(BASE.replace("[reference]", device + "\n[reference]"))
    trace = tmp_path / "rt.csv"
    assert main(["run", str(path), "--realtime", "--set", f"duration_s={duration_s}",
                 "--trace", str(trace)]) == 0
    return read_trace(trace)


def _late(table: dict[str, np.ndarray], column: str, *, key: str | None = None) -> np.ndarray:
    """``column`` from the first row where the device's ``key`` column (default: ``column``) has
    a value on: after its start-up, however long that took. At least 5 rows."""
    for c in (column, key or column):
        assert c in table, sorted(table)[:20]
    delivered = np.flatnonzero(np.isfinite(table[key or column]))
    assert len(delivered) > 0, f"{key or column}: no sample in the whole run"
    late = table[column][delivered[0]:]
    assert len(late) >= 5, f"{key or column}: first sample at t = " \
                           f"{table['t_s'][delivered[0]]:.2f} s, too late for the checks"
    return late


def test_fbg_over_udp(tmp_path: Path) -> None:
    port = _free_udp_port()
    with served("devices.fbg.serve", "--dest", f"127.0.0.1:{port}", "--maintenance-port", "0"):
        table = _run(tmp_path, f'[devices.fbg]\ntype = "fbg_interrogator"\n'
                               f'link = "udp://127.0.0.1:{port}"\n')
    wl = _late(table, "dev.fbg.peaks.wavelength_nm[0]")
    assert np.all((wl > 1500) & (wl < 1600))


def test_em_tracker_over_a_pty(tmp_path: Path) -> None:
    with served("devices.em_tracker.serve") as (_, line):
        pty = line.split()[0]
        table = _run(tmp_path, f'[devices.em]\ntype = "ndi_aurora"\nlink = "serial://{pty}"\n')
    frames = _late(table, "dev.em.sensor0.frame_number")
    assert np.all(np.diff(frames) >= 0) and frames[-1] > frames[0]


def test_camera_over_http(tmp_path: Path) -> None:
    with served("devices.camera.serve", "--port", "0", "--fps", "20") as (_, url):
        # the first frame builds the scene (slow); a snapshot waits for it before the run
        snapshot = url.replace("/stream", "/snapshot.jpg")
        assert urllib.request.urlopen(snapshot, timeout=30).status == 200
        table = _run(tmp_path, f'[devices.camera]\ntype = "tip_camera"\nlink = "{url}"\n')
    counters = _late(table, "dev.camera.frames.frame_counter")
    assert np.all(np.diff(counters) >= 0) and counters[-1] > counters[0]
    # the server's Unix-time stamps are mapped onto the run clock: sampled before the row's
    # time (up to one 50 ms control period plus render and transfer: a wide bound)
    key = "dev.camera.frames.frame_counter"
    age = _late(table, "t_s", key=key) - _late(table, "dev.camera.frames.t_sample_s", key=key)
    assert np.all(age > -0.01) and np.median(age) < 1.0


def test_drives_over_the_socketcand_hub(tmp_path: Path) -> None:
    with served("devices.can_stepper.hub", "--port", "0") as (_, hub), \
            served("devices.can_stepper.serve", "--can", f"socketcand://{hub}/can0",
                   "--nodes", "3"):
        table = _run(tmp_path, f'[devices.drives]\ntype = "cia402_drives"\nrate_hz = 20.0\n'
                               f'link = "socketcand://{hub}/can0"\n')
    key = "dev.drives.state.position[0]"
    measured = _late(table, key)
    commanded = _late(table, "cmd.position[0]", key=key)
    # once the bring-up is done, every row has a TPDO position; the real drives moved
    assert np.all(np.isfinite(measured)) and measured.max() > 0
    assert measured.max() <= commanded.max() + 1e-9


