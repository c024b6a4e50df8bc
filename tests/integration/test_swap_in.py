"""The swap-in contract: one scenario, only the device's ``link`` changed, run in real time
against the emulator started as its own process on a real transport (as a real device would be).
"""

from __future__ import annotations

import socket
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


def _run(tmp_path: Path, device: str, duration_s: float = 1.5) -> dict[str, np.ndarray]:
    path = tmp_path / "rt.toml"
    path.write_text(BASE.replace("[reference]", device + "\n[reference]"))
    trace = tmp_path / "rt.csv"
    assert main(["run", str(path), "--realtime", "--set", f"duration_s={duration_s}",
                 "--trace", str(trace)]) == 0
    return read_trace(trace)


def _late(table: dict[str, np.ndarray], column: str) -> np.ndarray:
    assert column in table, sorted(table)[:20]
    return table[column][table["t_s"] > 0.75]


def test_fbg_over_udp(tmp_path: Path) -> None:
    port = _free_udp_port()
    with served("devices.fbg.serve", "--dest", f"127.0.0.1:{port}", "--maintenance-port", "0"):
        table = _run(tmp_path, f'[devices.fbg]\ntype = "fbg_interrogator"\n'
                               f'link = "udp://127.0.0.1:{port}"\n')
    wl = _late(table, "dev.fbg.peaks.wavelength_nm[0]")
    assert len(wl) > 5 and np.all((wl > 1500) & (wl < 1600))


def test_em_tracker_over_a_pty(tmp_path: Path) -> None:
    with served("devices.em_tracker.serve") as (_, line):
        pty = line.split()[0]
        table = _run(tmp_path, f'[devices.em]\ntype = "ndi_aurora"\nlink = "serial://{pty}"\n')
    frames = _late(table, "dev.em.sensor0.frame_number")
    assert len(frames) > 5 and np.all(np.diff(frames) >= 0) and frames[-1] > frames[0]


def test_camera_over_http(tmp_path: Path) -> None:
    with served("devices.camera.serve", "--port", "0", "--fps", "20") as (_, url):
        table = _run(tmp_path, f'[devices.camera]\ntype = "tip_camera"\nlink = "{url}"\n')
    counters = _late(table, "dev.camera.frames.frame_counter")
    assert len(counters) > 5 and counters[-1] > counters[0]
    # the server's Unix-time stamps are mapped onto the run clock: sampled shortly before now
    age = _late(table, "t_s") - _late(table, "dev.camera.frames.t_sample_s")
    assert np.all((age > -0.01) & (age < 0.5))
    # the server's Unix-time stamps are mapped onto the run clock: sampled shortly before now
    age = table["t_s"] - table["dev.camera.frames.t_sample_s"]
    assert np.all((age[table["t_s"] > 0.75] > -0.01) & (age[table["t_s"] > 0.75] < 0.5))


def test_drives_over_the_socketcand_hub(tmp_path: Path) -> None:
    with served("devices.can_stepper.hub", "--port", "0") as (_, hub), \
            served("devices.can_stepper.serve", "--can", f"socketcand://{hub}/can0",
                   "--nodes", "3"):
        table = _run(tmp_path, f'[devices.drives]\ntype = "cia402_drives"\nrate_hz = 20.0\n'
                               f'link = "socketcand://{hub}/can0"\n', duration_s=2.0)
    measured = _late(table, "dev.drives.state.position[0]")
    commanded = _late(table, "cmd.position[0]")
    assert np.all(np.isfinite(measured)) and measured.max() > 0  # the real drives moved
    assert measured.max() <= commanded.max() + 1e-9


