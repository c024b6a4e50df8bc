"""Clocks: one scheduler owns time.

`SimClock` is a deterministic discrete-event queue. Time is kept in integer nanoseconds so that
periodic events never drift and two runs order events identically: by (time, insertion order).
`WallClock` runs the same events against real time and accepts callbacks from I/O threads.
"""

from __future__ import annotations

import heapq
import itertools
import queue
import time
from abc import ABC, abstractmethod
from collections.abc import Callable

Callback = Callable[[], None]
NS_PER_S = 1_000_000_000
#: The longest simulated run (s), ~32 years: far inside the float range of ``t_s * NS_PER_S``
#: (a 1e300 s run was an OverflowError at the first event) and of int64 nanoseconds.
MAX_DURATION_S = 1e9
#: Events allowed at one instant before the scheduler calls it a livelock.
MAX_EVENTS_PER_INSTANT = 1_000_000


def to_ns(t_s: float) -> int:
    """Seconds to integer nanoseconds (rounded)."""
    return round(t_s * NS_PER_S)


class Clock(ABC):
    """The scheduler interface shared by simulated and wall-clock time."""

    def __init__(self) -> None:
        self._queue: list[tuple[int, int, Callback]] = []
        self._seq = itertools.count()
        self._now_ns = 0
        self._stopped = False

    @property
    def now_s(self) -> float:
        return self._now_ns / NS_PER_S

    @property
    def now_ns(self) -> int:
        return self._now_ns

    def call_at_ns(self, t_ns: int, fn: Callback) -> None:
        """Schedule ``fn`` at absolute time ``t_ns`` (never in the past)."""
        heapq.heappush(self._queue, (max(t_ns, self._now_ns), next(self._seq), fn))

    def call_later(self, delay_s: float, fn: Callback) -> None:
        if delay_s < 0:
            raise ValueError(f"delay must be >= 0 s, got {delay_s}")
        self.call_at_ns(self._now_ns + to_ns(delay_s), fn)

    def every(self, period_s: float, offset_s: float, fn: Callback) -> None:
        """Run ``fn`` at offset + k * period (no accumulated rounding)."""
        period_ns, offset_ns = to_ns(period_s), to_ns(offset_s)
        if period_ns <= 0:
            raise ValueError(f"period must be > 0, got {period_s} s")

        def tick(k: int) -> None:
            fn()
            self.call_at_ns(offset_ns + (k + 1) * period_ns, lambda: tick(k + 1))

        self.call_at_ns(offset_ns, lambda: tick(0))

    def stop(self) -> None:
        """Stop after the current event."""
        self._stopped = True

    @abstractmethod
    def run(self, until_s: float, progress: Callable[[float], None] | None = None) -> None:
        """Process events up to and including ``until_s``."""

    def _pop_due(self, until_ns: int) -> Callback | None:
        if not self._queue or self._queue[0][0] > until_ns:
            return None
        t_ns, _, fn = heapq.heappop(self._queue)
        self._now_ns = t_ns
        return fn


class SimClock(Clock):
    """Deterministic discrete-event time: runs as fast as the events can be processed."""

    def run(self, until_s: float, progress: Callable[[float], None] | None = None) -> None:
        until_ns = to_ns(until_s)
        next_report = 0
        report_every = max(until_ns // 200, 1)
        same_instant, last_t = 0, -1
        while not self._stopped:
            fn = self._pop_due(until_ns)
            if fn is None:
                break
            if self._now_ns == last_t:
                same_instant += 1
                if same_instant > MAX_EVENTS_PER_INSTANT:
                    raise RuntimeError(f"livelock: over {MAX_EVENTS_PER_INSTANT} events at "
                                       f"t = {self.now_s} s; a zero-delay loop?")
            else:
                same_instant, last_t = 0, self._now_ns
            fn()
            if progress is not None and self._now_ns >= next_report:
                progress(self.now_s)
                next_report = self._now_ns + report_every
        self._now_ns = max(self._now_ns, until_ns) if not self._stopped else self._now_ns
        if progress is not None:
            progress(self.now_s)


class WallClock(Clock):
    """Real time: events fire when the wall clock reaches them; I/O threads post callbacks.

    Minimal by design (the real-time issue hardens it): lateness is measured, never hidden.
    """

    def __init__(self) -> None:
        super().__init__()
        self._inbox: queue.SimpleQueue[Callback] = queue.SimpleQueue()
        self._t0 = time.perf_counter()
        self.max_lateness_s = 0.0

    def _wall_ns(self) -> int:
        return int((time.perf_counter() - self._t0) * NS_PER_S)

    def _run_due(self, wall_ns: int) -> None:
        """Every timer due by ``wall_ns``, and what they schedule for now, recording lateness."""
        while self._queue and self._queue[0][0] <= wall_ns and not self._stopped:
            t_ns, _, fn = heapq.heappop(self._queue)
            self.max_lateness_s = max(self.max_lateness_s, (self._wall_ns() - t_ns) / NS_PER_S)
            self._now_ns = max(self._now_ns, t_ns)
            fn()

    def post_threadsafe(self, fn: Callback) -> None:
        """Run ``fn`` on the scheduler thread as soon as possible (from any thread)."""
        self._inbox.put(fn)

    def run(self, until_s: float, progress: Callable[[float], None] | None = None) -> None:
        """Run due timers first (oldest first), then one callback from the I/O threads, so a
        busy link (an FBG streaming at kHz rates) cannot starve the periodic updates."""
        self._t0 = time.perf_counter()
        until_ns = to_ns(until_s)
        while not self._stopped:
            wall = self._wall_ns()
            if wall > until_ns:
                break
            self._run_due(min(wall, until_ns))
            if self._stopped:
                break
            next_t = self._queue[0][0] if self._queue else until_ns
            timeout = max(0.0, (min(next_t, until_ns) - self._wall_ns()) / NS_PER_S)
            try:
                fn: Callback | None = self._inbox.get(timeout=min(timeout, 0.05))
            except queue.Empty:
                fn = None
            if fn is not None:
                self._now_ns = max(self._now_ns, self._wall_ns())
                fn()
            if progress is not None:
                progress(self.now_s)
        self._now_ns = max(self._now_ns, min(self._wall_ns(), until_ns))
