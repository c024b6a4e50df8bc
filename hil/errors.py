"""Error types whose messages are meant for users (printed without a traceback, exit code 2)."""

from __future__ import annotations


class HilError(Exception):
    """A user-facing error: bad scenario, bad graph, bad packet, bad command line."""


class ScenarioError(HilError):
    """A scenario file that does not match the schema.

    The message names the file, the key path (``controller.kp``) and what was expected.
    """

    def __init__(self, file: str, key: str, expected: str, got: object = None) -> None:
        self.file = file
        self.key = key
        self.expected = expected
        self.got = got
        where = f"{file}: " if file else ""
        got_txt = "" if got is None else f", got {got!r}"
        super().__init__(f"{where}key '{key}': expected {expected}{got_txt}")


class GraphError(HilError):
    """A graph that cannot run: mismatched port types, unconnected inputs, zero-delay cycles."""


class LinkError(HilError):
    """A link address that cannot be parsed or opened."""


class ParamError(ValueError):
    """Raised by a ``Params`` dataclass's ``__post_init__`` to name the field at fault.

    The schema turns it into a `ScenarioError` with the full key path (``reference.size_mm``);
    a plain ValueError can only be reported against the whole table.
    """

    def __init__(self, field: str, expected: str, got: object = None) -> None:
        self.field = field
        self.expected = expected
        self.got = got
        got_txt = "" if got is None else f", got {got!r}"
        super().__init__(f"{field}: expected {expected}{got_txt}")
