"""Run a validated graph on a clock: contexts, periodic events, message delivery, links."""

from __future__ import annotations

import zlib
from collections.abc import Callable
from typing import Any

import numpy as np

from hil.clock import Clock, SimClock, WallClock, to_ns
from hil.errors import GraphError
from hil.graph import Graph
from hil.links.base import Link, open_link, parse_link_address
from hil.links.memory import MemoryLink
from hil.messages import Message
from hil.node import Context, InputPort, OutputPort
from hil.profile import Profiler

#: Deliveries of one output: (delay ns, [(destination context, input port), ...]).
Fanout = list[tuple[int, list[tuple[Context, InputPort]]]]


def node_rng(seed: int, name: str) -> np.random.Generator:
    """A generator per node, from the run seed and the node's name (stable across runs)."""
    key = (zlib.crc32(name.encode()),)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


class Runtime:
    """Owns the contexts of one run. The same code runs under `SimClock` and `WallClock`.

    Pushed messages are delivered by events (one event per output and delay, in fan-out
    order); sampled outputs are evaluated when read, at most once per instant and source
    version. ``profiler`` (``hil bench sim``) charges every handler's time to its node.
    """

    def __init__(self, graph: Graph, clock: Clock, seed: int,
                 profiler: Profiler | None = None) -> None:
        self.graph = graph
        self.clock = clock
        self.seed = seed
        self.profiler = profiler
        self.contexts: dict[str, Context] = {
            name: Context(node, self, node_rng(seed, name)) for name, node in graph.nodes.items()
        }
        groups: dict[tuple[str, str], dict[int, list[tuple[Context, InputPort]]]] = {}
        for c in graph.connections:
            dst = self.contexts[c.dst.node]
            if c.src.sampled:
                dst._sampled[c.dst.name] = c.src
                continue
            by_delay = groups.setdefault((c.src.node, c.src.name), {})
            by_delay.setdefault(to_ns(c.delay_s), []).append((dst, c.dst))
        self._fanout: dict[tuple[str, str], Fanout] = {
            key: list(by_delay.items()) for key, by_delay in groups.items()}
        self._samples: dict[tuple[str, str], tuple[int, int, Message]] = {}
        self._evaluating: set[tuple[str, str]] = set()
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
        on_bytes = endpoint.on_bytes
        prof = self.profiler

        def receive(data: bytes) -> None:
            ctx.version += 1
            if prof is None:
                on_bytes(ctx, data)
            else:
                prof.call(ctx.node.name, "bytes", on_bytes, ctx, data)

        link.set_receiver(receive)
        self.links[end] = link

    def wrap(self, ctx: Context, kind: str,
             handler: Callable[[Context], Any]) -> Callable[[], None]:
        """A clock callback running ``handler(ctx)`` (profiled, and bumping the ctx version)."""
        prof = self.profiler
        name = ctx.node.name

        def run() -> None:
            ctx.version += 1
            if prof is None:
                handler(ctx)
            else:
                prof.call(name, kind, handler, ctx)

        return run

    # -- services for contexts -------------------------------------------------------------
    def publish(self, out: OutputPort, msg: Message) -> None:
        """Deliver ``msg`` to every input fed by ``out``, one event per connection delay."""
        now_ns = self.clock.now_ns
        for delay_ns, dests in self._fanout.get((out.node, out.name), ()):
            self.clock.call_at_ns(now_ns + delay_ns,
                                  lambda d=dests: self._deliver_all(d, msg))

    def _deliver_all(self, dests: list[tuple[Context, InputPort]], msg: Message) -> None:
        """Stamp ``msg`` with the time it really arrives (late in real time, if it is) once,
        and hand it to each destination in fan-out order."""
        prof = self.profiler
        msg = msg.arrived(self.clock.now_s)
        for ctx, port in dests:
            if prof is None:
                ctx._deliver(port, msg)
            else:
                prof.call(ctx.node.name, "message", ctx._deliver, port, msg)

    def sample(self, out: OutputPort) -> Message:
        """Evaluate a sampled output now (cached per instant and per source version)."""
        key = (out.node, out.name)
        src = self.contexts[out.node]
        now_ns = self.clock.now_ns
        hit = self._samples.get(key)
        if hit is not None and hit[0] == now_ns and hit[1] == src.version:
            return hit[2]
        if key in self._evaluating:
            raise GraphError(f"sampled output {out.path} depends on itself (a loop of sampled "
                             "outputs with no state in between)")
        calc = out.calc
        assert calc is not None
        self._evaluating.add(key)
        try:
            msg = calc(src) if self.profiler is None else \
                self.profiler.call(out.node, "sample", calc, src)
        finally:
            self._evaluating.discard(key)
        self._samples[key] = (now_ns, src.version, msg)
        return msg

    def send_bytes(self, node: str, endpoint: str, data: bytes) -> None:
        self.links[(node, endpoint)].send(data)

    def link_control(self, node: str, endpoint: str, **settings: object) -> None:
        self.links[(node, endpoint)].control(**settings)

    # -- running ---------------------------------------------------------------------------
    def run(self, duration_s: float, progress: Callable[[float], None] | None = None) -> None:
        """Start every node at t = 0, run its periodic events until ``duration_s``, finish."""
        for ctx in self.contexts.values():
            self.clock.call_at_ns(0, self.wrap(ctx, "start", ctx.node.start))
        for ctx in self.contexts.values():
            for ev in ctx.node.periodic:
                self.clock.every(ev.period_s, ev.offset_s, self.wrap(ctx, "periodic", ev.handler))
        try:
            self.clock.run(duration_s, progress)
        finally:
            for ctx in self.contexts.values():
                self.wrap(ctx, "finish", ctx.node.finish)()
            for link in self.links.values():
                link.close()


def make_clock(realtime: bool) -> Clock:
    """`WallClock` for real time, else the deterministic `SimClock`."""
    return WallClock() if realtime else SimClock()
