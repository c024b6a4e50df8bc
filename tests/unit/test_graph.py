"""Graph validation: types, required inputs, zero-delay cycles; runtime delivery order."""

from __future__ import annotations

import numpy as np
import pytest

from hil.clock import SimClock
from hil.errors import GraphError
from hil.graph import GraphBuilder
from hil.messages import ActuatorCommand, PoseEstimate, TipPose
from hil.node import Context, Node
from hil.runtime import Runtime


class Source(Node):
    """Emits a TipPose every 0.1 s."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_output("pose", TipPose)
        self.declare_periodic(0.1, self._tick)

    def _tick(self, ctx: Context) -> None:
        ctx.emit("pose", TipPose(t_sample_s=ctx.time_s, position_mm=np.full(3, ctx.time_s)))


class Sink(Node):
    """Records (time, arrival, value) of every pose it gets."""

    def __init__(self, name: str, msg_type: type = TipPose) -> None:
        super().__init__(name)
        self.declare_input("pose", msg_type, on_message=self._on)

    def initial_state(self, rng: np.random.Generator) -> list[tuple[float, float, float]]:
        return []

    def _on(self, ctx: Context, msg: TipPose) -> None:  # type: ignore[override]
        ctx.state.append((ctx.time_s, msg.t_arrival_s, float(msg.position_mm[0])))


class Relay(Node):
    """TipPose in -> TipPose out."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("pose", TipPose, on_message=lambda c, m: c.emit("out", m))
        self.declare_output("out", TipPose)


def test_type_mismatch_names_both_ports() -> None:
    b = GraphBuilder()
    b.add(Source("src"))
    b.add(Sink("sink", ActuatorCommand))
    b.connect("src.pose", "sink.pose")
    with pytest.raises(GraphError) as err:
        b.build()
    assert "src.pose (TipPose)" in str(err.value)
    assert "sink.pose (ActuatorCommand)" in str(err.value)


def test_unconnected_required_input() -> None:
    b = GraphBuilder()
    b.add(Sink("sink"))
    with pytest.raises(GraphError, match=r"required input sink\.pose \(TipPose\)"):
        b.build()


def test_unknown_port_lists_the_real_ones() -> None:
    b = GraphBuilder()
    b.add(Source("src"))
    with pytest.raises(GraphError, match="outputs: pose"):
        b.connect("src.posee", "x.y")


def test_zero_delay_cycle_rejected_and_delayed_cycle_accepted() -> None:
    for delay, ok in ((0.0, False), (0.01, True)):
        b = GraphBuilder()
        b.add(Relay("a"))
        b.add(Relay("b"))
        b.connect("a.out", "b.pose")
        b.connect("b.out", "a.pose", delay_s=delay)
        if ok:
            b.build()
        else:
            with pytest.raises(GraphError, match="cycle without delay"):
                b.build()


def test_input_fed_twice() -> None:
    b = GraphBuilder()
    b.add(Source("s1"))
    b.add(Source("s2"))
    b.add(Sink("sink"))
    b.connect("s1.pose", "sink.pose")
    b.connect("s2.pose", "sink.pose")
    with pytest.raises(GraphError, match="fed twice"):
        b.build()


def test_delivery_with_delay_stamps_arrival() -> None:
    b = GraphBuilder()
    b.add(Source("src"))
    b.add(Sink("sink"))
    b.connect("src.pose", "sink.pose", delay_s=0.025)
    rt = Runtime(b.build(), SimClock(), seed=0)
    rt.run(0.5)
    got = rt.contexts["sink"].state
    assert len(got) == 5  # samples at 0.0..0.4 arrive by 0.425; 0.5 arrives after the end
    for t, arrival, value in got:
        assert arrival == pytest.approx(t)
        assert t == pytest.approx(value + 0.025)


def test_subtype_feeds_base_type_but_not_the_reverse() -> None:
    class EstimateSource(Node):
        def __init__(self, name: str) -> None:
            super().__init__(name)
            self.declare_output("pose", PoseEstimate)

    ok = GraphBuilder()
    ok.add(EstimateSource("est"))
    ok.add(Sink("sink", TipPose))
    ok.connect("est.pose", "sink.pose")
    ok.build()  # a PoseEstimate is a TipPose
    bad = GraphBuilder()
    bad.add(Source("src"))
    bad.add(Sink("sink", PoseEstimate))
    bad.connect("src.pose", "sink.pose")
    with pytest.raises(GraphError, match=r"src\.pose \(TipPose\) cannot feed sink\.pose "
                                         r"\(PoseEstimate\)"):
        bad.build()


def test_loop_through_a_non_feedthrough_input_is_legal() -> None:
    class Driver(Node):
        """Outputs come from its link only: its command input does not feed through."""

        def __init__(self, name: str) -> None:
            super().__init__(name)
            self.declare_input("cmd", TipPose, feedthrough=False)
            self.declare_output("state", TipPose)

    b = GraphBuilder()
    b.add(Relay("ctrl"))
    b.add(Driver("drv"))
    b.connect("ctrl.out", "drv.cmd")
    b.connect("drv.state", "ctrl.pose")
    b.build()
