"""Tip camera in simulated time: emulator -> memory link (MJPEG bytes) -> driver.

Checks the per-frame counters and sample times, bit-reproducibility, each fault knob as the
driver sees it, and the scenario disturbances in the frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from devices.camera import codec
from devices.camera.device import TipCamera, TipCameraParams
from devices.camera.driver import CameraDriver
from devices.camera.emulator import parse_disturbances
from devices.camera.messages import CameraFrame
from devices.physics.camera_scene import orb_feature_count
from hil import kinematics as km
from hil.clock import SimClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.messages import PlantState
from hil.node import Context, Node
from hil.runtime import Runtime
from hil.scenario.loader import load as load_scenario
from hil.scenario.model import Disturbance

LENGTH_MM = 90.0


class CirclingPlant(Node):
    """Ground truth: a 15 deg constant-curvature bend whose plane turns every 4 s (100 Hz)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_output("state", PlantState)
        self.declare_periodic(0.01, self._tick)

    def _tick(self, ctx: Context) -> None:
        k, phi = math.radians(15.0) / LENGTH_MM, 2 * math.pi * ctx.time_s / 4.0
        ctx.emit("state", PlantState(
            t_sample_s=ctx.time_s, actuator_position=np.zeros(3),
            tip_position_mm=km.cc_tip_position(k, phi, LENGTH_MM),
            tip_rotation=km.cc_tip_rotation(k, phi, LENGTH_MM), backbone_mm=np.zeros((2, 3))))


class FrameSink(Node):
    """Keeps every frame."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("frames", CameraFrame, on_message=self._on)

    def initial_state(self, rng: np.random.Generator) -> list[CameraFrame]:
        return []

    def _on(self, ctx: Context, msg: Any) -> None:
        ctx.state.append(msg)


@dataclass
class Run:
    frames: list[CameraFrame]
    driver: CameraDriver
    emulator_state: Any


def run_camera(duration_s: float, seed: int = 1, disturbances: dict[str, list[Any]] | None = None,
               **params: Any) -> Run:
    b = GraphBuilder()
    b.add(CirclingPlant("plant"))
    b.add(FrameSink("sink"))
    ctx = AssemblyContext(b, "plant.state", (), seed, disturbances or {}, ".")
    out = TipCamera.add("camera", TipCameraParams(**params), ctx)
    b.connect(out["frames"], "sink.frames")
    rt = Runtime(b.build(), SimClock(), seed)
    rt.run(duration_s)
    return Run(rt.contexts["sink"].state, rt.contexts["camera"].state,
               rt.contexts["camera_emulator"].state)


def test_frames_carry_counters_and_sample_times() -> None:
    run = run_camera(0.5)
    frames, st = run.frames, run.driver.stats
    assert len(frames) == 14  # t = 1/30 .. 14/30 (no plant state yet at t = 0)
    assert [f.frame_counter for f in frames] == list(range(14))
    for k, f in enumerate(frames):
        assert f.t_sample_s == pytest.approx((k + 1) / 30, abs=1e-6)
        assert f.t_arrival_s - f.t_sample_s == pytest.approx(1e-3, abs=1e-6)  # link latency
        assert f.image.shape == (400, 400, 3) and f.image.dtype == np.uint8
    assert (st.frames, st.dropped, st.errors, st.connects, st.reconnects) == (14, 0, 0, 1, 0)
    # The robot moves: consecutive frames differ.
    assert np.abs(frames[0].image.astype(int) - frames[-1].image).mean() > 5


def test_same_seed_gives_identical_bytes() -> None:
    a, b = run_camera(0.3, seed=3), run_camera(0.3, seed=3)
    c = run_camera(0.3, seed=4)
    assert a.driver.stream_digest == b.driver.stream_digest
    assert all(np.array_equal(x.image, y.image) for x, y in zip(a.frames, b.frames, strict=True))
    assert a.driver.stream_digest != c.driver.stream_digest  # noise comes from the seed


def test_dropped_frames_are_counted_from_counter_gaps() -> None:
    run = run_camera(1.01, frame_drop_probability=0.3, width_px=160, height_px=160)
    st, emu = run.driver.stats, run.emulator_state
    assert emu.dropped > 0 and st.frames == emu.sent
    # Drops after the last received frame are invisible to any driver.
    assert st.dropped == emu.dropped - (emu.counter - 1 - st.last_counter)
    assert st.frames + st.dropped == st.last_counter + 1


def test_link_drops_show_as_counter_gaps() -> None:
    run = run_camera(1.01, drop_probability=0.25, width_px=160, height_px=160)
    st, emu = run.driver.stats, run.emulator_state
    assert emu.sent == emu.counter  # the camera sent them all; the link lost some
    assert 0 < st.dropped < emu.counter
    assert st.frames + st.dropped == st.last_counter + 1


def test_stream_cut_and_reconnect() -> None:
    run = run_camera(2.0, cut_at_s=(0.5, 1.2), cut_duration_s=0.3, width_px=160, height_px=160)
    st = run.driver.stats
    assert (st.connects, st.reconnects) == (3, 2)
    assert st.dropped == pytest.approx(2 * 0.3 * 30, abs=2)
    t = [f.t_sample_s for f in run.frames]
    gaps = [b - a for a, b in zip(t, t[1:], strict=False) if b - a > 0.1]
    assert len(gaps) == 2 and all(g == pytest.approx(0.3 + 1 / 30, abs=0.04) for g in gaps)


def test_stuck_image_is_seen_by_the_driver() -> None:
    run = run_camera(1.0, stuck_start_s=0.4, stuck_end_s=0.7, width_px=160, height_px=160)
    st = run.driver.stats
    assert st.stuck == pytest.approx(0.3 * 30, abs=1)
    assert st.dropped == 0  # counters and time still advance
    stuck = [f for f in run.frames if 0.42 < f.t_sample_s < 0.69]
    assert all(np.array_equal(stuck[0].image, f.image) for f in stuck)


def test_frame_latency_delays_arrival() -> None:
    run = run_camera(0.3, frame_latency_s=0.02, width_px=160, height_px=160)
    for f in run.frames:
        assert f.t_arrival_s - f.t_sample_s == pytest.approx(0.021, abs=1e-6)


def test_disturbances_show_in_the_frames() -> None:
    dist = {
        "darkness": [{"start_s": 0.2, "end_s": 0.4}],
        "occlusion": [{"start_s": 0.5, "end_s": 0.7, "coverage": 0.8, "moving": True}],
        "led": [SimpleNamespace(start_s=0.8, end_s=1.0, intensity=2.0)],
        "payload": [{"start_s": 0.0, "mass_g": 5.0}],  # not a camera disturbance: ignored
    }
    run = run_camera(1.0, disturbances=dist)
    ref = run_camera(1.0)  # same seed, no disturbances: identical outside the windows
    pairs = list(zip(run.frames, ref.frames, strict=True))

    def during(t0: float, t1: float) -> list[tuple[CameraFrame, CameraFrame]]:
        return [(f, g) for f, g in pairs if t0 < f.t_sample_s < t1]

    assert all(np.array_equal(f.image, g.image) for f, g in during(0.0, 0.2))
    for f, g in during(0.21, 0.4):  # darkness: mean intensity collapses
        assert f.image.mean() < 0.1 * g.image.mean()
    for f, g in during(0.51, 0.7)[:3]:  # occlusion: matchable features vanish
        assert orb_feature_count(f.image) < 0.5 * orb_feature_count(g.image)
    centres = []
    for f, g in during(0.81, 1.0):  # LED: a saturated spot that moves
        diff = f.image.astype(int).sum(axis=-1) - g.image.astype(int).sum(axis=-1)
        assert f.image.max() == 255 and diff.max() > 300
        centres.append(np.unravel_index(np.argmax(diff), diff.shape))
    assert len(set(centres)) > 2


def test_parse_disturbances_is_defensive() -> None:
    got = parse_disturbances({"lighting": [{"start_s": 1}], "occlusion": [SimpleNamespace(
        start_s=2.0, end_s=3.0, coverage=0.5)], "wind": [{"x": 1}]})
    assert [(d.kind, d.gain, d.coverage, d.end_s) for d in got] == [
        ("lighting", 0.3, 1.0, math.inf), ("occlusion", 1.0, 0.5, 3.0)]
    with pytest.raises(ValueError, match=r"occlusion\[0\]: coverage"):
        parse_disturbances({"occlusion": [{"coverage": 2.0}]})
    with pytest.raises(ValueError, match=r"darkness\[0\]"):
        parse_disturbances({"darkness": [{"start_s": "soon"}]})
    with pytest.raises(ValueError, match=r"led\[0\]: unknown parameter 'radius'; known: "):
        parse_disturbances({"led": [{"radius": 50.0}]})
    with pytest.raises(ValueError, match=r"occlusion\[0\]: moving must be true or false"):
        parse_disturbances({"occlusion": [{"moving": 1}]})


def test_a_scenario_s_disturbance_parameters_reach_the_camera() -> None:
    """The scenario loader keeps a disturbance's own keys in ``params``: the camera reads them
    there (they were once silently replaced by the defaults: every hand covered the view)."""
    sc = load_scenario("ch6-occlusion")
    by_kind: dict[str, list[Disturbance]] = {}
    for d in sc.disturbances:
        by_kind.setdefault(d.kind, []).append(d)
    got = parse_disturbances(by_kind)
    assert [(d.coverage, d.moving, d.period_s) for d in got[:2]] == [(0.5, False, 4.0),
                                                                      (0.8, True, 1.5)]
    led = parse_disturbances({"led": [Disturbance("led", 1.0, 2.0, {"intensity": 2.0,
                                                                     "radius_px": 50.0})]})
    assert (led[0].intensity, led[0].radius_px) == (2.0, 50.0)
    with pytest.raises(ValueError, match=r"occlusion\[0\]: unknown parameter 'coverge'"):
        parse_disturbances({"occlusion": [Disturbance("occlusion", 0.0, 1.0,
                                                      {"coverge": 0.5})]})


def test_driver_survives_garbage_between_parts() -> None:
    drv = CameraDriver()
    jpeg = codec.encode_jpeg(np.zeros((8, 8, 3), np.uint8))
    wire = (codec.encode_response_head() + codec.encode_part(jpeg, 0, 0.0) + b"\x00junk\r\n"
            + codec.encode_part(b"\xff\xd8broken", 1, 0.1) + codec.encode_part(jpeg, 2, 0.2))
    frames = [f for i in range(0, len(wire), 7) for f in drv.feed(wire[i:i + 7])]
    assert [f.frame_counter for f in frames] == [0, 2]
    assert drv.stats.errors == 2 and "frame 1" in drv.stats.last_error
    assert drv.stats.dropped == 1


def test_serve_rejects_a_negative_thread_count(capsys: pytest.CaptureFixture[str]) -> None:
    from devices.camera import serve

    assert serve.main(["--port", "0", "--cv-threads", "-1"]) == 2
    assert "--cv-threads must be >= 0" in capsys.readouterr().err
