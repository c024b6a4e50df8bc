"""The socketcand hub and CanLink, in process, on loopback (stock python-can clients)."""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import can
import pytest

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame
from devices.can_stepper.hub import JOIN_GRACE_S, CanHub, format_frame, parse_send
from hil.errors import LinkError
from hil.links.base import parse_link_address
from hil.links.can import CanLink, bus_config


@pytest.fixture
def hub() -> Iterator[CanHub]:
    h = CanHub(0)
    h.start_in_thread()
    try:
        yield h
    finally:
        h.stop()


def client(port: int) -> can.BusABC:
    return can.Bus(interface="socketcand", host="127.0.0.1", port=port, channel="can0",
                   tcp_tune=True)


def test_text_protocol_helpers() -> None:
    assert parse_send("< send 080 0  >") == (0x80, b"", False)
    assert parse_send("< send 181 3 c7 2 3 >") == (0x181, b"\xc7\x02\x03", False)
    assert parse_send("< send 1ABCDEF0 1 ff >") == (0x1ABCDEF0, b"\xff", True)
    for bad in ("< send 181 3 01 02 >", "< send 900 0 >", "< sned 181 0 >", "< send 181 9 >"):
        with pytest.raises(ValueError):
            parse_send(bad)
    assert format_frame(0x181, b"\x37\x06", 12.5) == "< frame 181 12.500000 3706 >"
    assert format_frame(0x80, b"", 1.0) == "< frame 080 1.000000  >"


def test_two_python_can_clients_exchange_frames(hub: CanHub) -> None:
    a, b = client(hub.port), client(hub.port)
    try:
        a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
        a.send(can.Message(arbitration_id=0x1234567, data=b"\x01\x02", is_extended_id=True))
        got = [b.recv(10.0), b.recv(10.0)]
        assert [(m.arbitration_id, bytes(m.data), m.is_extended_id) for m in got] == [
            (0x80, b"", False), (0x1234567, b"\x01\x02", True)]
        assert a.recv(0.1) is None  # no echo to the sender
    finally:
        a.shutdown()
        b.shutdown()


def test_bad_commands_and_disconnects_are_survived(hub: CanHub) -> None:
    raw = socket.create_connection(("127.0.0.1", hub.port), timeout=10.0)
    assert raw.recv(64) == b"< hi >"
    raw.sendall(b"< bogus >")
    assert raw.recv(64).startswith(b"< error")
    raw.sendall(b"< open can0 >")
    assert raw.recv(64) == b"< ok >"
    raw.sendall(b"< rawmode >")
    assert raw.recv(64) == b"< ok >"
    raw.sendall(b"< send 999 1 1 >< send 181 2 1 >")
    raw.close()  # vanish mid-session
    a, b = client(hub.port), client(hub.port)
    try:
        a.send(can.Message(arbitration_id=0x181, data=b"\x05", is_extended_id=False))
        m = b.recv(10.0)
        assert m is not None and bytes(m.data) == b"\x05"
    finally:
        a.shutdown()
        b.shutdown()
    assert hub.stats.bad_commands >= 3 and hub.stats.clients_total == 3


def test_frames_in_the_join_grace_are_held(hub: CanHub) -> None:
    a = client(hub.port)
    time.sleep(2 * JOIN_GRACE_S)
    b = client(hub.port)
    try:
        a.send(can.Message(arbitration_id=0x701, data=b"\x00", is_extended_id=False))
        m = b.recv(10.0)  # sent while b was still in its grace: delivered afterwards
        assert m is not None and m.arbitration_id == 0x701
    finally:
        a.shutdown()
        b.shutdown()


def test_can_link_socketcand_and_virtual(hub: CanHub) -> None:
    for url in (f"socketcand://127.0.0.1:{hub.port}/can0", "virtual://hil-test-link"):
        got_a: list[bytes] = []
        got_b: list[bytes] = []
        a = CanLink(parse_link_address(url), lambda fn: fn())
        b = CanLink(parse_link_address(url), lambda fn: fn())
        a.set_receiver(got_a.append)
        b.set_receiver(got_b.append)
        try:
            time.sleep(2 * JOIN_GRACE_S)
            frame = codec.encode_frame(CanFrame(0x601, codec.sdo_upload_request(0x6041, 0)))
            a.send(frame)
            deadline = time.monotonic() + 10.0  # polled: a few ms here
            while not got_b and time.monotonic() < deadline:
                time.sleep(0.005)
            assert got_b == [frame] and got_a == []
            assert codec.decode_frame(got_b[0]).can_id == 0x601
        finally:
            a.close()
            b.close()


def test_can_link_address_errors() -> None:
    with pytest.raises(LinkError, match="port missing"):
        bus_config(parse_link_address("socketcand://127.0.0.1/can0"))
    with pytest.raises(LinkError, match="socketcand:// or virtual://"):
        bus_config(parse_link_address("udp://127.0.0.1:5"))
    assert bus_config(parse_link_address("virtual://ch1"))["channel"] == "ch1"


def test_can_link_to_a_dead_hub_fails_fast() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    with pytest.raises(LinkError, match="no socketcand server"):
        CanLink(parse_link_address(f"socketcand://127.0.0.1:{port}/can0"), lambda fn: fn())
    assert time.monotonic() - t0 < 2.0
