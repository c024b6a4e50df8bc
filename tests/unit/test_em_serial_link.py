"""SerialLink (pyserial URLs) and the EM disturbance/garbage handling of the driver side."""

from __future__ import annotations

import contextlib
import os
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.em_tracker import codec
from devices.em_tracker.driver import AuroraSession
from devices.em_tracker.nodes import windows_from
from hil.errors import LinkError
from hil.links.base import parse_link_address
from hil.links.serial import SerialLink, pyserial_url
from hil.scenario.model import Disturbance


def test_pyserial_url_mapping() -> None:
    assert pyserial_url("serial:///dev/pts/7") == "/dev/pts/7"
    assert pyserial_url("serial:///dev/ttyUSB0?baudrate=115200") == "/dev/ttyUSB0"
    assert pyserial_url("socket://127.0.0.1:8765") == "socket://127.0.0.1:8765"
    with pytest.raises(LinkError):
        pyserial_url("serial://")


def test_serial_link_on_a_pty_both_ways() -> None:
    master, slave = os.openpty()
    try:
        link = SerialLink(parse_link_address(f"serial://{os.ttyname(slave)}?baudrate=115200"),
                          lambda fn: fn())
        try:
            got = bytearray()
            link.set_receiver(got.extend)
            os.write(master, b"OKAYA896\r")
            deadline = time.monotonic() + 10.0  # polled: a few ms here
            while len(got) < 9 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert bytes(got) == b"OKAYA896\r"
            link.send(b"INIT:E3A5\r")
            assert os.read(master, 64) == b"INIT:E3A5\r"
            link.control(baudrate=9600)
            assert link.port.baudrate == 9600 and link.bytes_sent == 10
        finally:
            link.close()
    finally:
        os.close(master)
        os.close(slave)


def test_serial_link_bad_address_is_a_link_error() -> None:
    with pytest.raises(LinkError, match="cannot open"):
        SerialLink(parse_link_address("serial:///dev/does-not-exist"), lambda fn: fn())
    with pytest.raises(LinkError, match="baudrate"):
        SerialLink(parse_link_address("serial:///dev/null?baudrate=fast"), lambda fn: fn())


def test_windows_from_scenario_disturbances() -> None:
    ws = windows_from({"em_unplug": [Disturbance("em_unplug", 1.0, 2.0, {"port": 1})],
                       "em_out_of_volume": [Disturbance("em_out_of_volume", 3.0)],
                       "occlusion": [Disturbance("occlusion", 0.0, 1.0)]})
    assert [(w.kind, w.start_s, w.end_s, w.port) for w in ws] == [
        ("em_out_of_volume", 3.0, float("inf"), 0), ("em_unplug", 1.0, 2.0, 1)]
    with pytest.raises(ValueError, match=r"'em_unplug' \(start_s = 1.0\): unknown parameter "
                       r"'prt'; known: port"):
        windows_from({"em_unplug": [Disturbance("em_unplug", 1.0, 2.0, {"prt": 1})]})


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=100), st.booleans())
def test_driver_session_survives_garbage(data: bytes, binary: bool) -> None:
    s = AuroraSession(use_tx=not binary)
    s._queue.clear()
    s.tracking = True
    s.handles = [0x0A]
    req = s.next_request()
    assert req is not None and req.binary == binary
    try:
        s.on_reply(data)
    except codec.NdiProtocolError:
        assert s.stats.replies == 1
    garbage_text = codec.text_reply("".join(chr(b % 95 + 32) for b in data))
    s2 = AuroraSession(use_tx=True)
    s2._queue.clear()
    s2.tracking = True
    s2.next_request()
    with contextlib.suppress(codec.NdiProtocolError):
        s2.on_reply(garbage_text)  # CRC-valid text that is not a TX reply
    assert s2.stats.replies == 1 and s2.stats.reply_crc_errors == 0
