"""Run a validated graph on a clock: contexts, periodic events, message delivery, links."""

from __future__ import annotations

import zlib
from collections.abc import Callable

import numpy as np

from hil.clock import Clock, SimClock, WallClock
from hil.errors import GraphError
from hil.graph import Connection, Graph
from hil.links.base import Link, open_link, parse_link_address
from hil.links.memory import MemoryLink
from hil.messages import Message
from hil.node import Context, OutputPort


def node_rng(seed: int, name: str) -> np.random.Generator:
    """A generator per node, from the run seed and the node's name (stable across runs)."""
    key = (zlib.crc32(name.encode()),)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


class Runtime:
    """Owns the contexts of one run. The same code runs under `SimClock` and `WallClock`."""

    def __init__(self, graph: Graph, clock: Clock, seed: int) -> None:
        self.graph = graph
        self.clock = clock
        self.seed = seed
        self._fanout: dict[tuple[str, str], list[Connection]] = {}
        for c in graph.connections:
            self._fanout.setdefault((c.src.node, c.src.name), []).append(c)
        self.contexts: dict[str, Context] = {
            name: Context(node, self, node_rng(seed, name)) for name, node in graph.nodes.items()
        }
        self.links: dict[tuple[str, str], Link] = {}
        self._open_links()

    def _open_links(self) -> None:
        for pair in self.graph.memory_links:
            rng = node_rng(self.seed, f"link:{'.'.join(pair.a)}:{'.'.join(pair.b)}")
            a, b = MemoryLink.pair(self.clock, pair.params, rng)
            self._attach(pair.a, a)
            self._attach(pair.b, b)
        for ext in self.graph.external_links:
            if not isinstance(self.clock, WallClock):
                raise GraphError(f"{'.'.join(ext.end)} is bound to {ext.url!r}, a real transport; "
                                 "run in real time (--realtime) or use link = \"memory\"")
            link = open_link(parse_link_address(ext.url), self.clock.post_threadsafe)
            self._attach(ext.end, link)

    def _attach(self, end: tuple[str, str], link: Link) -> None:
        ctx = self.contexts[end[0]]
        endpoint = ctx.node.links[end[1]]
        link.set_receiver(lambda data: endpoint.on_bytes(ctx, data))
        self.links[end] = link

    # -- services for contexts -------------------------------------------------------------
    def publish(self, out: OutputPort, msg: Message) -> None:
        for c in self._fanout.get((out.node, out.name), ()):
            dst_ctx = self.contexts[c.dst.node]
            port = c.dst
            self.clock.call_later(
                c.delay_s,
                lambda ctx=dst_ctx, p=port: ctx._deliver(p, msg.arrived(self.clock.now_s)),
            )

    def send_bytes(self, node: str, endpoint: str, data: bytes) -> None:
        self.links[(node, endpoint)].send(data)

    def link_control(self, node: str, endpoint: str, **settings: object) -> None:
        self.links[(node, endpoint)].control(**settings)

    # -- running ---------------------------------------------------------------------------
    def run(self, duration_s: float, progress: Callable[[float], None] | None = None) -> None:
        """Start every node at t = 0, run its periodic events until ``duration_s``, finish."""
        for ctx in self.contexts.values():
            self.clock.call_at_ns(0, lambda c=ctx: c.node.start(c))
        for ctx in self.contexts.values():
            for ev in ctx.node.periodic:
                self.clock.every(ev.period_s, ev.offset_s, lambda c=ctx, h=ev.handler: h(c))
        try:
            self.clock.run(duration_s, progress)
        finally:
            for ctx in self.contexts.values():
                ctx.node.finish(ctx)
            for link in self.links.values():
                link.close()


def make_clock(realtime: bool) -> Clock:
    """`WallClock` for real time, else the deterministic `SimClock`."""
    return WallClock() if realtime else SimClock()
