"""Required streams: a device that delivers nothing is an error, a stream that stops is reported.

`StreamWatch` taps every sensor stream of a scenario (and the drives' measured state). If a
stream has delivered nothing ``first_within_s`` after the start, the run stops at once with a
`StreamError` naming the device, its output and its link (an FBG address with no interrogator
behind it, a camera URL that never answers) instead of running out its whole duration on
nothing. A silence longer than ``gap_s`` later in the run is recorded as a gap and reported at
the end (`StreamReport`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.errors import HilError
from hil.messages import Message
from hil.node import Context, Node

#: How often the watch looks at its streams (s).
CHECK_PERIOD_S = 0.1


class StreamError(HilError):
    """A required stream delivered nothing."""


@dataclass(frozen=True)
class StreamSpec:
    """One watched stream: the device, its output, link, and expected period (s)."""

    device: str
    output: str
    link: str
    period_s: float

    @property
    def label(self) -> str:
        return f"{self.device}.{self.output}"

    @property
    def first_within_s(self) -> float:
        """The first message must arrive this soon (s): generous for slow links and boots."""
        return max(3.0, 20.0 * self.period_s)

    @property
    def gap_s(self) -> float:
        """A silence longer than this is a gap (s)."""
        return max(0.5, 10.0 * self.period_s)


@dataclass
class StreamReport:
    """What one stream delivered: message count, last arrival and gaps [(from, to)] s."""

    spec: StreamSpec
    messages: int = 0
    last_s: float = float("nan")
    gaps: list[tuple[float, float]] = field(default_factory=list)

    def describe(self) -> str:
        spans = ", ".join(f"{a:.2f}-{b:.2f} s" for a, b in self.gaps)
        return (f"{self.spec.label} ({self.spec.link}): {len(self.gaps)} gap(s) longer than "
                f"{self.spec.gap_s:g} s: {spans}")


class StreamWatch(Node):
    """Watches the given streams (inputs ``s0``, ``s1``, ...) for silence."""

    def __init__(self, name: str, specs: list[tuple[StreamSpec, type[Message]]]) -> None:
        super().__init__(name)
        self.specs = [s for s, _ in specs]
        for i, (_, msg_type) in enumerate(specs):
            self.declare_input(f"s{i}", msg_type, required=False,
                               on_message=lambda ctx, msg, i=i: self._arrived(ctx, i))
        self.declare_periodic(CHECK_PERIOD_S, self._check, offset_s=CHECK_PERIOD_S)

    @staticmethod
    def port(i: int) -> str:
        return f"s{i}"

    def initial_state(self, rng: np.random.Generator) -> list[StreamReport]:
        return [StreamReport(s) for s in self.specs]

    def _arrived(self, ctx: Context, i: int) -> None:
        r: StreamReport = ctx.state[i]
        t = ctx.time_s
        if r.messages and t - r.last_s > r.spec.gap_s:
            r.gaps.append((r.last_s, t))
        r.messages += 1
        r.last_s = t

    def _check(self, ctx: Context) -> None:
        for r in ctx.state:
            if not r.messages and ctx.time_s >= r.spec.first_within_s:
                s = r.spec
                raise StreamError(
                    f"device {s.device!r}: no data on {s.label} from link {s.link!r} within "
                    f"{s.first_within_s:g} s of the start (expected one every {s.period_s:g} s); "
                    "is the device or its emulator (`hil serve ...`) running and sending to "
                    "this address?")

    def finish(self, ctx: Context) -> None:
        for r in ctx.state:
            if r.messages and ctx.time_s - r.last_s > r.spec.gap_s:
                r.gaps.append((r.last_s, ctx.time_s))
