"""SimClock ordering and periodic exactness; memory and UDP links carry bytes."""

from __future__ import annotations

import numpy as np
import pytest

from hil.clock import SimClock, WallClock
from hil.errors import LinkError
from hil.links import MemoryLink, MemoryLinkParams, open_link, parse_link_address


def test_events_ordered_by_time_then_insertion() -> None:
    clock = SimClock()
    seen: list[str] = []
    clock.call_later(0.2, lambda: seen.append("b"))
    clock.call_later(0.1, lambda: seen.append("a1"))
    clock.call_later(0.1, lambda: seen.append("a2"))
    clock.run(1.0)
    assert seen == ["a1", "a2", "b"]


def test_periodic_does_not_drift() -> None:
    clock = SimClock()
    times: list[int] = []
    clock.every(0.001, 0.0, lambda: times.append(clock.now_ns))
    clock.run(10.0)
    assert len(times) == 10001
    assert times[-1] == 10_000_000_000
    assert all(t == i * 1_000_000 for i, t in enumerate(times))


def test_memory_link_latency_order_and_seeded_drops() -> None:
    def run(seed: int) -> tuple[list[tuple[float, bytes]], int]:
        clock = SimClock()
        params = MemoryLinkParams(latency_s=0.002, jitter_s=0.003, drop_probability=0.2)
        a, b = MemoryLink.pair(clock, params, np.random.default_rng(seed))
        got: list[tuple[float, bytes]] = []
        b.set_receiver(lambda d: got.append((clock.now_s, d)))
        for i in range(200):
            clock.call_later(i * 0.001, lambda i=i: a.send(i.to_bytes(2, "big")))
        clock.run(1.0)
        return got, a.dropped

    got, dropped = run(7)
    assert 10 < dropped < 80
    assert len(got) == 200 - dropped
    values = [int.from_bytes(d, "big") for _, d in got]
    assert values == sorted(values)  # ordered despite jitter
    assert run(7) == (got, dropped)  # deterministic for a seed


def test_udp_link_loopback_roundtrip() -> None:
    clock = WallClock()
    server = open_link(parse_link_address("udp://127.0.0.1:0"), clock.post_threadsafe)
    port = server.local_address[1]  # type: ignore[attr-defined]
    client = open_link(parse_link_address(f"udp://127.0.0.1:0?remote=127.0.0.1:{port}"),
                       clock.post_threadsafe)
    received: list[bytes] = []
    echoed: list[bytes] = []
    server.set_receiver(lambda d: (received.append(d), server.send(d[::-1])))
    client.set_receiver(echoed.append)
    clock.call_later(0.01, lambda: [client.send(bytes([i, 1, 2])) for i in range(20)])

    def check() -> None:
        if len(echoed) >= 20:
            clock.stop()
        else:
            clock.call_later(0.01, check)

    clock.call_later(0.02, check)
    clock.run(30.0)  # bounded: stops early once all 20 echoes are back
    server.close()
    client.close()
    assert len(received) == 20
    assert sorted(echoed) == sorted(bytes([2, 1, i]) for i in range(20))


def test_bad_addresses_are_clear() -> None:
    with pytest.raises(LinkError, match="expected 'memory' or scheme"):
        parse_link_address("127.0.0.1:30002")
    with pytest.raises(LinkError, match="bad port"):
        parse_link_address("udp://127.0.0.1:99999")
    with pytest.raises(LinkError, match="cannot bind"):
        open_link(parse_link_address("udp://127.0.0.2.5:1"), lambda fn: None)


def test_wall_clock_runs_timers_while_io_callbacks_keep_coming() -> None:
    """A link that always has another callback queued must not starve periodic updates."""
    from hil.clock import WallClock

    clock = WallClock()
    ticks: list[float] = []
    handled = [0]

    def busy() -> None:  # an I/O callback that is always followed by another
        handled[0] += 1
        clock.post_threadsafe(busy)

    clock.post_threadsafe(busy)
    clock.every(0.01, 0.0, lambda: ticks.append(clock.now_s))
    clock.run(0.5)
    assert handled[0] > 100
    # 51 ticks are due in 0.5 s; a busy machine may run some late, never none
    assert len(ticks) >= 10 and ticks == sorted(ticks)
