"""The rerun dashboard: a saved recording read back against the trace; the drop counter."""

from __future__ import annotations

import threading
from collections import defaultdict
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pytest
import rerun as rr
from rerun.chunk import RrdReader

from hil.dashboard.blueprint import EYE_FOV_DEG, eye_axes
from hil.dashboard.draw import Canvas, Tap, load_drawings
from hil.dashboard.recorder import LogQueue, Recorder
from hil.run import run_scenario
from hil.scenario import load
from hil.scenario.assemble import assemble

SCENARIO = Path(__file__).parents[2] / "scenarios" / "ch3-cc-circle.toml"


def read_entities(path: Path, static: bool = False) -> dict[str, pa.Table]:
    """Every entity of a .rrd as one table (its chunks concatenated, sorted by step): its
    temporal rows, or with ``static`` its static rows (a series' legend name, the path)."""
    batches: dict[str, list[pa.RecordBatch]] = defaultdict(list)
    for chunk in RrdReader(str(path)).stream().collect().stream().to_chunks():
        batch = chunk.to_record_batch()
        batches[batch.schema.metadata[b"rerun:entity_path"].decode()].append(batch)
    out = {}
    for entity, parts in batches.items():
        table = pa.Table.from_batches(parts, schema=parts[0].schema) if len(
            {p.schema for p in parts}) == 1 else pa.concat_tables(
                [pa.Table.from_batches([p]) for p in parts], promote_options="permissive")
        if "step" in table.column_names:
            valid = pc.is_valid(table["step"])
            table = table.filter(pc.invert(valid) if static else valid).sort_by("step")
        elif not static:  # no time column: all static
            continue
        if table.num_rows:
            out[entity] = table
    return out


def record(scenario: Path, overrides: list[str], rrd: Path) -> tuple[Any, Recorder]:
    sc = replace(load(str(scenario), overrides), variants={})
    rec = Recorder([rr.FileSink(str(rrd))], realtime=False)
    result = run_scenario(sc, assembly=rec.attach(assemble(sc), sc))
    assert rec.close() == 0
    return result, rec


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict, dict]:
    plain = run_scenario(replace(load(str(SCENARIO), ["duration_s=4"]), variants={}))
    rrd = tmp_path_factory.mktemp("rrd") / "run.rrd"
    result, rec = record(SCENARIO, ["duration_s=4"], rrd)
    RECORDERS[rrd] = rec
    return rrd, plain.table, result.table


RECORDERS: dict[Path, Recorder] = {}


def test_recording_changes_nothing_in_the_run(recorded: tuple[Path, dict, dict]) -> None:
    _, plain, with_rrd = recorded
    assert list(plain) == list(with_rrd)
    for column in plain:
        np.testing.assert_array_equal(plain[column], with_rrd[column], err_msg=column)


def test_entities_and_row_counts(recorded: tuple[Path, dict, dict]) -> None:
    rrd, table, _ = recorded
    steps = len(table["t_s"])
    assert steps == 81  # 4 s at the 20 Hz control rate, t = 0 included
    entities = read_entities(rrd)
    per_step = ["metrics/tracking_error_mm", "metrics/path_deviation_mm",
                *(f"metrics/actuator/{i}/{kind}" for i in range(3)
                  for kind in ("command", "position"))]
    for entity in per_step:  # the time series: every step
        assert entities[f"/{entity}"].num_rows == steps, entity
        assert entities[f"/{entity}"]["step"].to_pylist() == list(range(steps)), entity
    for entity in ["world/robot/tip", "world/robot/backbone", "world/targets"]:
        # the 3-D scene at the default --scene-hz 10: every other 20 Hz step
        assert entities[f"/{entity}"]["step"].to_pylist() == list(range(0, steps, 2)), entity
    statics = read_entities(rrd, static=True)
    assert statics["/world/reference/path"].num_rows == 1  # static, logged once
    path = np.asarray(statics["/world/reference/path"]["LineStrips3D:strips"][0].as_py()[0])
    assert path.shape == (401, 3)  # the 400-point circle, closed
    sim = np.asarray(entities["/world/robot/tip"]["sim_time"].cast(pa.int64()).to_pylist())
    np.testing.assert_array_equal(sim, np.round(table["t_s"][::2] * 1e9).astype(np.int64))


def test_tip_pose_equals_the_trace_ground_truth(recorded: tuple[Path, dict, dict]) -> None:
    rrd, table, _ = recorded
    tip = read_entities(rrd)["/world/robot/tip"]
    translation = np.array([row[0] for row in tip["Transform3D:translation"].to_pylist()])
    rotation = np.array([row[0] for row in tip["Transform3D:mat3x3"].to_pylist()])
    rows = np.asarray(tip["step"].to_pylist())  # the trace row of each drawn tip
    gt_pos = np.column_stack([table[f"gt.tip_position_mm[{i}]"] for i in range(3)])[rows]
    gt_rot = np.column_stack([table[f"gt.tip_rotation[{i}]"] for i in range(9)])[rows]
    # rerun stores Vec3D / Mat3x3 as float32 (Mat3x3 column-major): equal to the last bit there
    np.testing.assert_array_equal(translation, gt_pos.astype(np.float32))
    col_major = gt_rot.reshape(-1, 3, 3).transpose(0, 2, 1).reshape(-1, 9)
    np.testing.assert_array_equal(rotation, col_major.astype(np.float32))
    assert np.ptp(gt_pos[:, 0]) > 1.0  # the tip moved: the comparison is not of constants


def test_the_3d_eye_frames_the_reference_path_and_the_robot(
        recorded: tuple[Path, dict, dict]) -> None:
    rrd, table, _ = recorded
    eye = RECORDERS[rrd].eye
    assert eye is not None
    path = np.asarray(read_entities(rrd, static=True)["/world/reference/path"][
        "LineStrips3D:strips"][0].as_py()[0])
    scene = np.vstack([path, [[0.0, 0.0, 0.0]],  # the base and the true tip at every step
                       np.column_stack([table[f"gt.tip_position_mm[{i}]"] for i in range(3)])])
    back, right, up = eye_axes(np.subtract(eye.position_mm, eye.look_target_mm))
    rays = scene - np.asarray(eye.position_mm)
    depth = -rays @ back
    assert np.all(depth > 0)  # in front of the eye, not behind
    half_view = np.tan(np.radians(EYE_FOV_DEG / 2))
    for axis in (right, up):  # inside the view, up-down and left-right (view >= as wide)
        assert np.max(np.abs(rays @ axis) / depth) < half_view
    # and not lost in it: the scene fills most of the view's height or width
    assert max(np.ptp(rays @ a / depth) for a in (right, up)) > 1.2 * half_view


def test_series_have_readable_legend_names(recorded: tuple[Path, dict, dict]) -> None:
    statics = read_entities(recorded[0], static=True)
    names = {e: t["SeriesLines:names"][0].as_py()[0] for e, t in statics.items()
             if "SeriesLines:names" in t.column_names}
    assert names["/metrics/tracking_error_mm"] == "tracking error (mm)"
    assert names["/metrics/path_deviation_mm"] == "path deviation (mm)"
    assert names["/metrics/actuator/0/command"] == "actuator 0 command"


def test_slam_features_and_em_sensor_on_a_camera_run(tmp_path: Path) -> None:
    rrd = tmp_path / "slam.rrd"
    result, _ = record(SCENARIO.parent / "ch6-slam.toml", ["duration_s=2"], rrd)
    entities = read_entities(rrd)
    features = entities["/camera/features/slam"]
    inliers = entities["/metrics/slam/slam/inliers"]
    count_at = dict(zip(inliers["sim_time"].cast(pa.int64()).to_pylist(),
                        [v[0] for v in inliers["Scalars:scalars"].to_pylist()], strict=True))
    drawn = [(t, np.asarray(p)) for t, p in zip(features["sim_time"].cast(pa.int64()).to_pylist(),
                                                 features["Points2D:positions"].to_pylist(),
                                                 strict=True) if p]
    assert len(drawn) >= 3  # tracking from ~0.8 s, drawn at the 5 Hz video rate
    for t, uv in drawn:  # the inliers of that frame, on the 400 x 400 image
        assert len(uv) == count_at[t] and np.all((uv >= 0) & (uv < 400))
    # the EM sensor is drawn in the robot base frame: 5 mm behind the true tip (plus noise),
    # not in the field generator's frame (300 mm away)
    em = entities["/world/em/sensor_0"]
    em_pos = np.array([r[0] for r in em["Transform3D:translation"].to_pylist()])
    gt = np.column_stack([result.table[f"gt.tip_position_mm[{i}]"] for i in range(3)])
    gap = np.linalg.norm(em_pos - gt[np.asarray(em["step"].to_pylist())], axis=1)
    assert len(em_pos) >= 15 and np.median(gap) < 8.0, np.median(gap)  # 40 Hz drawn at 10


def test_template_box_and_motion_arrow(tmp_path: Path) -> None:
    from fusion.rerun_draw import draw_motion
    from fusion.template_motion import Motion2dEstimate

    rrd = tmp_path / "box.rrd"
    stream = rr.RecordingStream("test-box", send_properties=False)
    stream.set_sinks(rr.FileSink(str(rrd)))
    canvas = Canvas(stream)
    canvas.state["camera_shape"] = (400, 400)
    tap = Tap("est.template.motion", "template", "motion")
    eye2 = np.eye(2)
    for step, box in enumerate([(10.0, 20.0, 100.0, 100.0), None]):
        canvas.set_time(step, 0.1 * step, None)
        draw_motion(canvas, tap, Motion2dEstimate(
            t_sample_s=0.1 * step, t_previous_s=0.0, dz_px=np.array([2.0, -1.0]), beta=0.99,
            z_px=np.zeros(2), cov_px2=eye2, box_px=None if box is None else np.array(box)))
    stream.flush()
    stream.disconnect()
    t = read_entities(rrd)["/camera/template/template"]
    assert t["Boxes2D:centers"][0].as_py() == [[60.0, 70.0]]  # box top-left + half its size
    assert t["Boxes2D:half_sizes"][0].as_py() == [[50.0, 50.0]]
    assert t["Arrows2D:origins"].to_pylist() == [[[60.0, 70.0]], [[200.0, 200.0]]]
    assert t["Arrows2D:vectors"][1].as_py() == [[10.0, -5.0]]  # dz x 5


def test_drop_counter_when_the_queue_is_full() -> None:
    handled: list[int] = []
    q = LogQueue(handled.append, maxsize=2, drop_when_full=True)
    for i in range(5):  # the worker is not started yet: the queue fills after two
        q.put(i)
    assert q.dropped == 3
    q.start()
    q.close()
    assert handled == [0, 1] and q.handled == 2


def test_waiting_queue_loses_nothing() -> None:
    gate = threading.Event()
    handled: list[int] = []
    q = LogQueue(lambda i: (gate.wait(5), handled.append(i)), maxsize=2, drop_when_full=False)
    q.start()
    threading.Timer(0.05, gate.set).start()
    for i in range(50):
        q.put(i)
    q.close()
    assert handled == list(range(50)) and q.dropped == 0


def test_drawings_registered_by_the_families() -> None:
    from devices.camera.messages import CameraFrame
    from devices.em_tracker.messages import EmSensorPose
    from devices.fbg.messages import FbgPeaks

    drawings = load_drawings()
    for msg_type in (CameraFrame, EmSensorPose, FbgPeaks):
        assert drawings.drawer(msg_type) is not None, msg_type
    assert drawings.is_video(CameraFrame) and "ep_catheter" in drawings.statics


@pytest.mark.parametrize("argv, message", [
    (["--rrd", "{tmp}"], "is a directory"),
    (["--rrd", "{tmp}/out.txt"], "expected a .rrd file name"),
    (["--rrd", "{tmp}/x.rrd", "--video-hz", "0"], "--video-hz 0.0"),
    (["--rrd", "{tmp}/x.rrd", "--scene-hz", "-1"], "--scene-hz -1.0"),
    (["--serve", "--memory-limit", "lots"], "--memory-limit lots"),
])
def test_bad_dashboard_options_exit_2_before_the_run(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], argv: list[str], message: str) -> None:
    from hil.cli import main

    args = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert main(["run", str(SCENARIO), *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not list(tmp_path.iterdir())  # nothing written, nothing started


def test_view_refuses_a_file_that_is_not_a_recording(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from hil.cli import main

    fake = tmp_path / "fake.rrd"
    fake.write_text("x_mm,y_mm\n")
    assert main(["view", str(fake)]) == 2
    assert "not a rerun recording" in capsys.readouterr().err
