"""Serial-line link on pyserial: a pty, a serial port, or network serial.

Any pyserial URL works: ``serial:///dev/pts/7`` (mapped to the path ``/dev/pts/7``),
``socket://127.0.0.1:8765``, ``rfc2217://host:port``, ``loop://``. ``?baudrate=115200`` sets
the initial rate (default 9600, the NDI power-up rate). A reader thread posts each received
chunk to the scheduler; the bytes are a stream, so the driver does its own reply framing.
"""

from __future__ import annotations

import contextlib
import threading

from hil.errors import LinkError
from hil.links.base import Link, LinkAddress, Post

DEFAULT_BAUD = 9600
READ_TIMEOUT_S = 0.05


def pyserial_url(url: str) -> str:
    """``serial:///dev/pts/7`` -> ``/dev/pts/7`` (strip a query); other URLs unchanged."""
    base = url.split("?", 1)[0]
    if base.startswith("serial://"):
        path = base[len("serial://"):]
        if not path:
            raise LinkError(f"link address {url!r}: expected serial:///dev/PATH")
        return path
    return base


class SerialLink(Link):
    """A pyserial port with a daemon reader thread. ``control(baudrate=...)`` re-times it."""

    def __init__(self, address: LinkAddress, post: Post) -> None:
        super().__init__()
        import serial

        self._post = post
        self.url = address.url
        try:
            baud = int(address.options.get("baudrate", DEFAULT_BAUD))
        except ValueError:
            raise LinkError(f"link address {address.url!r}: baudrate must be an integer") \
                from None
        try:
            self.port = serial.serial_for_url(pyserial_url(address.url), baudrate=baud,
                                              timeout=READ_TIMEOUT_S)
        except (serial.SerialException, ValueError, OSError) as exc:
            raise LinkError(f"link address {address.url!r}: cannot open ({exc})") from None
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._reader, name=f"serial:{address.url}",
                                        daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        while not self._closed.is_set():
            try:
                data = self.port.read(max(1, self.port.in_waiting))
            except Exception:  # port closed under us or device gone: stop reading
                return
            if data:
                self._post(lambda d=data: self._deliver(d))

    def send(self, data: bytes) -> None:
        self.bytes_sent += len(data)
        try:
            self.port.write(data)
        except Exception as exc:
            raise LinkError(f"{self.url}: write failed ({exc})") from None

    def control(self, *, baudrate: int | None = None) -> None:
        """Change line settings (e.g. after an NDI ``COMM``); no-op on network serial."""
        if baudrate is not None:
            self.port.baudrate = baudrate

    def close(self) -> None:
        self._closed.set()
        with contextlib.suppress(Exception):
            self.port.cancel_read()
        self._thread.join(timeout=1.0)
        with contextlib.suppress(Exception):
            self.port.close()
