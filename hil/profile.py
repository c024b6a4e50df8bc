"""Where a run's time goes: exclusive CPU time per (node, event kind), for ``hil bench sim``.

The runtime wraps every handler it calls (periodic updates, message deliveries, link bytes,
sampled-output calcs) when a `Profiler` is given. Time spent in a nested call (a controller
reading the plant's sampled state) is charged to the inner node, so the figures add up to the
run's time without double counting. CPU time (not wall time) keeps the figures meaningful on a
machine shared with other work. Without a profiler nothing is wrapped.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

#: This machine's speed over the users' 2-core 2.0 GHz reference machine (the same code timed on
#: both: ``make demo`` at 2.2x real time there). The benches scale the issues' reference targets
#: by it (``--speed-ratio`` changes it).
REFERENCE_SPEED_RATIO = 3.4

#: Event kinds: ``periodic`` updates, ``message`` deliveries, ``bytes`` from a link,
#: ``sample`` (a sampled output's calc), ``scheduled`` one-shots, ``start`` / ``finish``.
KINDS = ("periodic", "message", "bytes", "sample", "scheduled", "start", "finish")


@dataclass
class Profiler:
    """Exclusive seconds and call counts per (node, kind)."""

    seconds: dict[tuple[str, str], float] = field(default_factory=lambda: defaultdict(float))
    calls: dict[tuple[str, str], int] = field(default_factory=lambda: defaultdict(int))
    clock: Callable[[], float] = time.process_time
    _stack: list[list[Any]] = field(default_factory=list)

    def call(self, node: str, kind: str, fn: Callable[..., Any], *args: Any) -> Any:
        """Run ``fn(*args)``, charging its exclusive time to (node, kind)."""
        now = self.clock()
        if self._stack:  # pause the caller
            outer = self._stack[-1]
            self.seconds[outer[0]] += now - outer[1]
        key = (node, kind)
        frame = [key, now]
        self._stack.append(frame)
        try:
            return fn(*args)
        finally:
            end = self.clock()
            self._stack.pop()
            self.seconds[key] += end - frame[1]
            self.calls[key] += 1
            if self._stack:
                self._stack[-1][1] = end  # resume the caller

    def by_node(self) -> dict[str, float]:
        out: dict[str, float] = defaultdict(float)
        for (node, _), s in self.seconds.items():
            out[node] += s
        return dict(out)

    def by_kind(self) -> dict[str, float]:
        out: dict[str, float] = defaultdict(float)
        for (_, kind), s in self.seconds.items():
            out[kind] += s
        return dict(out)

    def total_s(self) -> float:
        return sum(self.seconds.values())
