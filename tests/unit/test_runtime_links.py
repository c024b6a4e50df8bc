"""Nodes exchanging bytes through the runtime: memory link in simulated time, UDP in real time."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from hil.clock import SimClock, WallClock
from hil.errors import GraphError
from hil.graph import GraphBuilder
from hil.links import MemoryLinkParams
from hil.messages import TipPose
from hil.node import Context, Node
from hil.runtime import Runtime


class Emitter(Node):
    """Far side: encodes a noisy counter as 12 bytes every 10 ms."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_link("wire", lambda ctx, data: None)
        self.declare_periodic(0.01, self._tick)

    def initial_state(self, rng: np.random.Generator) -> dict[str, int]:
        return {"n": 0}

    def _tick(self, ctx: Context) -> None:
        ctx.state["n"] += 1
        ctx.send("wire", struct.pack(">Id", ctx.state["n"], ctx.rng.normal()))


class Decoder(Node):
    """Near side: decodes the bytes into TipPose messages."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_link("wire", self._on_bytes)
        self.declare_output("pose", TipPose)

    def initial_state(self, rng: np.random.Generator) -> list[tuple[float, int, float]]:
        return []

    def _on_bytes(self, ctx: Context, data: bytes) -> None:
        n, x = struct.unpack(">Id", data)
        ctx.state.append((ctx.time_s, n, x))
        ctx.emit("pose", TipPose(t_sample_s=ctx.time_s, position_mm=np.array([x, 0.0, 0.0])))


def _graph(link: str | None) -> GraphBuilder:
    b = GraphBuilder()
    b.add(Decoder("driver"))
    if link is None:
        b.add(Emitter("emulator"))
        b.memory_link("emulator.wire", "driver.wire", MemoryLinkParams(latency_s=0.003))
    else:
        b.external_link("driver.wire", link)
    return b


def test_memory_link_runs_deterministically_with_latency() -> None:
    def run(seed: int) -> list[tuple[float, int, float]]:
        rt = Runtime(_graph(None).build(), SimClock(), seed)
        rt.run(1.0)
        return rt.contexts["driver"].state

    a, b, c = run(5), run(5), run(6)
    assert a == b and a != c
    assert len(a) == 100 and [n for _, n, _ in a] == list(range(1, 101))
    assert a[0][0] == pytest.approx(0.003)  # first tick at t = 0, plus 3 ms latency


def test_unbound_endpoint_and_real_link_in_sim_time_are_errors() -> None:
    b = GraphBuilder()
    b.add(Decoder("driver"))
    with pytest.raises(GraphError, match="driver.wire is not bound"):
        b.build()
    with pytest.raises(GraphError, match="run in real time"):
        Runtime(_graph("udp://127.0.0.1:0").build(), SimClock(), 0)


def test_udp_external_link_under_wall_clock() -> None:
    import socket

    clock = WallClock()
    rt = Runtime(_graph("udp://127.0.0.1:0").build(), clock, 0)
    port = rt.links[("driver", "wire")].local_address[1]  # type: ignore[attr-defined]
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    clock.call_later(0.05, lambda: [sender.sendto(struct.pack(">Id", i, 0.5), ("127.0.0.1", port))
                                    for i in range(1, 11)])

    def check() -> None:  # stop once all 10 are in: bounded, not a fixed wait
        if len(rt.contexts["driver"].state) >= 10:
            clock.stop()
        else:
            clock.call_later(0.01, check)

    clock.call_later(0.06, check)
    limit_s = 30.0
    rt.run(limit_s)
    sender.close()
    got = rt.contexts["driver"].state
    assert [n for _, n, _ in got] == list(range(1, 11))
    assert all(0.04 < t < limit_s for t, _, _ in got)  # after they were sent (at 0.05 s)
