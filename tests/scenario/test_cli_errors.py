"""No silent failures, no tracebacks (issue 8 §3) and the user commands of §5, through the CLI.

Each bad input ends in exit 2 with one line naming the file, the key and what was expected;
`validate` rejects what `run` would; output paths are checked before a run starts.
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from hil.cli import _metrics_table, main
from hil.process import spawn_module, stop_process

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = str(ROOT / "scenarios" / "ch3-cc-circle.toml")
SQUARE = str(ROOT / "scenarios" / "ch3-cc-square.toml")
#: A short run of the square (12 simulated seconds, about a second of wall time).
SHORT = ["--set", "duration_s=2", "--set", "reference.period_s=6"]


def _one_error_line(capsys: pytest.CaptureFixture[str]) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("error: ")
    return lines[0]


@pytest.mark.parametrize(("args", "needles"), [
    (["--seed", "-1"], ["key 'seed'", "an integer >= 0", "-1"]),
    (["--set", "duration_s=inf"], ["key 'duration_s'", "a finite number", "inf"]),
    (["--set", "plant.length_mm=inf"], ["key 'plant.length_mm'", "a finite number"]),
    (["--set", "reference.offset_mm=[nan,0,0]"], ["key 'reference.offset_mm[0]'", "finite"]),
    (["--set", "controller.beta=nan"], ["key 'controller.beta'", "a finite number", "nan"]),
    (["--set", "physics_rate_hz=1e12"], ["key 'physics_rate_hz'", "<= 1e+06"]),
    (["--set", 'devices.fbg.type="fbg_interrogator"', "--set", "devices.fbg.latency_s=nan"],
     ["key 'devices.fbg.latency_s'", "a finite number"]),
    (["--set", 'devices.fbg.type="fbg_interrogator"', "--set", "devices.fbg.latency_s=-0.01"],
     ["key 'devices.fbg.latency_s'", "a latency in s, >= 0"]),
    (["--set", "controler.kp=0.5"], ["key 'controler'", "did you mean [controller]"]),
])
@pytest.mark.parametrize("command", ["run", "validate"])
def test_bad_values_exit_2_with_one_line_naming_the_key(
        capsys: pytest.CaptureFixture[str], command: str, args: list[str],
        needles: list[str]) -> None:
    assert main([command, CIRCLE, *args]) == 2
    line = _one_error_line(capsys)
    assert CIRCLE in line
    for needle in needles:
        assert needle in line


@pytest.mark.parametrize("command", ["run", "validate"])
def test_nan_in_a_path_csv_row_names_file_and_line(tmp_path: Path, command: str,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    csv = tmp_path / "p.csv"
    csv.write_text("x_mm,y_mm,z_mm\n0,0,60\n1,nan,60\n")
    assert main([command, SQUARE, "--set", f"reference.path={csv}"]) == 2
    assert f"{csv}:3: expected finite numbers" in _one_error_line(capsys)


@pytest.mark.parametrize(("option", "bad"), [
    ("--json", "{dir}"), ("--json", "{dir}/"), ("--trace", "{dir}"), ("--plot", "{dir}"),
    ("--json", "{file}/m.json"), ("--plot", "/proc/no/run.png"), ("--trace", "{dir}/t.txt"),
])
def test_unwritable_outputs_are_refused_before_the_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, bad: str) -> None:
    (tmp_path / "a_file").write_text("")
    path = bad.format(dir=tmp_path, file=tmp_path / "a_file")
    good = tmp_path / "m.json" if option != "--json" else tmp_path / "t.csv"
    other = "--trace" if option == "--json" else "--json"
    # a run of an hour of simulated time: refused at once, or this test would not end soon
    assert main(["run", SQUARE, "--set", "duration_s=3600", option, path, other, str(good)]) == 2
    line = _one_error_line(capsys)
    assert f"{option} {path}" in line
    assert not good.exists()  # nothing ran, nothing was half written


def test_validate_assembles_every_variant(tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    scen = tmp_path / "s.toml"
    # valid for the schema, but the variant's graph cannot be built (no such output)
    scen.write_text(Path(SQUARE).read_text() + '\n[variants.broken]\n"feedback" = "em.sensor0"\n')
    assert main(["validate", str(scen)]) == 2
    line = _one_error_line(capsys)
    assert f"{scen}: variants.broken: " in line and "no node named 'em'" in line
    assert main(["validate", CIRCLE]) == 0
    assert "variant realistic_plant" in capsys.readouterr().out


@pytest.mark.parametrize("command", ["validate", "run"])
def test_an_empty_metrics_window_warns_and_exits_0(
        command: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main([command, SQUARE, *SHORT, "--set", "metrics.start_s=3"]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "warning:" in err and "metrics window is empty" in err and "metrics.start_s (3 s)" in err


def test_json_records_overrides_and_stays_byte_identical(tmp_path: Path) -> None:
    a, b, c = (tmp_path / f"{n}.json" for n in "abc")
    assert main(["run", SQUARE, *SHORT, "--json", str(a)]) == 0
    assert main(["run", SQUARE, *SHORT, "--json", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    assert main(["run", SQUARE, *SHORT, "--set", "controller.kp=0.5", "--json", str(c)]) == 0
    doc_a, doc_c = json.loads(a.read_text()), json.loads(c.read_text())
    assert doc_a["overrides"] == ["duration_s=2", "reference.period_s=6"]
    assert doc_c["overrides"] == ["duration_s=2", "reference.period_s=6", "controller.kp=0.5"]


def test_the_change_column_is_the_variant_relative_to_this_run(
        capsys: pytest.CaptureFixture[str]) -> None:
    from rich.console import Console

    table = _metrics_table("s", 1, {"tracking_error_mean_mm": 1.0, "control_steps": 10},
                           {"worse": {"tracking_error_mean_mm": 1.86, "control_steps": 10}})
    console = Console(width=200)
    with console.capture() as cap:
        console.print(table)
    text = cap.get()
    assert "+86.0 %" in text and "-46" not in text


def test_version_list_scenarios_and_params_of_scenario_tables(
        capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import version

    with pytest.raises(SystemExit) as info:
        main(["--version"])
    assert info.value.code == 0
    assert version("continuum-hil") in capsys.readouterr().out
    assert main(["list", "scenarios"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    for name in ("ch3-cc-square", "ch3-cc-circle", "ch3-cc-circle-drives"):
        assert name in text
    assert "Tendon robot, CC Jacobian control" in text
    expected = {"scenario": ["duration_s", "unit s", "physics_rate_hz", "unit Hz"],
                "reference": ["size_mm", "unit mm", "plane", "period_s"],
                "metrics": ["start_s", "reach_tolerance_mm"],
                "outputs": ["json", "trace", "plot"],
                "disturbances": ["kind", "start_s", "end_s", "default inf"],
                "variants": ["variant_vs_main_pct"]}
    for table, needles in expected.items():
        assert main(["list", "--params", table]) == 0
        text = " ".join(capsys.readouterr().out.split())
        for needle in needles:
            assert needle in text, (table, needle)


def test_bench_help_lists_every_bench_and_passes_through(
        capsys: pytest.CaptureFixture[str]) -> None:
    from importlib.metadata import entry_points

    assert main(["bench", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    benches = [ep.name for ep in entry_points(group="continuum_hil.bench")]
    assert benches
    for name in benches:
        assert name in text
    assert "sustained FBG scan rate" in text  # the one-line description
    hil = Path(sys.executable).with_name("hil")
    out = subprocess.run([str(hil), "bench", "devices.fbg", "--help"], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0 and "usage: hil bench devices.fbg" in out.stdout


# -- emulator processes ---------------------------------------------------------------------

LINK = re.compile(r'^link = "([^"]+)"')


def test_serve_stepper_exits_1_with_a_message_when_its_hub_goes_away() -> None:
    hub, addr = spawn_module("devices.can_stepper.hub", "--port", "0", what="can-hub")
    stepper = None
    try:
        link_line = hub.stdout.readline() if hub.stdout else ""
        assert LINK.match(link_line) and LINK.match(link_line)[1] == f"socketcand://{addr}/can0"
        stepper, line = spawn_module("devices.can_stepper.serve", "--can",
                                     f"socketcand://{addr}/can0", what="serve stepper",
                                     stderr=subprocess.PIPE)
        assert stepper.stdout is not None
        assert LINK.match(stepper.stdout.readline())[1] == f"socketcand://{addr}/can0"
        hub.kill()
        hub.wait(10)
        t0 = time.monotonic()
        code = stepper.wait(20)  # bounded: it used to spin at 100 % CPU forever
        assert code == 1, code
        assert time.monotonic() - t0 < 20
        assert stepper.stderr is not None
        err = stepper.stderr.read()
        assert "CAN hub" in err and "closed the connection" in err
    finally:
        stop_process(hub)
        if stepper is not None:
            stop_process(stepper)


@pytest.mark.parametrize(("module", "args"), [
    ("devices.fbg.serve", ["--dest", "127.0.0.1:{port}", "--maintenance-port", "0"]),
    ("devices.em_tracker.serve", []),
    ("devices.camera.serve", ["--port", "0", "--fps", "5"]),
])
def test_emulators_print_the_link_line_a_scenario_needs(module: str, args: list[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx:  # where the FBG sends
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        proc, first = spawn_module(module, *(a.format(port=port) for a in args), what=module,
                                   stderr=subprocess.DEVNULL)
        try:
            assert proc.stdout is not None
            match = LINK.match(proc.stdout.readline())
            assert match, first
            expected = {"devices.fbg.serve": f"udp://127.0.0.1:{port}?remote=127.0.0.1:",
                        "devices.em_tracker.serve": f"serial://{first.split()[0]}",
                        "devices.camera.serve": first}[module]
            assert match[1].startswith(expected)
        finally:
            stop_process(proc)
