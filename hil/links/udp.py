"""UDP link on real sockets (loopback by default).

``udp://HOST:PORT`` binds HOST:PORT and receives; ``?remote=H:P`` sets where ``send`` goes
(otherwise replies go to the last sender). A reader thread posts each datagram to the scheduler.
"""

from __future__ import annotations

import contextlib
import socket
import threading

from hil.errors import LinkError
from hil.links.base import Link, LinkAddress, Post

#: Receive buffer: unpaced bursts lose datagrams with the default size (research/platform.md).
RCVBUF_BYTES = 8 * 1024 * 1024
MAX_DATAGRAM = 65535


def _host_port(text: str, url: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit():
        raise LinkError(f"link address {url!r}: expected remote=HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


class UdpLink(Link):
    """A bound UDP socket with a daemon reader thread."""

    def __init__(self, address: LinkAddress, post: Post) -> None:
        super().__init__()
        self._post = post
        self.remote: tuple[str, int] | None = None
        if "remote" in address.options:
            self.remote = _host_port(address.options["remote"], address.url)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        with contextlib.suppress(OSError):
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
        try:
            self.sock.bind((address.host or "127.0.0.1", address.port or 0))
        except OSError as exc:
            self.sock.close()
            raise LinkError(f"link address {address.url!r}: cannot bind ({exc})") from None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._reader, name=f"udp{address.port}",
                                        daemon=True)
        self._thread.start()

    @property
    def local_address(self) -> tuple[str, int]:
        host, port = self.sock.getsockname()[:2]
        return str(host), int(port)

    def _reader(self) -> None:
        while not self._closed.is_set():
            try:
                data, peer = self.sock.recvfrom(MAX_DATAGRAM)
            except OSError:
                return
            if self.remote is None:
                self.remote = peer
            self._post(lambda d=data: self._deliver(d))

    def send(self, data: bytes) -> None:
        if self.remote is None:
            raise LinkError("UDP link has no remote yet: set ?remote=HOST:PORT")
        self.bytes_sent += len(data)
        self.sock.sendto(data, self.remote)

    def close(self) -> None:
        self._closed.set()
        self.sock.close()
        self._thread.join(timeout=1.0)
