"""A plant following a sampled `ActuatorTrack` steps exactly as one fed a message per tick."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.physics.nodes import PlantNode
from devices.physics.tendon_planar import TendonPlanarParams, TendonPlanarRobot
from hil.clock import SimClock
from hil.errors import GraphError
from hil.graph import GraphBuilder
from hil.messages import ActuatorState, ActuatorTrack, PlantState, frozen_array
from hil.node import Context, Node
from hil.runtime import Runtime

TICK_NS = 1_000_000


def row(k: int) -> list[float]:
    """Actuator positions at motion tick k: moving for 0.3 s, still, then a step."""
    s = min(k, 300) * 1e-3
    return [0.02 * math.sin(8 * s), 0.5 * s, 3.0 + (2.0 if k >= 450 else 0.0)]


class PushedTicks(Node):
    """A message at every tick whose row differs from the last (as the ticked drives)."""

    def __init__(self) -> None:
        super().__init__("drives")
        self.declare_output("actuator_position", ActuatorState)
        self.declare_periodic(TICK_NS / 1e9, self._tick)

    def initial_state(self, rng: np.random.Generator) -> list[list[float]]:
        return []

    def _tick(self, ctx: Context) -> None:
        r = row(round(ctx.time_ns / TICK_NS))
        if ctx.state != [r]:
            ctx.state[:] = [r]
            ctx.emit("actuator_position", ActuatorState(
                t_sample_s=ctx.time_s, position=frozen_array(r), velocity=frozen_array([0] * 3)))


class SampledTrack(Node):
    """The same rows as a sampled track: since the previous read, and the row in force then."""

    def __init__(self) -> None:
        super().__init__("drives")
        self.declare_output("actuator_track", ActuatorTrack, calc=self._track)

    def initial_state(self, rng: np.random.Generator) -> dict[str, int]:
        return {"from": 0}

    def _track(self, ctx: Context) -> ActuatorTrack:
        last = ctx.time_ns // TICK_NS
        ticks = [k for k in range(ctx.state["from"], last + 1)
                 if k == ctx.state["from"] or row(k) != row(k - 1)]
        ctx.state["from"] = ticks[-1]
        return ActuatorTrack(t_sample_s=ctx.time_s, tick_ns=TICK_NS,
                             ticks=np.array(ticks, dtype=np.int64),
                             position=np.array([row(k) for k in ticks]))


class Reader(Node):
    """Samples the plant every ``period_s`` and keeps what it saw."""

    def __init__(self, period_s: float) -> None:
        super().__init__("reader")
        self.declare_input("state", PlantState)
        self.declare_periodic(period_s, lambda ctx: ctx.state.append(ctx.latest("state")))

    def initial_state(self, rng: np.random.Generator) -> list[PlantState]:
        return []


def run(source: Node, rate_hz: float, read_s: float) -> list[PlantState]:
    b = GraphBuilder()
    b.add(source)
    model = TendonPlanarRobot(TendonPlanarParams())
    b.add(PlantNode("plant", model, rate_hz))
    b.add(Reader(read_s))
    port = "actuator_track" if isinstance(source, SampledTrack) else "actuator_position"
    b.connect(f"drives.{port}", f"plant.{port}")
    b.connect("plant.state", "reader.state")
    rt = Runtime(b.build(), SimClock(), 1)
    rt.run(0.6)
    return rt.contexts["reader"].state


@pytest.mark.parametrize("rate_hz", [1000.0, 2000.0, 400.0, 700.0])
@pytest.mark.parametrize("read_s", [0.007, 0.05])
def test_track_steps_as_messages(rate_hz: float, read_s: float) -> None:
    """Physics step j holds the row of the last tick before j / rate, for physics steps finer
    than, equal to and coarser than the tick, read often or rarely: the same floats."""
    pushed, track = run(PushedTicks(), rate_hz, read_s), run(SampledTrack(), rate_hz, read_s)
    assert len(track) == len(pushed) > 10
    for a, b in zip(pushed, track, strict=True):
        assert a.t_sample_s == b.t_sample_s
        np.testing.assert_array_equal(a.actuator_position, b.actuator_position)
        np.testing.assert_array_equal(a.tip_position_mm, b.tip_position_mm)
    assert not np.array_equal(track[0].tip_position_mm, track[-1].tip_position_mm)


class LateTrack(SampledTrack):
    """A track that lost its early rows (a second reader drained them)."""

    def _track(self, ctx: Context) -> ActuatorTrack:
        k = ctx.time_ns // TICK_NS
        return ActuatorTrack(t_sample_s=ctx.time_s, tick_ns=TICK_NS,
                             ticks=np.array([k], dtype=np.int64), position=np.array([row(k)]))


def test_a_track_missing_needed_ticks_is_a_clear_error() -> None:
    with pytest.raises(GraphError, match="actuator_track starts at tick"):
        run(LateTrack(), 1000.0, 0.05)
