"""HTTP stream link: the client side of an MJPEG-over-HTTP (``multipart/x-mixed-replace``) stream.

``http://HOST:PORT/PATH`` connects (with a deadline), sends ``GET PATH HTTP/1.0``, and a daemon
reader thread splits the never-ending response into units posted to the scheduler:

* the response head (status line + headers), once per connection;
* each whole part, from its ``--boundary`` line through the last byte of its body (headers +
  JPEG); the body ends after ``Content-Length`` bytes, or, when the server sends no length, at
  the CRLF before the next boundary line (that CRLF is included in the unit);
* bytes that fit neither (garbage between parts) as they are, so that the driver's codec can
  report them.

When the stream is cut, stalls longer than the read timeout or answers with an error, the link
reconnects with exponential backoff and counts it (``connects``, ``reconnects``). It is
receive-only: ``send`` raises. The boundary is taken from the response's Content-Type.

Options (query keys, removed from the request): ``timeout`` (connect and read deadline, s,
default 2), ``backoff`` (first retry delay, s, default 0.05), ``backoff_max`` (s, default 1).
"""

from __future__ import annotations

import contextlib
import re
import socket
import threading
from urllib.parse import urlencode

from hil.errors import LinkError
from hil.links.base import Link, LinkAddress, Post

MAX_HEAD_BYTES = 8192
MAX_PART_BYTES = 16 * 1024 * 1024
RECV_BYTES = 65536
_LINK_OPTIONS = ("timeout", "backoff", "backoff_max")
_BOUNDARY = re.compile(r'boundary="?([^";\s]+)"?', re.IGNORECASE)
_LENGTH = re.compile(rb"^content-length:\s*(\d+)\s*$", re.IGNORECASE | re.MULTILINE)


class _StreamEnded(Exception):
    """The current connection is over (cut, stall, HTTP error): reconnect."""


def _float_option(address: LinkAddress, key: str, default: float) -> float:
    raw = address.options.get(key)
    if raw is None:
        return default
    try:
        value = float(raw)
    except ValueError:
        raise LinkError(f"link address {address.url!r}: option {key}={raw!r} is not a number "
                        "of seconds") from None
    if not value > 0:
        raise LinkError(f"link address {address.url!r}: option {key} must be > 0, got {value}")
    return value


class HttpStreamLink(Link):
    """Receive-only link reading a multipart HTTP stream; reconnects after a cut."""

    def __init__(self, address: LinkAddress, post: Post) -> None:
        super().__init__()
        if address.scheme != "http":
            raise LinkError(f"link address {address.url!r}: expected http://HOST:PORT/PATH")
        if not address.host:
            raise LinkError(f"link address {address.url!r}: no host")
        self.address = address
        self._post = post
        self.host = address.host
        self.port = address.port or 80
        query = {k: v for k, v in address.options.items() if k not in _LINK_OPTIONS}
        self.target = (address.path or "/") + (f"?{urlencode(query)}" if query else "")
        self.timeout_s = _float_option(address, "timeout", 2.0)
        self.backoff_s = _float_option(address, "backoff", 0.05)
        self.backoff_max_s = _float_option(address, "backoff_max", 1.0)
        self.connects = 0
        self.reconnects = 0
        self.parts = 0
        self.errors = 0
        self.last_error = ""
        self._sock: socket.socket | None = None
        self._lock = threading.Lock()
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._run, name=f"http:{self.port}", daemon=True)
        self._thread.start()

    # -- Link API ----------------------------------------------------------------------------
    def send(self, data: bytes) -> None:
        raise LinkError(f"{self.address.url}: an HTTP stream link is receive-only")

    def close(self) -> None:
        self._closed.set()
        with self._lock:
            sock = self._sock
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.shutdown(socket.SHUT_RDWR)
        self._thread.join(timeout=2.0)

    # -- reader thread -----------------------------------------------------------------------
    def _emit(self, data: bytes) -> None:
        self._post(lambda d=data: self._deliver(d))

    def _run(self) -> None:
        delay = self.backoff_s
        while not self._closed.is_set():
            try:
                self._stream_once()
                delay = self.backoff_s  # the connection worked: retry quickly
            except (OSError, _StreamEnded) as exc:
                if self._closed.is_set():
                    break
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
            if self._closed.wait(delay):
                break
            delay = min(2 * delay, self.backoff_max_s)

    def _stream_once(self) -> None:
        sock = socket.create_connection((self.host, self.port), timeout=self.timeout_s)
        with self._lock:
            self._sock = sock
        try:
            if self._closed.is_set():
                return
            request = (f"GET {self.target} HTTP/1.0\r\nHost: {self.host}:{self.port}\r\n"
                       "User-Agent: continuum-hil\r\nAccept: multipart/x-mixed-replace, */*\r\n"
                       "\r\n")
            sock.sendall(request.encode("ascii"))
            buf = bytearray()
            head_end = self._read_until(sock, buf, b"\r\n\r\n", MAX_HEAD_BYTES, "response head")
            head = bytes(buf[:head_end + 4])
            del buf[:head_end + 4]
            status_line = head.split(b"\r\n", 1)[0]
            parts = status_line.split()
            if len(parts) < 2 or not parts[0].startswith(b"HTTP/") or parts[1] != b"200":
                raise _StreamEnded(f"server answered {status_line[:80]!r}")
            m = _BOUNDARY.search(head.decode("latin-1"))
            if m is None:
                raise _StreamEnded("response has no multipart boundary in its Content-Type")
            boundary = m.group(1)
            if boundary.startswith("--"):
                boundary = boundary[2:]
            self.connects += 1
            if self.connects > 1:
                self.reconnects += 1
            self._emit(head)
            self._split_parts(sock, buf, b"--" + boundary.encode("latin-1"))
        finally:
            with self._lock:
                self._sock = None
            with contextlib.suppress(OSError):
                sock.close()

    def _recv(self, sock: socket.socket, buf: bytearray) -> None:
        try:
            chunk = sock.recv(RECV_BYTES)
        except TimeoutError:
            raise _StreamEnded(f"no data for {self.timeout_s} s") from None
        if not chunk:
            raise _StreamEnded("server closed the stream")
        buf += chunk

    def _read_until(self, sock: socket.socket, buf: bytearray, token: bytes, limit: int,
                    what: str, start: int = 0) -> int:
        while True:
            i = buf.find(token, start)
            if i >= 0:
                return i
            if len(buf) > limit:
                raise _StreamEnded(f"{what}: no {token!r} within {limit} bytes")
            self._recv(sock, buf)

    def _split_parts(self, sock: socket.socket, buf: bytearray, delim: bytes) -> None:
        sep = b"\r\n" + delim
        while not self._closed.is_set():
            while True:  # skip the CRLFs between parts, however the bytes were split
                while buf[:2] == b"\r\n":
                    del buf[:2]
                if len(buf) >= len(delim):
                    break
                self._recv(sock, buf)
            if not buf.startswith(delim):  # not a boundary: hand the junk over as it is
                i = self._find_or_read(sock, buf, sep)
                self._emit(bytes(buf[:i]))
                del buf[:i]
                continue
            head_end = self._read_until(sock, buf, b"\r\n\r\n", MAX_HEAD_BYTES, "part headers")
            body = head_end + 4
            m = _LENGTH.search(bytes(buf[:head_end]))
            if m is not None:
                end = body + int(m.group(1))
                if end > MAX_PART_BYTES:
                    raise _StreamEnded(f"part Content-Length {m.group(1)!r} too large")
                while len(buf) < end:
                    self._recv(sock, buf)
            else:  # keep the CRLF that precedes the next boundary: it belongs to the framing
                end = self._read_until(sock, buf, sep, MAX_PART_BYTES, "part body", body) + 2
            self.parts += 1
            self._emit(bytes(buf[:end]))
            del buf[:end]

    def _find_or_read(self, sock: socket.socket, buf: bytearray, sep: bytes) -> int:
        """Index of the next boundary line; junk before it is returned in bounded pieces."""
        while True:
            i = buf.find(sep)
            if i >= 0:
                return i + 2
            if len(buf) > RECV_BYTES:
                return len(buf) - len(sep)
            self._recv(sock, buf)
