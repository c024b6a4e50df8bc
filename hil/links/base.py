"""The link base class and address parsing (``scheme://host:port/path?key=value``)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from urllib.parse import parse_qsl, urlsplit

from hil.errors import LinkError

Receiver = Callable[[bytes], None]
Post = Callable[[Callable[[], None]], None]


@dataclass(frozen=True)
class LinkAddress:
    """A parsed link address, e.g. ``udp://127.0.0.1:30002?remote=127.0.0.1:30001``."""

    url: str
    scheme: str
    host: str = ""
    port: int | None = None
    path: str = ""
    options: dict[str, str] = field(default_factory=dict)


def parse_link_address(url: str) -> LinkAddress:
    """Parse a link URL; raise LinkError naming the address when it is malformed."""
    if url == "memory":
        return LinkAddress(url=url, scheme="memory")
    parts = urlsplit(url)
    if not parts.scheme:
        raise LinkError(f"link address {url!r}: expected 'memory' or scheme://host:port/...")
    try:
        port = parts.port
    except ValueError as exc:
        raise LinkError(f"link address {url!r}: bad port ({exc})") from None
    return LinkAddress(url=url, scheme=parts.scheme, host=parts.hostname or "", port=port,
                       path=parts.path, options=dict(parse_qsl(parts.query)))


class Link(ABC):
    """A bidirectional byte pipe. Subclasses implement ``send`` and deliver with ``_deliver``."""

    def __init__(self) -> None:
        self._receiver: Receiver | None = None
        self.bytes_sent = 0
        self.bytes_received = 0

    def set_receiver(self, receiver: Receiver) -> None:
        """Bytes arriving on this end go to ``receiver`` (on the scheduler's thread)."""
        self._receiver = receiver

    @abstractmethod
    def send(self, data: bytes) -> None:
        """Send one unit of bytes (a datagram, a frame, a chunk of a stream)."""

    def close(self) -> None:
        """Release the transport."""

    def control(self, **settings: object) -> None:
        """Change transport settings (e.g. ``baudrate`` after NDI COMM); no-op by default."""

    def _deliver(self, data: bytes) -> None:
        self.bytes_received += len(data)
        if self._receiver is not None:
            self._receiver(data)


def open_link(address: LinkAddress, post: Post) -> Link:
    """Open a real-transport link by scheme via the ``continuum_hil.links`` registry.

    ``post`` hands a callback to the scheduler thread (``WallClock.post_threadsafe``).
    """
    from hil import registry

    known = registry.names("links")
    if address.scheme not in known:
        hint = registry.unknown_name_hint(address.scheme, known + ["memory"])
        raise LinkError(f"link address {address.url!r}: unknown scheme {address.scheme!r}{hint}")
    factory = registry.load("links", address.scheme)
    link = factory(address, post)
    if not isinstance(link, Link):
        raise LinkError(f"link scheme {address.scheme!r} did not produce a Link")
    return link
