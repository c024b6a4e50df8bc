"""The Aurora device in simulated time: bytes through the codec, deterministic, faults visible."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from devices.em_tracker.device import NdiAurora, NdiAuroraParams
from devices.em_tracker.messages import EmSensorPose
from hil.clock import SimClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.messages import PlantState
from hil.node import Context, Node
from hil.runtime import Runtime


def tip(t: float) -> np.ndarray:
    return np.array([20 * np.cos(t), 20 * np.sin(t), 60.0])


class CirclePlant(Node):
    """A stand-in plant: the tip circles at 20 mm radius, 200 Hz."""

    def __init__(self) -> None:
        super().__init__("plant")
        self.declare_output("state", PlantState)
        self.declare_periodic(0.005, self._step)

    def _step(self, ctx: Context) -> None:
        t = ctx.time_s
        ctx.emit("state", PlantState(t_sample_s=t, actuator_position=np.zeros(3),
                                     tip_position_mm=tip(t), tip_rotation=np.eye(3),
                                     backbone_mm=np.zeros((2, 3))))


class Sink(Node):
    def __init__(self, n: int) -> None:
        super().__init__("sink")
        for k in range(n):
            self.declare_input(f"in{k}", EmSensorPose,
                               on_message=lambda c, m, k=k: c.state.append((k, m)))

    def initial_state(self, rng: np.random.Generator) -> list[tuple[int, EmSensorPose]]:
        return []


def run(seed: int, disturbances: dict[str, list[Any]] | None = None, duration_s: float = 3.0,
        **kw: Any) -> tuple[list[tuple[int, EmSensorPose]], dict[str, int]]:
    b = GraphBuilder()
    b.add(CirclePlant())
    params = NdiAuroraParams(**kw)
    ctx = AssemblyContext(b, "plant.state", (), seed, disturbances or {}, ".")
    outs = NdiAurora.add("em", params, ctx)
    b.add(Sink(params.n_sensors))
    for k in range(params.n_sensors):
        b.connect(outs[f"sensor{k}"], f"sink.in{k}")
    rt = Runtime(b.build(), SimClock(), seed)
    rt.run(duration_s)
    return rt.contexts["sink"].state, rt.contexts["em"].state.session.stats.as_dict()


def test_poses_match_the_plant_within_noise() -> None:
    got, stats = run(1)
    assert len(got) > 100 and stats["lost_frames"] == 0
    errs = [np.linalg.norm(m.position_mm - (tip(m.frame_number / 40.0) + [0, 0, -5]))
            for _, m in got]
    assert np.sqrt(np.mean(np.square(errs))) < 1.0  # 0.7 mm RMS + path motion within a frame
    assert all(not m.missing for _, m in got)


def test_same_seed_same_bytes_other_seed_differs() -> None:
    kw = {"n_sensors": 2, "corrupt_every_n": 9, "corrupt_command_probability": 0.05}
    a, sa = run(7, **kw)
    b, sb = run(7, **kw)
    c, _ = run(8, **kw)
    assert sa == sb and sa["retries"] > 0
    assert [(k, m.frame_number) for k, m in a] == [(k, m.frame_number) for k, m in b]
    assert all(np.array_equal(x.position_mm, y.position_mm) for (_, x), (_, y) in zip(a, b,
                                                                                       strict=True))
    assert not all(np.array_equal(x.position_mm, y.position_mm) for (_, x), (_, y) in zip(a, c,
                                                                                           strict=False))


@pytest.mark.parametrize("option", [0x0001, 0x0801])
def test_disturbances_out_of_volume_and_unplug(option: int) -> None:
    dist = {"em_out_of_volume": [{"start_s": 1.0, "end_s": 1.5}],
            "em_unplug": [{"start_s": 2.0, "end_s": 2.5, "port": 1}]}
    got, stats = run(2, dist, n_sensors=2, reply_option=option, use_tx=option == 1)
    s0 = [m for k, m in got if k == 0 and 1.1 < m.t_sample_s < 1.45]
    s1 = [m for k, m in got if k == 1 and 2.1 < m.t_sample_s < 2.45]
    late = [m for k, m in got if k == 1 and m.t_sample_s > 2.8]
    assert s0 and all(m.missing == (option == 0x0001) for m in s0)
    assert s1 and all(m.missing for m in s1)
    assert late and not late[-1].missing  # re-initialised after the replug
    assert stats["out_of_volume_readings"] > 0 and stats["unoccupied_readings"] > 0
    assert stats["reinitialisations"] == 1
