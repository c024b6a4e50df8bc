"""Sampled outputs (Drake calc ports) and the lazy plant: evaluated when read, cached per
instant, checked at build time, and the same physics as stepping every period."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from hil.clock import SimClock
from hil.errors import GraphError
from hil.graph import GraphBuilder
from hil.messages import Message, Target
from hil.node import Context, Node
from hil.run import run_scenario
from hil.runtime import Runtime
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]


class Counter(Node):
    """A sampled output that counts its evaluations; the value is the time read."""

    def __init__(self, name: str = "src") -> None:
        super().__init__(name)
        self.declare_output("value", Target, calc=self._calc)
        self.evaluations = 0

    def _calc(self, ctx: Context) -> Target:
        self.evaluations += 1
        return Target(t_sample_s=ctx.time_s, position_mm=np.full(3, ctx.time_s), index=0, cycle=0)


class Reader(Node):
    """Reads its input twice per tick at 10 Hz."""

    def __init__(self, name: str = "reader", react: bool = False) -> None:
        super().__init__(name)
        self.declare_input("value", Target,
                           on_message=(lambda c, m: None) if react else None)
        self.declare_periodic(0.1, self._tick)

    def initial_state(self, rng: np.random.Generator) -> list[Message]:
        return []

    def _tick(self, ctx: Context) -> None:
        a, b = ctx.latest("value"), ctx.latest("value")
        assert a is b  # cached within the instant
        ctx.state.append(a)


def test_sampled_output_is_evaluated_when_read_once_per_instant() -> None:
    b = GraphBuilder()
    src = b.add(Counter())
    b.add(Reader())
    b.connect("src.value", "reader.value")
    rt = Runtime(b.build(), SimClock(), 0)
    rt.run(1.0)
    seen = rt.contexts["reader"].state
    assert [round(m.t_sample_s, 9) for m in seen] == [round(0.1 * k, 9) for k in range(11)]
    assert src.evaluations == 11  # type: ignore[attr-defined]


def test_sampled_output_cannot_be_reacted_to_or_delayed_or_emitted() -> None:
    b = GraphBuilder()
    b.add(Counter())
    b.add(Reader(react=True))
    b.connect("src.value", "reader.value")
    with pytest.raises(GraphError, match="reacts to each message.*sampled"):
        b.build()
    b = GraphBuilder()
    b.add(Counter())
    b.add(Reader())
    b.connect("src.value", "reader.value", delay_s=0.01)
    with pytest.raises(GraphError, match="cannot have a delay_s"):
        b.build()


class Loop(Node):
    """A sampled output that reads itself through its own input: a loop with no state."""

    def __init__(self) -> None:
        super().__init__("loop")
        self.declare_input("x", Target, required=False)
        self.declare_output("y", Target, calc=lambda ctx: ctx.latest("x"))  # type: ignore[arg-type, return-value]
        self.declare_periodic(0.1, lambda ctx: ctx.latest("x"))


def test_a_loop_of_sampled_reads_is_a_clear_error() -> None:
    b = GraphBuilder()
    b.add(Loop())
    b.connect("loop.y", "loop.x")
    rt = Runtime(b.build(), SimClock(), 0)
    with pytest.raises(GraphError, match="depends on itself"):
        rt.run(0.2)


@pytest.mark.parametrize(("scenario", "variant", "overrides"), [
    ("ch3-cc-circle", "realistic_plant", ["duration_s=15"]),
    ("ch3-cc-circle-drives", "", ["duration_s=15"]),
    ("ch3-cc-square", "", ["duration_s=10"]),
])
def test_lazy_plant_gives_the_metrics_of_stepping_every_period(
        scenario: str, variant: str, overrides: list[str]) -> None:
    sc = load(str(ROOT / "scenarios" / f"{scenario}.toml"), overrides)
    sc = sc.variants[variant] if variant else sc
    lazy = run_scenario(sc)
    eager = run_scenario(replace(sc, plant_stepping="eager"))
    assert lazy.metrics.keys() == eager.metrics.keys()
    for k, v in eager.metrics.items():
        assert lazy.metrics[k] == pytest.approx(v, rel=1e-5, abs=1e-9), k
    gt = [c for c in lazy.table if c.startswith("gt.tip_position_mm")]
    for c in gt:  # the same true trajectory, step by step
        np.testing.assert_allclose(lazy.table[c], eager.table[c], atol=1e-5)


def test_recording_keeps_fields_whose_shape_changes() -> None:
    """A traced array whose size changes between rows, or a row without a message, loses
    nothing: every element gets its column, NaN where a row has none."""
    from hil.messages import ActuatorState
    from hil.trace import Recording

    rec = Recording(["dev"])
    rec.append(0.0, [None])
    rec.append(0.1, [ActuatorState(t_sample_s=0.1, position=np.array([1.0, 2.0]),
                                   velocity=np.zeros(2))])
    rec.append(0.2, [ActuatorState(t_sample_s=0.2, position=np.array([3.0, 4.0, 5.0]),
                                   velocity=np.zeros(3))])
    t = rec.table()
    np.testing.assert_array_equal(t["dev.position[0]"], [np.nan, 1.0, 3.0])
    np.testing.assert_array_equal(t["dev.position[2]"], [np.nan, np.nan, 5.0])
    np.testing.assert_array_equal(t["dev.t_sample_s"], [np.nan, 0.1, 0.2])


def test_recording_does_not_keep_excluded_fields_alive() -> None:
    """A camera frame's image is not traced, so the trace must not hold every frame."""
    import gc
    import weakref

    from devices.camera.messages import CameraFrame
    from hil.trace import Recording

    rec = Recording(["dev"])
    frame = CameraFrame(t_sample_s=0.05, image=np.zeros((48, 64, 3), np.uint8), frame_counter=7)
    image = weakref.ref(frame.image)
    rec.append(0.05, [frame])
    del frame
    gc.collect()
    assert image() is None
    t = rec.table()
    assert t["dev.frame_counter"][0] == 7 and t["dev.t_sample_s"][0] == 0.05
