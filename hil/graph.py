"""Graph assembly and the checks that run before anything does.

`GraphBuilder` collects nodes, typed connections and link bindings. `build()` rejects:
mismatched port types (naming both ends), unconnected required inputs, inputs fed twice,
unbound link endpoints, reactions to or delays on sampled outputs, and cycles whose every
connection has zero delay (a loop must close through a delay or a link, as a real
plant/controller loop closes through time). Sampled outputs emit no events, so they close no
event loop; a loop of sampled reads is caught when it is first evaluated.
"""

from __future__ import annotations

from dataclasses import dataclass

from hil.errors import GraphError
from hil.links.memory import MemoryLinkParams
from hil.node import InputPort, Node, OutputPort


@dataclass(frozen=True)
class Connection:
    """Messages from ``src`` reach ``dst`` ``delay_s`` seconds after they are emitted."""

    src: OutputPort
    dst: InputPort
    delay_s: float = 0.0


@dataclass(frozen=True)
class MemoryPair:
    """Two link endpoints joined by an in-memory link (simulated time)."""

    a: tuple[str, str]
    b: tuple[str, str]
    params: MemoryLinkParams


@dataclass(frozen=True)
class ExternalLink:
    """A link endpoint bound to a real transport address (``udp://...``)."""

    end: tuple[str, str]
    url: str


@dataclass(frozen=True)
class Graph:
    """A validated graph, ready for a runtime."""

    nodes: dict[str, Node]
    connections: tuple[Connection, ...]
    memory_links: tuple[MemoryPair, ...]
    external_links: tuple[ExternalLink, ...]

    def describe(self) -> str:
        """A readable edge list (for `hil validate`)."""
        lines = [f"{c.src.path} -> {c.dst.path}" + (f" (delay {c.delay_s} s)" if c.delay_s else "")
                 for c in self.connections]
        lines += [f"{'.'.join(m.a)} <-memory-> {'.'.join(m.b)}" for m in self.memory_links]
        lines += [f"{'.'.join(e.end)} <-> {e.url}" for e in self.external_links]
        return "\n".join(lines)


def _port_txt(port: InputPort | OutputPort) -> str:
    return f"{port.path} ({port.msg_type.__name__})"


class GraphBuilder:
    """Collect nodes and wiring; `build` validates and freezes them."""

    def __init__(self) -> None:
        self._nodes: dict[str, Node] = {}
        self._connections: list[Connection] = []
        self._memory: list[MemoryPair] = []
        self._external: list[ExternalLink] = []

    def add(self, node: Node) -> Node:
        if node.name in self._nodes:
            raise GraphError(f"two nodes are named {node.name!r}")
        self._nodes[node.name] = node
        return node

    def node(self, name: str) -> Node:
        if name not in self._nodes:
            raise GraphError(f"no node named {name!r}; nodes: {', '.join(self._nodes)}")
        return self._nodes[name]

    def output_port(self, path: str | OutputPort) -> OutputPort:
        if isinstance(path, OutputPort):
            return path
        node, _, port = path.partition(".")
        outputs = self.node(node).outputs
        if port not in outputs:
            raise GraphError(f"{node!r} has no output {port!r}; outputs: {', '.join(outputs)}")
        return outputs[port]

    def outputs_paths(self) -> set[str]:
        """Every ``node.output`` added so far."""
        return {p.path for n in self._nodes.values() for p in n.outputs.values()}

    def input_port(self, path: str | InputPort) -> InputPort:
        if isinstance(path, InputPort):
            return path
        node, _, port = path.partition(".")
        inputs = self.node(node).inputs
        if port not in inputs:
            raise GraphError(f"{node!r} has no input {port!r}; inputs: {', '.join(inputs)}")
        return inputs[port]

    def connect(self, src: str | OutputPort, dst: str | InputPort, delay_s: float = 0.0) -> None:
        """Connect ``node.output`` to ``node.input`` (types are checked in `build`)."""
        if delay_s < 0:
            raise GraphError(f"connection {src} -> {dst}: delay_s must be >= 0")
        self._connections.append(Connection(self.output_port(src), self.input_port(dst), delay_s))

    def memory_link(self, a: str, b: str, params: MemoryLinkParams | None = None) -> None:
        """Join link endpoints ``node.endpoint`` and ``node.endpoint`` in memory."""
        self._memory.append(MemoryPair(self._end(a), self._end(b), params or MemoryLinkParams()))

    def external_link(self, end: str, url: str) -> None:
        """Bind link endpoint ``node.endpoint`` to a real transport address."""
        self._external.append(ExternalLink(self._end(end), url))

    def _end(self, path: str) -> tuple[str, str]:
        node, _, name = path.partition(".")
        if name not in self.node(node).links:
            raise GraphError(f"{node!r} has no link endpoint {name!r}")
        return node, name

    # -- validation ------------------------------------------------------------------------
    def build(self) -> Graph:
        self._check_types()
        self._check_sampled()
        self._check_inputs()
        self._check_links()
        self._check_cycles()
        return Graph(dict(self._nodes), tuple(self._connections), tuple(self._memory),
                     tuple(self._external))

    def _check_types(self) -> None:
        for c in self._connections:
            if not issubclass(c.src.msg_type, c.dst.msg_type):
                raise GraphError(f"port type mismatch: {_port_txt(c.src)} cannot feed "
                                 f"{_port_txt(c.dst)}")

    def _check_sampled(self) -> None:
        """A sampled output is read, never delivered: no reactions to it and no delays."""
        for c in self._connections:
            if not c.src.sampled:
                continue
            if c.dst.on_message is not None:
                raise GraphError(f"{c.dst.path} reacts to each message, but {c.src.path} is "
                                 "sampled (computed when read): read it with ctx.latest() from "
                                 "a periodic update instead")
            if c.delay_s:
                raise GraphError(f"connection {c.src.path} -> {c.dst.path}: a sampled output is "
                                 "read at the reader's time; it cannot have a delay_s")

    def _check_inputs(self) -> None:
        fed: dict[str, Connection] = {}
        for c in self._connections:
            if c.dst.path in fed:
                raise GraphError(f"input {c.dst.path} is fed twice: by {fed[c.dst.path].src.path} "
                                 f"and by {c.src.path}")
            fed[c.dst.path] = c
        for node in self._nodes.values():
            for port in node.inputs.values():
                if port.required and port.path not in fed:
                    raise GraphError(f"required input {_port_txt(port)} is not connected")

    def _check_links(self) -> None:
        bound: set[tuple[str, str]] = set()
        ends = [e for m in self._memory for e in (m.a, m.b)] + [e.end for e in self._external]
        for end in ends:
            if end in bound:
                raise GraphError(f"link endpoint {'.'.join(end)} is bound twice")
            bound.add(end)
        for node in self._nodes.values():
            for name in node.links:
                if (node.name, name) not in bound:
                    raise GraphError(f"link endpoint {node.name}.{name} is not bound to a link")

    def _check_cycles(self) -> None:
        """Reject a cycle of zero-delay connections into feedthrough inputs (depth-first search)."""
        edges: dict[str, list[Connection]] = {n: [] for n in self._nodes}
        for c in self._connections:
            if c.delay_s == 0 and c.dst.feedthrough and not c.src.sampled:
                edges[c.src.node].append(c)
        color: dict[str, int] = dict.fromkeys(self._nodes, 0)
        stack: list[Connection] = []

        def visit(n: str) -> None:
            color[n] = 1
            for c in edges[n]:
                stack.append(c)
                if color[c.dst.node] == 1:
                    start = next(i for i, s in enumerate(stack) if s.src.node == c.dst.node)
                    loop = " -> ".join(f"{s.src.path} -> {s.dst.path}" for s in stack[start:])
                    raise GraphError(f"cycle without delay: {loop}; give one connection a "
                                     "delay_s > 0 or close the loop through a link")
                if color[c.dst.node] == 0:
                    visit(c.dst.node)
                stack.pop()
            color[n] = 2

        for n in self._nodes:
            if color[n] == 0:
                visit(n)
