"""In-memory byte link for simulated time: bytes ride the event queue with a latency."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.clock import Clock, to_ns
from hil.links.base import Link


@dataclass(frozen=True)
class MemoryLinkParams:
    """Latency (s), uniform jitter (s) and drop probability of an in-memory link.

    ``ordered`` keeps the delivery order even with jitter, as a serial line or CAN bus does;
    UDP may set it False to allow reordering.
    """

    latency_s: float = 1e-4
    jitter_s: float = 0.0
    drop_probability: float = 0.0
    ordered: bool = True


class MemoryLink(Link):
    """One end of an in-memory pair; ``send`` schedules delivery at the peer."""

    def __init__(self, clock: Clock, params: MemoryLinkParams, rng: np.random.Generator) -> None:
        super().__init__()
        self._clock = clock
        self._params = params
        self._rng = rng
        self._peer: MemoryLink | None = None
        self._last_delivery_ns = 0
        self.dropped = 0

    @classmethod
    def pair(cls, clock: Clock, params: MemoryLinkParams,
             rng: np.random.Generator) -> tuple[MemoryLink, MemoryLink]:
        """Two connected ends sharing one seeded generator (deterministic faults)."""
        a, b = cls(clock, params, rng), cls(clock, params, rng)
        a._peer, b._peer = b, a
        return a, b

    def send(self, data: bytes) -> None:
        if self._peer is None:
            raise RuntimeError("memory link end is not paired")
        self.bytes_sent += len(data)
        p = self._params
        if p.drop_probability > 0 and self._rng.random() < p.drop_probability:
            self.dropped += 1
            return
        delay = p.latency_s + (self._rng.uniform(0.0, p.jitter_s) if p.jitter_s > 0 else 0.0)
        t_ns = self._clock.now_ns + to_ns(delay)
        if p.ordered:
            t_ns = max(t_ns, self._last_delivery_ns)
            self._last_delivery_ns = t_ns
        peer, payload = self._peer, bytes(data)
        self._clock.call_at_ns(t_ns, lambda: peer._deliver(payload))
