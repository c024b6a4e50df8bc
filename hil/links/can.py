"""CAN link over a python-can bus: ``socketcand://HOST:PORT/CHANNEL`` or ``virtual://CHANNEL``.

Each Link unit of bytes is one CAN frame in the framing of ``devices.can_stepper.codec``
(repeated here so the core does not import a device family)::

    arbitration id u32 big-endian (bit 31 extended, bit 30 RTR, bits 0..28 id), dlc u8, data

``socketcand://`` talks to a socketcand server (our ``hil can-hub`` or the real daemon) through
python-can's stock ``socketcand`` interface; ``virtual://`` is python-can's in-process bus.
A reader thread posts every received frame to the scheduler thread.
"""

from __future__ import annotations

import logging
import socket
import struct
import threading
from typing import Any

import can

from hil.errors import LinkError
from hil.links.base import Link, LinkAddress, Post, parse_link_address

_HEADER = struct.Struct(">IB")
_EXTENDED, _RTR, _ID_MASK = 0x8000_0000, 0x4000_0000, 0x1FFF_FFFF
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
    """A python-can message in link framing."""
    word = msg.arbitration_id & _ID_MASK
    word |= (_EXTENDED if msg.is_extended_id else 0) | (_RTR if msg.is_remote_frame else 0)
    data = b"" if msg.is_remote_frame else bytes(msg.data[: msg.dlc])
    return _HEADER.pack(word, len(data)) + data


def bytes_to_message(data: bytes) -> can.Message:
    """Link framing to a python-can message; LinkError naming the field when malformed."""
    if len(data) < _HEADER.size:
        raise LinkError(f"CAN link frame: {len(data)} bytes, expected at least 5 "
                        "(arbitration id u32 + dlc u8)")
    word, dlc = _HEADER.unpack_from(data)
    if dlc > 8 or len(data) != _HEADER.size + dlc:
        raise LinkError(f"CAN link frame: dlc {dlc} with {len(data) - _HEADER.size} data bytes")
    extended = bool(word & _EXTENDED)
    can_id = word & _ID_MASK
    if not extended and can_id > 0x7FF:
        raise LinkError(f"CAN link frame: 11-bit id 0x{can_id:X} out of range")
    return can.Message(arbitration_id=can_id, data=data[_HEADER.size:], dlc=dlc,
                       is_extended_id=extended, is_remote_frame=bool(word & _RTR))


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
            self.frames_received += 1
            unit = message_to_bytes(msg)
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
