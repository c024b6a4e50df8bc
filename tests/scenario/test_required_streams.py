"""A required stream that delivers nothing stops the run with a clear error; one that stops
mid-run is reported with its gaps (issue 8, section 2)."""

from __future__ import annotations

import socket
import time
from pathlib import Path

import pytest

from hil.cli import main
from hil.run import run_scenario
from hil.scenario.assemble import STREAMS, assemble
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = (ROOT / "scenarios" / "ch3-cc-circle.toml").read_text().split("[variants.")[0]


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_fbg_link_with_no_interrogator_is_an_error_early(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    port = _free_udp_port()  # nothing sends to it
    path = tmp_path / "fbg.toml"
    path.write_text(CIRCLE.replace("[reference]", f'''[devices.fbg]
type = "fbg_interrogator"
rate_hz = 1000.0
link = "udp://127.0.0.1:{port}"

[reference]'''))
    t0 = time.perf_counter()
    assert main(["run", str(path), "--realtime", "--set", "duration_s=60"]) == 2
    assert time.perf_counter() - t0 < 30.0  # stopped after ~3 s, not after the 60 s duration
    err = capsys.readouterr().err
    assert "device 'fbg'" in err and f"udp://127.0.0.1:{port}" in err
    assert "Traceback" not in err


def test_a_stream_that_stops_is_reported_with_its_gap() -> None:
    sc = load(str(ROOT / "scenarios" / "ch3-cc-circle-drives.toml"),
              ["duration_s=6", "devices.drives.silent_after_s=3.0"])
    result = run_scenario(sc)
    (report,) = result.streams
    assert report.spec.label == "drives.state" and report.messages > 10
    (gap,) = report.gaps
    assert 2.9 < gap[0] < 3.2 and gap[1] == pytest.approx(6.0)


def test_every_device_stream_is_watched() -> None:
    sc = load(str(ROOT / "scenarios" / "ch3-cc-circle-drives.toml"))
    watch = assemble(sc).graph.nodes[STREAMS]
    assert [s.label for s in watch.specs] == ["drives.state"]  # type: ignore[attr-defined]


def test_run_warns_about_stream_gaps(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(ROOT / "scenarios" / "ch3-cc-circle-drives.toml"), "--set",
                 "duration_s=5", "--set", "devices.drives.silent_after_s=3.0"]) == 0
    err = capsys.readouterr().err
    assert "warning: stream gaps" in err and "drives.state (memory)" in err
