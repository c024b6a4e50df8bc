"""Bad values and bad files a user can pass get one clear error naming the key or file, never a
traceback mid-run or a run that ends in garbage (issue 8, section 3). Schema and loaders only:
no run, fast."""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from controllers.lgpr_controller import load_samples
from fusion.fbg_motion import FbgMotionModel
from hil.errors import HilError, ScenarioError
from hil.scenario import load

ROOT = Path(__file__).resolve().parents[2]


def _scenario(name: str) -> str:
    return str(ROOT / "scenarios" / f"{name}.toml")


@pytest.mark.parametrize(("scenario", "override", "key"), [
    ("ch3-cc-square", "controller.length_mm=0.0", "controller.length_mm"),
    ("ch3-cc-square", "controller.length_mm=-1.0", "controller.length_mm"),
    ("ch3-cc-square", "controller.tendon_spacing_mm=0.0", "controller.tendon_spacing_mm"),
    ("ch3-cc-circle", "controller.chamber_offset_mm=0.0", "controller.chamber_offset_mm"),
    ("ch3-cc-circle", "controller.steps_per_mm=[0.0, 100.0, 100.0]", "controller.steps_per_mm"),
    ("ch6-elephant", "controller.length_mm=0.0", "controller.length_mm"),
    ("ch6-occlusion", "fusers.gtsam.kinematics.length_mm=-1.0",
     "fusers.gtsam.kinematics.length_mm"),
])
def test_a_cc_model_length_must_be_positive(scenario: str, override: str, key: str) -> None:
    """A zero length ran to exit 0 with a frozen robot; a zero tendon spacing raised mid-run."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario(scenario), [override], quick=True)
    assert info.value.key == key
    assert "> 0" in info.value.expected


def _truncated_npz(tmp: Path) -> Path:
    good = tmp / "good.npz"
    np.savez(good, x=np.zeros((4, 5)), y=np.zeros((4, 3)))
    bad = tmp / "truncated.npz"
    bad.write_bytes(good.read_bytes()[:200])
    return bad


def _bare_npy(tmp: Path) -> Path:
    bad = tmp / "bare.npz"
    with bad.open("wb") as f:
        np.save(f, np.zeros((4, 5)))
    return bad


def _empty(tmp: Path) -> Path:
    bad = tmp / "empty.npz"
    bad.write_bytes(b"")
    return bad


@pytest.mark.parametrize("make", [_truncated_npz, _bare_npy, _empty])
def test_a_broken_lgpr_pretrain_file_is_named(tmp_path: Path, make: Callable[[Path], Path]) -> None:
    """A truncated, empty or bare-array file raised BadZipFile / EOFError / TypeError."""
    path = make(tmp_path)
    with pytest.raises(HilError, match=f"controller.pretrain: {path}.* is not an LGPR sample"):
        load_samples(path)


MOTION_MODEL = ROOT / "scenarios" / "data" / "fbg-motion.json"


@pytest.mark.parametrize(("edit", "field"), [
    (lambda d: d.__setitem__("info", 5), "info"),
    (lambda d: d["weights"].__setitem__(0, [0.0] * 32), "weights"),
    (lambda d: d["weights"].__setitem__(-1, [0.0, 0.0]), "weights"),
    (lambda d: d["weights"][0][0].__setitem__(0, float("nan")), "weights[0]"),
    (lambda d: d.__setitem__("step_s", 0.0), "step_s"),
    (lambda d: d.__setitem__("residual_px", [1.0, 2.0, 3.0]), "residual_px"),
])
def test_a_broken_fbg_motion_model_names_its_field(tmp_path: Path, edit: Callable[[dict], None],
                                                   field: str) -> None:
    """A 1-D weight matrix or a non-table info raised IndexError / TypeError; NaN weights or a
    zero step loaded silently (NaN motion, an estimate at every scan)."""
    doc = json.loads(MOTION_MODEL.read_text())
    edit(doc)
    path = tmp_path / "model.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(HilError, match=f"calibration {path}: field '{re.escape(field)}"):
        FbgMotionModel.load(path)
    FbgMotionModel.load(MOTION_MODEL)  # the shipped model still loads


@pytest.mark.parametrize(("override", "key"), [
    ("heartbeat_ms=-1", "heartbeat_ms"),
    ("heartbeat_ms=70000", "heartbeat_ms"),
    ("profile_acceleration_steps_s2=-1", "profile_acceleration_steps_s2"),
    ("profile_acceleration_steps_s2=0", "profile_acceleration_steps_s2"),
    ("profile_velocity_steps_s=0", "profile_velocity_steps_s"),
    ("heartbeat_timeout_s=-1.0", "heartbeat_timeout_s"),
    ("load_fraction=[0.0, -1.0, 0.0]", "load_fraction"),
    ("nodes=200", "nodes"),
])
def test_drive_settings_fit_their_canopen_objects(override: str, key: str) -> None:
    """A negative or too large heartbeat / acceleration was an OverflowError traceback when the
    master wrote it by SDO; a zero acceleration looked like a silent bus."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario("ch3-cc-circle-drives"), [f"devices.drives.{override}"], quick=True)
    assert info.value.key == f"devices.drives.{key}"


@pytest.mark.parametrize(("scenario", "override", "key"), [
    ("ch4-force", "task.width_px=0", "task.width_px"),
    ("ch4-force", "task.fov_diag_deg=0.0", "task.fov_diag_deg"),  # was reported as dwell_s
    ("ch6-liver", "task.height_px=-1", "task.height_px"),
    ("ch4-force", "devices.camera.noise_std_dn=-1.0", "devices.camera.noise_std_dn"),
    ("ch4-force", "devices.camera.exposure_s=-1.0", "devices.camera.exposure_s"),
    ("ch4-force", "devices.camera.robot_length_mm=0.0", "devices.camera.robot_length_mm"),
    ("ch4-force", "devices.camera.scene_distance_mm=-1.0", "devices.camera.scene_distance_mm"),
])
def test_camera_and_image_task_sizes_name_their_key(scenario: str, override: str,
                                                    key: str) -> None:
    """A zero image width scored every frame 200 px off; a negative noise or exposure rendered
    as none; all ran to exit 0."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario(scenario), [override], quick=True)
    assert info.value.key == key


@pytest.mark.parametrize(("scenario", "override", "key"), [
    ("ch6-liver", "estimators.template.truth_plane_z_mm=0.0",
     "estimators.template.truth_plane_z_mm"),
    ("ch6-liver", "estimators.enhanced.truth_focal_px=-1.0",
     "estimators.enhanced.truth_focal_px"),
    ("ch6-slam", "estimators.slam.width_px=0", "estimators.slam.width_px"),
    ("ch6-slam", "estimators.slam.focal_error_px=-1.0", "estimators.slam.focal_error_px"),
])
def test_estimator_camera_figures_name_their_key(scenario: str, override: str, key: str) -> None:
    """A zero truth plane or focal length dropped the estimator's scores silently; a zero SLAM
    image width gave a camera matrix centred at -0.5 px."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario(scenario), [override], quick=True)
    assert info.value.key == key


@pytest.mark.parametrize(("option", "value", "message"), [
    ("--step-s", "0", "argument --step-s: expected a finite number > 0"),
    ("--settle-s", "-1", "error: --settle-s must be > 1 s"),
    ("--hidden", "32,x", "argument --hidden: expected comma-separated integers >= 1"),
    ("--seed", "-1", "argument --seed: expected an integer >= 0"),
])
def test_fbg_motion_calibration_options_are_checked_before_the_sweep(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], option: str, value: str,
        message: str) -> None:
    """--step-s 0 ran the whole sweep and wrote a model with step_s = 0; --settle-s -1 was
    reported as the waypoints of a temporary scenario file."""
    from fusion.fbg_motion_train import main

    out = tmp_path / "m.json"
    assert _exit_code(main, ["--out", str(out), option, value]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


def _calibrate_main(name: str) -> Callable[[list[str]], int]:
    if name == "lgpr-explore":
        from controllers.lgpr_controller import explore_main
        return lambda argv: explore_main(["ch4-p2p", *argv])
    if name == "fbg-motion":
        from fusion.fbg_motion_train import main
        return main
    if name == "fbg-shape":
        from fusion.fbg_shape_calib import main as shape_main
        return shape_main
    from controllers.learned_pcc_calib import main as pcc_main
    return pcc_main


def _exit_code(main: Callable[[list[str]], int], argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:  # argparse's ap.exit / ap.error
        return int(exc.code or 0)


@pytest.mark.parametrize("name", ["lgpr-explore", "fbg-motion", "fbg-shape", "catheter-pcc"])
def test_calibrate_refuses_an_unwritable_out_before_it_records(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str) -> None:
    """--out a directory ran the whole recording first, then lost it (fbg-shape: a traceback)."""
    main = _calibrate_main(name)
    assert _exit_code(main, ["--out", str(tmp_path)]) == 2
    assert f"--out {tmp_path}: is a directory" in capsys.readouterr().err


@pytest.mark.parametrize(("argv", "message"), [
    (["--samples", "0"], "argument --samples: expected an integer >= 1, got '0'"),
    (["--seed", "-1"], "argument --seed: expected an integer >= 0"),  # was key 'seed'
    (["--samples", "99999999999999999999"], "simulated, more than a run's 1e+09 s"),  # ran on
    (["--set", "controller.settle_s=1e300"], "simulated, more than a run's"),  # OverflowError
])
def test_lgpr_explore_options_are_checked_before_the_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    """--samples 0 was reported as the scenario's controller.clusters; a huge count (or settle
    time) ran on for ever or was an OverflowError in the clock."""
    from controllers.lgpr_controller import explore_main

    out = tmp_path / "x.npz"
    assert _exit_code(explore_main, ["ch4-p2p", "--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_a_run_longer_than_the_clock_holds_is_refused_at_load() -> None:
    """duration_s = 1e300 passed the schema and was an OverflowError at the first event."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario("ch4-p2p"), ["duration_s=1e300"])
    assert info.value.key == "duration_s"


def test_a_path_csv_saved_with_a_bom_reads_as_without(tmp_path: Path) -> None:
    """A spreadsheet's "CSV UTF-8" starts with a BOM: its header was not recognised
    (reported as '\\ufeffx'), and a headerless file's first number was not a number."""
    from hil.paths import csv_path

    for text in ("x,y\n0,0\n1,2\n", "0,0\n1,2\n"):
        plain, bom = tmp_path / "plain.csv", tmp_path / "bom.csv"
        plain.write_text(text, encoding="utf-8")
        bom.write_text(text, encoding="utf-8-sig")
        args = (1.0, (0.0, 0.0, 0.0))
        np.testing.assert_array_equal(csv_path(bom, *args, plane="xy"),
                                      csv_path(plain, *args, plane="xy"))


@pytest.mark.parametrize(("scenario", "disturbance", "message"), [
    ("ch4-force", '{kind="push", start_s=1.0, end_s=5.0, force_n="big"}',
     "force_n must be 3 numbers, got 'big'"),  # was "could not convert string to float: 'b'"
    ("ch4-force", '{kind="push", start_s=1.0, end_s=5.0, ramp_s=-1.0}', "ramp_s must be >= 0"),
    ("ch4-load", '{kind="tip_mass", start_s=0.0, mass_g=-6.0}', "mass_g must be >= 0"),
])
def test_a_bad_disturbance_parameter_is_named(scenario: str, disturbance: str,
                                              message: str) -> None:
    """A string force named no key; a negative ramp or tip mass ran silently."""
    from hil.scenario.assemble import assemble

    sc = load(_scenario(scenario), [f"disturbances=[{disturbance}]"], quick=True)
    with pytest.raises(HilError, match=re.escape(message)):
        assemble(sc)


@pytest.mark.parametrize(("entry", "argv"), [
    ("devices.physics.bench:main", ["--seconds", "0"]),  # was ZeroDivisionError
    ("devices.physics.bench:main", ["--repeat", "0"]),  # was max() of an empty sequence
    ("devices.physics.bench:main", ["--rate-hz", "0"]),
    ("hil.bench_sim:main", ["--repeat", "0"]),  # ran every scenario first
    ("devices.fbg.bench:main", ["--duration", "-1"]),
    ("fusion.elm_bench:main", ["--repeats", "0"]),  # was IndexError
    ("fusion.elm_bench:main", ["--hidden", "0"]),
    ("fusion.bench:main", ["--duration", "0"]),  # was IndexError
    ("fusion.bench:main", ["--lag", "nan"]),
    ("fusion.fbg_shape_bench:main", ["--repeats", "0"]),  # a 'nan ms' figure, exit 0
    ("fusion.fbg_shape_bench:main", ["--repeats", "-1"]),  # was a numpy ValueError
    ("fusion.fbg_motion_bench:main", ["--repeat", "0"]),  # an 'inf ms' figure, exit 0
    ("devices.camera.bench:main", ["--frames", "0"]),  # was a numpy ValueError
    ("devices.camera.bench:main", ["--seconds", "0"]),  # ZeroDivisionError after the stream
    ("devices.camera.bench:main", ["--fps", "0"]),  # the server failed to start, 5 s later
    ("devices.em_tracker.bench:main", ["--seconds", "0"]),  # was IndexError
    ("devices.em_tracker.bench:main", ["--rate-hz", "0"]),  # was ZeroDivisionError
    ("devices.em_tracker.bench:main", ["--sensors", "5"]),
    ("devices.can_stepper.bench:main", ["--duration", "0"]),  # was ZeroDivisionError
    ("devices.can_stepper.bench:main", ["--rate", "0"]),
    ("devices.can_stepper.bench:main", ["--nodes", "0"]),  # was a ValueError traceback
    ("controllers.ch5_bench:infinity_main", ["--seed", "-1"]),  # was the scenario's key 'seed'
    ("controllers.ch5_bench:teleop_main", ["--first-seed", "-1"]),
])
def test_a_bench_refuses_a_count_or_duration_below_one(
        capsys: pytest.CaptureFixture[str], entry: str, argv: list[str]) -> None:
    import importlib

    module, func = entry.split(":")
    main = getattr(importlib.import_module(module), func)
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert f"error: argument {argv[0]}: expected " in err and "Traceback" not in err


def test_an_image_path_file_s_errors_speak_of_pixels(tmp_path: Path) -> None:
    """The same CSV reader as the paths in mm, but its errors say what the file is for."""
    from controllers.image_path import ImagePathParams, load_pixel_path

    bad = tmp_path / "px.csv"
    bad.write_text("u,v\n1,2\nx,3\n")
    with pytest.raises(HilError, match=r"px\.csv:3: expected numbers \(px\)"):
        load_pixel_path(ImagePathParams(path=bad.name), str(tmp_path))
    with pytest.raises(HilError, match=r"image path .*nope\.csv: cannot read"):
        load_pixel_path(ImagePathParams(path="nope.csv"), str(tmp_path))


@pytest.mark.parametrize(("module", "argv", "message"), [
    ("devices.fbg.serve", ["--dest", "no-such-host.invalid:1", "--duration", "1"],
     "cannot resolve the host"),
    ("devices.fbg.serve", ["--stuck-channel", "99", "--duration", "1"],
     "stuck_channel must be -1 (none) or a channel 0..0 of helical_16, got 99"),
    ("devices.fbg.serve", ["--maintenance-port", "70000"], "expected a port 0..65535"),
    ("devices.camera.serve", ["--port", "99999"], "expected a port 0..65535"),
    ("devices.em_tracker.serve", ["--rate-hz", "0"], "expected a finite number > 0"),
    ("devices.em_tracker.serve", ["--corrupt-probability", "5"], "probability in [0, 1]"),
    ("devices.can_stepper.serve", ["--load", "-1"], "expected a finite number >= 0"),
    ("devices.can_stepper.hub", ["--port", "99999"], "expected a port 0..65535"),
])
def test_hil_serve_refuses_bad_options_before_serving(
        module: str, argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    """An emulator process given a bad option stops at once with one line (exit 2): no
    OverflowError at the bind, no datagrams sent to a host that does not resolve."""
    import importlib

    main = importlib.import_module(module).main
    try:
        code = main(argv)
    except SystemExit as exc:  # argparse's usage error
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_stuck_channel_the_fiber_does_not_have_is_refused_in_a_scenario() -> None:
    """The same check as `hil serve fbg`'s, in the emulator's config: a scenario's fault on a
    channel the fiber lacks never fired, silently."""
    with pytest.raises(ScenarioError, match="stuck_channel must be -1 .* got 4"):
        load(_scenario("ch6-liver"), ["devices.fbg.stuck_channel=4"])
    load(_scenario("ch6-liver"), ["devices.fbg.stuck_channel=0"])  # its one channel


@pytest.mark.parametrize(("argv", "message"), [
    (["--turns", "nan,0.5"], "argument --turns: expected comma-separated finite numbers"),
    (["--turns", "0,0"], "--turns: each turning point must differ"),  # was controller.waypoints
    (["--turns", "0.3,0.5"], "--turns: the knob must move both ways"),  # lost the recording
    (["--turns", "1,-1"], "--turns: turning points must be within the knob's range"),
    (["--speed-rad-s", "100"], "--speed-rad-s: expected <= 0.5 rad/s"),
    (["--rate-hz", "1"], "--rate-hz: scan rate must be in [39.1, 5000] Hz, got 1.0"),
    (["--average-scans", "0"], "argument --average-scans: expected an integer >= 1"),
    (["--noise-pm", "-1"], "argument --noise-pm: expected a finite number >= 0"),
    (["--hidden", "0"], "argument --hidden: expected comma-separated integers >= 1"),
    (["--hidden", ","], "argument --hidden: expected comma-separated integers >= 1"),
    (["--seed", "-1"], "argument --seed: expected an integer >= 0"),  # was key 'seed'
])
def test_catheter_pcc_options_are_checked_before_the_excitation(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    """Bad numbers were reported as keys of the generated excitation scenario; --hidden 0 and
    a one-way excitation failed only after the whole recording."""
    from controllers.learned_pcc_calib import main

    out = tmp_path / "m.json"
    assert _exit_code(main, ["--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


def test_a_shape_calibration_that_is_not_text_is_named(tmp_path: Path) -> None:
    """A PNG given as the fbg_shape calibration was a bare 'utf-8' codec error."""
    from fusion.fbg_shape_math import ShapeCalibration

    png = tmp_path / "x.png"
    png.write_bytes(b"\x89PNG\r\n\x1a\n0000")
    with pytest.raises(ValueError, match=f"{png}: not a readable JSON calibration file"):
        ShapeCalibration.load(png)


@pytest.mark.parametrize(("argv", "message"), [
    (["--fixtures", "0"], "--fixtures needs a bent fixture besides 0"),  # was a traceback
    (["--fixtures", "0,0"], "--fixtures needs a bent fixture besides 0"),
    (["--fixtures", "nan,0"], "argument --fixtures: expected comma-separated finite numbers"),
    (["--fixtures", "0,180"], "--fixtures: fixture_schedule_deg: every angle must be within "
                              "±105.0°"),
    (["--dwell-s", "inf"], "argument --dwell-s: expected a finite number > 0"),
    (["--rate-hz", "1"], "--rate-hz: scan rate must be in [39.1, 5000] Hz, got 1.0"),
    (["--noise-pm", "nan"], "argument --noise-pm: expected a finite number >= 0"),
    (["--seed", "-1"], "argument --seed: expected an integer >= 0"),
])
def test_fbg_shape_options_are_checked_before_the_fixtures(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    """A lone straight fixture raised a ValueError traceback after the recording; bad numbers
    were reported as keys of the generated calibration scenario."""
    from fusion.fbg_shape_calib import main

    out = tmp_path / "c.json"
    assert _exit_code(main, ["--out", str(out), *argv]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["--frames", "0"], "argument --frames: expected an integer in [1, 3000]"),  # IndexError
    (["--frames", "100000000000"], "argument --frames: expected an integer in [1, 3000]"),
    (["--repeat", "0"], "argument --repeat: expected an integer >= 1"),  # AssertionError
    (["--levels", "0"], "argument --levels: expected an integer >= 1"),  # cv2.error
    (["--levels", "40"], "--levels: n_levels must be 1..17 for a 400x400 image"),  # cv2.error
    (["--features", "100000000000"], "--features: n_features must be 1..160000"),  # C int
    (["--cv-threads", "-1"], "argument --cv-threads: expected an integer >= 0"),
    (["--speed-ratio", "0"], "argument --speed-ratio: expected a finite number > 0"),  # 1/0
    (["--speed-ratio", "nan"], "argument --speed-ratio: expected a finite number > 0"),
])
def test_the_vo_bench_refuses_bad_options_before_rendering(
        capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    """Each was a traceback (after the frames were rendered and run, for --speed-ratio 0) or
    a target of 'nan ms' / '-15 ms' printed with exit 0."""
    from fusion.vo.bench import main

    assert _exit_code(main, argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_a_slam_pyramid_too_deep_for_the_image_is_named() -> None:
    """estimators.slam.n_levels = 40 loaded and was a cv2.error at the first frame."""
    with pytest.raises(ScenarioError) as info:
        load(_scenario("ch6-slam"), ["estimators.slam.n_levels=40"])
    assert info.value.key == "estimators.slam.n_levels"


@pytest.mark.parametrize(("argv", "message"), [
    (["--template-px", "0"], "template_px must be >= 8 and search_px >= 1"),  # cv2.error
    (["--search-px", "-1"], "template_px must be >= 8 and search_px >= 1"),  # timed, exit 0
    (["--template-px", "100000"], "--template-px: expected at most the 400 px frame"),
])
def test_the_motion_bench_checks_its_template_as_the_estimator_does(
        capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    from fusion.fbg_motion_bench import main

    assert _exit_code(main, argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
