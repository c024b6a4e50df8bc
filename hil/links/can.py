"""CAN link over a python-can bus: ``socketcand://HOST:PORT/CHANNEL`` or ``virtual://CHANNEL``.

Each Link unit of bytes is one CAN frame in the link framing of `hil.links.can_frame` (the
same framing the memory links carry)::

    arbitration id u32 big-endian (bit 31 extended, bit 30 RTR, bits 0..28 id), dlc u8, data

``socketcand://`` talks to a socketcand server (our ``hil can-hub`` or the real daemon) through
python-can's stock ``socketcand`` interface; ``virtual://`` is python-can's in-process bus.
A reader thread posts every received frame to the scheduler thread.
"""

from __future__ import annotations

import logging
import socket
import threading
from typing import Any

import can

from hil.errors import LinkError
from hil.links.base import Link, LinkAddress, Post, parse_link_address
from hil.links.can_frame import CanFrame, CanFrameError, decode_frame, encode_frame

#: How long ``recv`` blocks in the reader thread before it checks for close (s).
POLL_S = 0.1


def bus_config(address: LinkAddress) -> dict[str, Any]:
    """python-can ``can.Bus`` keyword arguments for a link address."""
    if address.scheme == "socketcand":
        channel = address.path.strip("/") or "can0"
        if not address.port:
            raise LinkError(f"link address {address.url!r}: expected "
                            "socketcand://HOST:PORT/CHANNEL (port missing)")
        return {"interface": "socketcand", "host": address.host or "127.0.0.1",
                "port": address.port, "channel": channel, "tcp_tune": True}
    if address.scheme == "virtual":
        channel = (address.host + address.path).strip("/") or "hil"
        return {"interface": "virtual", "channel": channel}
    raise LinkError(f"link address {address.url!r}: CAN links are socketcand:// or virtual://")


def open_bus(url: str) -> can.BusABC:
    """Open the python-can bus of a ``socketcand://`` or ``virtual://`` URL (LinkError if not)."""
    config = bus_config(parse_link_address(url))
    if config["interface"] == "socketcand":
        # python-can logs a warning for every TCP read that splits a message
        logging.getLogger("can.interfaces.socketcand.socketcand").setLevel(logging.ERROR)
        # python-can retries a refused connection for 10 s; fail fast with a clear message
        try:
            socket.create_connection((config["host"], config["port"]), timeout=1.0).close()
        except OSError as exc:
            raise LinkError(f"link address {url!r}: no socketcand server at "
                            f"{config['host']}:{config['port']} ({exc})") from None
    try:
        return can.Bus(**config)
    except (OSError, can.CanError, TimeoutError) as exc:
        raise LinkError(f"link address {url!r}: cannot open CAN bus ({exc})") from None


def message_to_bytes(msg: can.Message) -> bytes:
    """A python-can message in link framing; CanFrameError if it is not a classic CAN frame."""
    data = b"" if msg.is_remote_frame else bytes(msg.data[: msg.dlc])
    return encode_frame(CanFrame(msg.arbitration_id, data, msg.is_extended_id,
                                 msg.is_remote_frame))


def bytes_to_message(data: bytes) -> can.Message:
    """Link framing to a python-can message; CanFrameError (a LinkError) names the bad field."""
    frame = decode_frame(data)
    return can.Message(arbitration_id=frame.can_id, data=frame.data, dlc=len(frame.data),
                       is_extended_id=frame.extended, is_remote_frame=frame.rtr)


class CanLink(Link):
    """A Link over a python-can bus; one unit = one CAN frame (see module docstring)."""

    def __init__(self, address: LinkAddress, post: Post) -> None:
        super().__init__()
        self._post = post
        self.url = address.url
        self.bus = open_bus(address.url)
        self.frames_sent = 0
        self.frames_received = 0
        self.errors = 0
        self._closed = threading.Event()
        self._thread = threading.Thread(target=self._reader, name=f"can:{address.url}",
                                        daemon=True)
        self._thread.start()

    def _reader(self) -> None:
        while not self._closed.is_set():
            try:
                msg = self.bus.recv(POLL_S)
            except (can.CanError, OSError, ValueError):
                if self._closed.is_set():
                    return
                self.errors += 1
                continue
            if msg is None or msg.is_error_frame:
                continue
            try:
                unit = message_to_bytes(msg)
            except CanFrameError:  # e.g. a CAN FD frame on the bus: not ours to deliver
                self.errors += 1
                continue
            self.frames_received += 1
            self._post(lambda d=unit: self._deliver(d))

    def send(self, data: bytes) -> None:
        msg = bytes_to_message(data)
        self.bytes_sent += len(data)
        self.frames_sent += 1
        try:
            self.bus.send(msg)
        except (can.CanError, OSError) as exc:
            self.errors += 1
            raise LinkError(f"{self.url}: CAN send failed ({exc})") from None

    def close(self) -> None:
        self._closed.set()
        self._thread.join(timeout=1.0)
        self.bus.shutdown()
