"""End to end: `hil run` on the thesis scenarios, determinism, trace recomputation, errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hil import metrics
from hil.cli import main
from hil.paths import polyline_distance
from hil.scenario import load
from hil.trace import read_trace

ROOT = Path(__file__).resolve().parents[2]
SQUARE = str(ROOT / "scenarios" / "ch3-cc-square.toml")


def test_ch3_square_mean_tracking_error_below_0_1_mm(tmp_path: Path) -> None:
    out = tmp_path / "m.json"
    assert main(["run", SQUARE, "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["scenario"] == "ch3-cc-square"
    assert doc["seed"] == 1
    assert set(doc) == {"scenario", "seed", "overrides", "metrics", "comparisons"}
    # thesis §3.3.1 reports 0.0443 mm; a 20 Hz loop lags a 1 mm/s target by ~0.05 mm
    assert 0.0 < doc["metrics"]["tracking_error_mean_mm"] < 0.1
    # the 20 Hz reference ticks at 0, 0.05, ..., 80 s; ground truth is sampled, so the
    # controller acts on the first target too
    assert doc["metrics"]["control_steps"] == 1601


def test_same_seed_gives_byte_identical_json(tmp_path: Path) -> None:
    args = ["run", SQUARE, "--set", "duration_s=12", "--set", "reference.period_s=6"]
    for name in ("a.json", "b.json"):
        assert main([*args, "--json", str(tmp_path / name)]) == 0
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    assert main([*args, "--seed", "2", "--json", str(tmp_path / "c.json")]) == 0
    assert json.loads((tmp_path / "c.json").read_text())["seed"] == 2


def test_metrics_recomputed_from_trace_equal_json(tmp_path: Path) -> None:
    circle = str(ROOT / "scenarios" / "ch3-cc-circle.toml")
    js, tr = tmp_path / "m.json", tmp_path / "trace.csv"
    assert main(["run", circle, "--set", "duration_s=25", "--json", str(js),
                 "--trace", str(tr)]) == 0
    table = read_trace(tr)
    expected = json.loads(js.read_text())["metrics"]
    # ground truth and estimates are separate columns
    assert "gt.tip_position_mm[0]" in table and "est.feedback.position_mm[0]" in table
    assert "cmd.position[2]" in table and "gt.actuator_position[2]" in table
    path_mm = np.loadtxt(f"{tr}.path.csv", delimiter=",", skiprows=1)
    sc = load(circle, ["duration_s=25"])
    again = metrics.compute(table, path_mm, True, sc.metrics)
    assert again == expected
    # and by hand, the way a user would in pandas
    keep = table["t_s"] >= sc.metrics.start_s
    gt = metrics.xyz(table, "gt.tip_position_mm")[keep]
    err = np.linalg.norm(gt - metrics.xyz(table, "target.position_mm")[keep], axis=1)
    assert np.mean(err) == pytest.approx(expected["tracking_error_mean_mm"], rel=1e-12)
    dev = polyline_distance(gt, path_mm, closed=True)
    assert np.max(dev) == pytest.approx(expected["path_deviation_max_mm"], rel=1e-12)
    # issue 5: the same seed on the realistic plant: the CC model is wrong, by a measured amount,
    # and the loop still converges
    realistic = json.loads(js.read_text())["comparisons"]["realistic_plant"]["metrics"]
    assert realistic["tracking_error_mean_mm"] > 1.5 * expected["tracking_error_mean_mm"]
    assert realistic["tracking_error_max_mm"] < 1.0
    again_variant = metrics.compute(read_trace(tmp_path / "trace.realistic_plant.csv"), path_mm,
                                    True, sc.metrics)
    assert again_variant == realistic


def _write(tmp_path: Path, text: str) -> str:
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return str(p)


GOOD = (ROOT / "scenarios" / "ch3-cc-square.toml").read_text()


@pytest.mark.parametrize(("mutation", "needles"), [
    (("kp = 1.0", "kpp = 1.0"), ["controller.kpp", "did you mean 'controller.kp'"]),
    (("kp = 1.0", 'kp = "fast"'), ["controller.kp", "a number", "'fast'"]),
    (('type = "cc_model"', 'type = "cc_modle"'), ["controller.type", "did you mean 'cc_model'"]),
    (("duration_s = 80.0", "duraton_s = 80.0"), ["duraton_s", "did you mean 'duration_s'"]),
    (('plane = "xz"', 'plane = "xq"'), ["reference.plane", "one of 'xy', 'xz', 'yz'"]),
    (("max_step = [0.5, 0.05, 0.1]", "max_step = [0.5, 0.05]"),
     ["controller.max_step", "3 values"]),
    (('model = "tendon_planar"', 'model = "pneumatic_3ch"'),
     ["controller.model 'pneumatic_3ch' drives the actuators stepper1_steps"]),
])
def test_user_errors_exit_2_naming_the_key(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           mutation: tuple[str, str], needles: list[str]) -> None:
    assert mutation[0] in GOOD
    path = _write(tmp_path, GOOD.replace(mutation[0], mutation[1], 1))
    assert main(["run", path]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    flat = " ".join(err.split())
    assert "bad.toml" in flat
    for needle in needles:
        assert needle in flat


def test_validate_and_list(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["validate", SQUARE]) == 0
    text = capsys.readouterr().out
    assert "controller.command -> plant.actuator_command" in text
    assert main(["list"]) == 0
    text = capsys.readouterr().out
    for name in ("tendon_planar", "soft_pneumatic_3ch", "cc_model", "udp"):
        assert name in text


def test_bad_override_and_missing_file(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", SQUARE, "--set", "nonsense"]) == 2
    assert main(["run", "no-such-scenario"]) == 2
    assert main(["run", SQUARE, "--set", "feedback=plant.nowhere"]) == 2
    err = capsys.readouterr().err
    assert "expected key.path=value" in err
    assert "no scenario 'no-such-scenario'" in err
    assert "'plant' has no output 'nowhere'" in err


def test_console_script_exit_codes() -> None:
    """The installed `hil` entry point: 0 ok, 2 usage error."""
    hil = Path(sys.executable).with_name("hil")
    ok = subprocess.run([str(hil), "validate", SQUARE], capture_output=True, timeout=60)
    assert ok.returncode == 0
    bad = subprocess.run([str(hil), "run", "--bogus"], capture_output=True, timeout=60)
    assert bad.returncode == 2
    assert b"Traceback" not in bad.stderr


def test_variants_run_with_the_same_seed_and_fill_comparisons(tmp_path: Path) -> None:
    text = GOOD.replace("duration_s = 80.0", "duration_s = 10.0") + (
        '\n[variants.slow_gain]\n"controller.kp" = 0.5\n')
    path = _write(tmp_path, text)
    js = tmp_path / "m.json"
    assert main(["run", path, "--json", str(js), "--trace", str(tmp_path / "t.csv")]) == 0
    doc = json.loads(js.read_text())
    comp = doc["comparisons"]["slow_gain"]
    main_err = doc["metrics"]["tracking_error_mean_mm"]
    slow_err = comp["metrics"]["tracking_error_mean_mm"]
    assert slow_err > main_err  # half the gain lags a moving target twice as far
    assert comp["variant_vs_main_pct"]["tracking_error_mean_mm"] == pytest.approx(
        100 * (slow_err - main_err) / main_err)
    variant_trace = read_trace(tmp_path / "t.slow_gain.csv")
    assert len(variant_trace["t_s"]) == doc["metrics"]["control_steps"]


def test_bad_variant_names_the_variant_key(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path, GOOD + '\n[variants.oops]\n"controller.kpp" = 0.5\n')
    assert main(["validate", path]) == 2
    assert "variants.oops -> controller.kpp" in " ".join(capsys.readouterr().err.split())


def test_realtime_run_uses_the_same_graph_on_the_wall_clock(tmp_path: Path) -> None:
    import time

    js = tmp_path / "rt.json"
    t0 = time.perf_counter()
    assert main(["run", SQUARE, "--realtime", "--set", "duration_s=1.0", "--json", str(js)]) == 0
    assert time.perf_counter() - t0 >= 1.0
    steps = json.loads(js.read_text())["metrics"]["control_steps"]
    # 20 Hz for 1 s of wall time: at most 21 ticks (0 ... 1 s); a busy machine runs late
    # ticks late, never early, so only a wide lower bound
    assert 5 <= steps <= 21


def test_parquet_trace_round_trip(tmp_path: Path) -> None:
    pq = tmp_path / "t.parquet"
    assert main(["run", SQUARE, "--set", "duration_s=2", "--trace", str(pq)]) == 0
    table = read_trace(pq)
    assert len(table["t_s"]) == 41 and "gt.tip_position_mm[2]" in table


def test_plot_is_written(tmp_path: Path) -> None:
    png = tmp_path / "run.png"
    assert main(["run", SQUARE, "--set", "duration_s=3", "--plot", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_plugin_commands_take_their_own_options() -> None:
    """`hil can-hub --port 0` and `hil serve camera --port 0` print where to connect."""
    from hil.process import served, stop_process

    for args, prefix in ((["can-hub", "--port", "0"], "127.0.0.1:"),
                         (["serve", "camera", "--port", "0"], "http://127.0.0.1:")):
        with served("hil.cli", *args, deadline_s=20) as (proc, line):
            assert line.startswith(prefix), line
            assert stop_process(proc) == 0  # SIGTERM is a clean stop


def test_unreadable_scenario_and_unknown_link_scheme(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", str(tmp_path)]) == 2  # a directory
    bad = tmp_path / "link.toml"
    bad.write_text(GOOD.replace("[reference]", '[devices.fbg]\ntype = "fbg_interrogator"\n'
                                               'link = "udpp://127.0.0.1:5"\n\n[reference]'))
    assert main(["run", str(bad), "--realtime", "--set", "duration_s=0.1"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "cannot read it as a TOML file" in err
    assert "unknown scheme 'udpp' (did you mean 'udp'?)" in err
    assert "Traceback" not in err


@pytest.mark.parametrize(("device", "needle"), [
    ('type = "tip_camera"\nscene = "lgo"', "devices.d.scene': expected one of 'lego', 'liver'"),
    ('type = "ndi_aurora"\nn_sensors = 7', "n_sensors must be 1..4"),
    ('type = "fbg_interrogator"\nrate_hz = 9000.0', "scan rate must be in"),
    ('type = "cia402_drives"\nsteps_per_unit = [1.0, 2.0]', "steps_per_unit needs 3 values"),
])
def test_bad_device_parameters_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                      device: str, needle: str) -> None:
    path = _write(tmp_path, GOOD.replace("[reference]", f"[devices.d]\n{device}\n\n[reference]"))
    assert main(["validate", path]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "bad.toml" in err and "Traceback" not in err


def test_list_params_shows_the_scenario_keys(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list", "--params", "cc_model"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "kp" in text and "a number" in text and "a list of 3 numbers" in text
    assert main(["list", "--params", "cc_modle"]) == 2


def test_bench_and_serve_name_what_exists(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "nope", "--x"]) == 2
    assert main(["serve", "nope", "--port", "0"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "known: devices" in err and "known: camera, em-tracker, fbg, stepper" in err
