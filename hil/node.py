"""Nodes: the units of the dataflow graph (Drake-style declaration, state kept in a context).

A node declares its ports, periodic updates and link endpoints in ``__init__``. It keeps no
run-time state on ``self``: ``initial_state`` builds the state, which lives in the node's
:class:`Context` together with its random generator, latest inputs and clock. That way a graph
can be run twice, with the same seed, and give the same bytes.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from hil.messages import Message

if TYPE_CHECKING:
    from hil.runtime import Runtime

MessageHandler = Callable[["Context", Message], None]
PeriodicHandler = Callable[["Context"], None]
BytesHandler = Callable[["Context", bytes], None]
#: Computes a sampled output from the node's context at the current time (Drake's calc).
SampleHandler = Callable[["Context"], Message]


@dataclass(frozen=True)
class InputPort:
    """A typed input. ``on_message`` (if set) runs when a message arrives.

    ``feedthrough`` says whether a message here can lead to an output at the same instant
    (Drake's direct feedthrough); the cycle check only follows feedthrough inputs.
    """

    node: str
    name: str
    msg_type: type[Message]
    required: bool
    on_message: MessageHandler | None
    feedthrough: bool = True

    @property
    def path(self) -> str:
        return f"{self.node}.{self.name}"


@dataclass(frozen=True)
class OutputPort:
    """A typed output port: pushed (``ctx.emit``) or sampled (``calc`` set).

    A sampled output is Drake's output port with a calc function: nothing is emitted; a
    consumer that reads its input (``ctx.latest``) evaluates ``calc`` at the current time. The
    plant's ground truth is one, so a 1 kHz physics step costs only what is read, at the
    readers' rates.
    """

    node: str
    name: str
    msg_type: type[Message]
    calc: SampleHandler | None = None

    @property
    def sampled(self) -> bool:
        return self.calc is not None

    @property
    def path(self) -> str:
        return f"{self.node}.{self.name}"


@dataclass(frozen=True)
class PeriodicEvent:
    """An update that runs every ``period_s`` seconds, first at ``offset_s``."""

    name: str
    period_s: float
    offset_s: float
    handler: PeriodicHandler


@dataclass(frozen=True)
class LinkEndpoint:
    """A byte endpoint: the node sends with ``ctx.send(name, data)``; ``on_bytes`` receives."""

    node: str
    name: str
    on_bytes: BytesHandler


class Node:
    """Base class of every graph node. Subclasses declare ports in ``__init__``."""

    def __init__(self, name: str) -> None:
        if not name or "." in name:
            raise ValueError(f"node name {name!r} must be non-empty and contain no '.'")
        self.name = name
        self.inputs: dict[str, InputPort] = {}
        self.outputs: dict[str, OutputPort] = {}
        self.periodic: list[PeriodicEvent] = []
        self.links: dict[str, LinkEndpoint] = {}

    # -- declaration -----------------------------------------------------------------------
    def declare_input(
        self,
        name: str,
        msg_type: type[Message],
        *,
        required: bool = True,
        on_message: MessageHandler | None = None,
        feedthrough: bool = True,
    ) -> InputPort:
        """Declare a typed input; optional ones may stay unconnected.

        Set ``feedthrough=False`` when the input never causes an output at the same instant
        (e.g. a driver whose outputs come only from its link), so that a loop through it is not
        taken for a loop without delay.
        """
        self._check_new(name, self.inputs)
        port = InputPort(self.name, name, msg_type, required, on_message, feedthrough)
        self.inputs[name] = port
        return port

    def declare_output(self, name: str, msg_type: type[Message], *,
                       calc: SampleHandler | None = None) -> OutputPort:
        """Declare a typed output; with ``calc`` it is sampled (computed when a reader reads)."""
        self._check_new(name, self.outputs)
        port = OutputPort(self.name, name, msg_type, calc)
        self.outputs[name] = port
        return port

    def declare_periodic(
        self, period_s: float, handler: PeriodicHandler, *, offset_s: float = 0.0, name: str = ""
    ) -> None:
        """Run ``handler(ctx)`` every ``period_s`` seconds of (simulated or wall) time."""
        if not period_s > 0:
            raise ValueError(f"{self.name}: period_s must be > 0, got {period_s}")
        self.periodic.append(PeriodicEvent(name or f"periodic{len(self.periodic)}", period_s,
                                           offset_s, handler))

    def declare_link(self, name: str, on_bytes: BytesHandler) -> LinkEndpoint:
        """Declare a byte endpoint, connected by the builder to a link (memory, UDP, ...)."""
        self._check_new(name, self.links)
        endpoint = LinkEndpoint(self.name, name, on_bytes)
        self.links[name] = endpoint
        return endpoint

    def _check_new(self, name: str, table: dict[str, Any]) -> None:
        if name in table:
            raise ValueError(f"{self.name}: '{name}' declared twice")

    # -- ports by name ---------------------------------------------------------------------
    def input(self, name: str) -> InputPort:
        return self.inputs[name]

    def output(self, name: str) -> OutputPort:
        return self.outputs[name]

    # -- state -----------------------------------------------------------------------------
    def initial_state(self, rng: np.random.Generator) -> Any:
        """Build this node's run-time state (kept in its Context). Default: none."""
        return None

    def start(self, ctx: Context) -> None:
        """Called once at t = 0 after every state exists (e.g. to emit an initial value)."""

    def finish(self, ctx: Context) -> None:
        """Called once when the run ends."""

    def describe(self) -> str:
        """One line for listings."""
        doc = (type(self).__doc__ or "").strip().splitlines()
        return doc[0] if doc else type(self).__name__


class Context:
    """A node's run-time view: its state, random generator, clock and latest inputs."""

    def __init__(self, node: Node, runtime: Runtime, rng: np.random.Generator) -> None:
        self.node = node
        self.rng = rng
        self._runtime = runtime
        self._latest: dict[str, Message] = {}
        #: Inputs fed by sampled outputs: read = evaluate the source now.
        self._sampled: dict[str, OutputPort] = {}
        #: Bumped whenever something may have changed this node's state (cache key of its
        #: sampled outputs).
        self.version = 0
        self.state: Any = node.initial_state(rng)

    @property
    def time_s(self) -> float:
        """Current time (simulated seconds, or wall seconds since start)."""
        return self._runtime.clock.now_s

    @property
    def time_ns(self) -> int:
        """Current time in integer nanoseconds (the scheduler's own unit)."""
        return self._runtime.clock.now_ns

    def latest(self, port: str) -> Message | None:
        """The most recent message on an input port, or None before the first one.

        An input fed by a sampled output returns the source's value now.
        """
        src = self._sampled.get(port)
        if src is not None:
            return self._runtime.sample(src)
        if port not in self.node.inputs:
            raise KeyError(f"{self.node.name} has no input '{port}'")
        return self._latest.get(port)

    def emit(self, port: str, msg: Message) -> None:
        """Publish ``msg`` on an output port (its type must match the declaration)."""
        out = self.node.outputs.get(port)
        if out is None:
            raise KeyError(f"{self.node.name} has no output '{port}'")
        if not isinstance(msg, out.msg_type):
            raise TypeError(f"{out.path} expects {out.msg_type.__name__}, got {type(msg).__name__}")
        if out.calc is not None:
            raise TypeError(f"{out.path} is a sampled output: computed when read, not emitted")
        self._runtime.publish(out, msg)

    def send(self, endpoint: str, data: bytes) -> None:
        """Send bytes on a declared link endpoint."""
        self._runtime.send_bytes(self.node.name, endpoint, data)

    def link_control(self, endpoint: str, **settings: object) -> None:
        """Change the settings of the link behind an endpoint (e.g. ``baudrate``)."""
        self._runtime.link_control(self.node.name, endpoint, **settings)

    def schedule(self, delay_s: float, handler: PeriodicHandler) -> None:
        """Run ``handler(ctx)`` once, ``delay_s`` seconds from now (timeouts, replies)."""
        self._runtime.clock.call_later(delay_s, self._runtime.wrap(self, "scheduled", handler))

    def _deliver(self, port: InputPort, msg: Message) -> None:
        self.version += 1
        self._latest[port.name] = msg
        if port.on_message is not None:
            port.on_message(self, msg)
