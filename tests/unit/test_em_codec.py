"""NDI Combined API codec: CRC vectors, command forms, BX/TX layouts, garbage never crashes."""

from __future__ import annotations

import contextlib
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.em_tracker import codec
from devices.em_tracker.codec import (
    HandleData,
    NdiCommandError,
    NdiProtocolError,
    NdiReplyCrcError,
    ReplyFramer,
    TrackingReply,
)
from devices.em_tracker.crc import crc16

# protocols.md §1.3 check vectors
CRC_VECTORS = {
    "123456789": 0xBB3D, "INIT:": 0xE3A5, "OKAY": 0xA896, "RESET": 0xBE6F, "VER:0": 0x65EE,
    "GETINFO:Features.Firmware.Version": 0x0492, "BX:0801": 0x00EC, "TX:0801": 0xC19B,
    "COMM:50000": 0x0048, "TSTART:": 0x5423, "TSTOP:": 0x2C14, "PHSR:02": 0xE17E,
    "BEEP:1": 0x8404, "ERROR01": 0x6BC2, "1": 0xD4C1,
}


@pytest.mark.parametrize(("text", "crc"), CRC_VECTORS.items())
def test_crc16_arc_vectors(text: str, crc: int) -> None:
    assert crc16(text.encode()) == crc


def test_crc_residue_is_zero() -> None:
    data = b"any bytes \x00\xff"
    assert crc16(data + struct.pack("<H", crc16(data))) == 0


def test_encode_command_matches_ndicapi_wire_log() -> None:
    assert codec.encode_command("INIT") == b"INIT:E3A5\r"
    assert codec.encode_command("BX", "0801") == b"BX:080100EC\r"
    assert codec.encode_command("COMM", "50000") == b"COMM:500000048\r"
    assert codec.encode_command("INIT", crc=False) == b"INIT \r"


def test_parse_both_forms_and_lowercase_hex() -> None:
    assert codec.parse_command(b"INIT:E3A5") == codec.Command("INIT", "", True)
    assert codec.parse_command(b"TSTART 80") == codec.Command("TSTART", "80", False)
    assert codec.parse_command(b"INIT ") == codec.Command("INIT", "", False)
    assert codec.parse_command(b"PINIT:0a0DEA") == codec.Command("PINIT", "0a", True)
    assert codec.parse_command(b"PINIT:0a0dea").args == "0a"  # CRC hex case-insensitive


@pytest.mark.parametrize(("line", "code"), [
    (b"INIT:E3A6", 0x04), (b"BX:0801", 0x04), (b"BX:08010XYZ", 0x04), (b"INIT;", 0x01),
    (b":" + b"%04X" % crc16(b":"), 0x01), (b":E3A5", 0x04), (b"\xffINIT", 0x01),
    (b"X" * 2000, 0x02),
])
def test_parse_errors_carry_ndi_codes(line: bytes, code: int) -> None:
    with pytest.raises(NdiCommandError) as info:
        codec.parse_command(line)
    assert info.value.code == code
    assert f"ERROR{code:02X}" in str(info.value)


def test_error_reply_bytes() -> None:
    assert codec.error_reply(1) == b"ERROR016BC2\r"
    assert codec.text_reply("OKAY") == b"OKAYA896\r"


def test_bx_example_from_protocols_md() -> None:
    reply = TrackingReply((HandleData(0x0A, "valid", (1.0, 0.0, 0.0, 0.0), (10.0, 20.0, -30.0),
                                      0.05, 0x31, 1234),), 0)
    raw = codec.encode_bx(reply)
    assert raw[:7].hex() == "c4a52d00304301"
    assert len(raw) == 6 + 45 + 2
    assert raw[-2:].hex() == "2f9e"
    back = codec.decode_bx(raw)
    h = back.handles[0]
    assert (h.handle, h.status, h.port_status, h.frame_number) == (0x0A, "valid", 0x31, 1234)
    assert h.position_mm == (10.0, 20.0, -30.0)


def test_bx_missing_handle_is_13_bytes() -> None:
    raw = codec.encode_bx(TrackingReply((HandleData(0x0A, "missing", port_status=0x71),), 0))
    assert struct.unpack_from("<H", raw, 2)[0] == 13


def test_tx_example_from_protocols_md() -> None:
    reply = TrackingReply((HandleData(0x0A, "valid", (1.0, 0.0, 0.0, 0.0), (10.0, 20.0, -30.0),
                                      0.05, 0x31, 1234),), 0)
    assert codec.encode_tx(reply) == (b"010A+10000+00000+00000+00000+001000+002000-003000+00500"
                                      b"00000031000004D2\n0000567C\r")


def test_tx_missing_and_unoccupied_round_trip() -> None:
    reply = TrackingReply((HandleData(0x0A, "missing", port_status=0x71, frame_number=7),
                           HandleData(0x0B, "unoccupied", frame_number=7),
                           HandleData(0x0C, "disabled")), 0x0080)
    text = codec.decode_text_reply(codec.encode_tx(reply))
    assert "0AMISSING00000071" in text and "0BUNOCCUPIED" in text
    assert codec.decode_tx(text) == reply


def test_bad_reply_crc_is_detected() -> None:
    with pytest.raises(NdiReplyCrcError):
        codec.decode_text_reply(b"OKAYA897\r")
    raw = bytearray(codec.encode_bx(TrackingReply((), 0)))
    raw[-1] ^= 0xFF
    with pytest.raises(NdiReplyCrcError):
        codec.decode_bx(bytes(raw))


def test_phsr_round_trip_and_framer() -> None:
    assert codec.decode_phsr(codec.encode_phsr([(0x0A, 0x031), (0x0B, 0x001)])) == \
        [(0x0A, 0x031), (0x0B, 0x001)]
    f = ReplyFramer()
    bx = codec.encode_bx(TrackingReply((HandleData(0x0A, "valid", frame_number=13),), 0))
    f.feed(bx[:5])
    assert f.pop(binary=True) is None
    f.feed(bx[5:] + b"OKAYA896\r")
    assert f.pop(binary=True) == bx
    assert f.pop(binary=False) == b"OKAYA896\r"
    f.feed(b"ERROR0C")
    assert f.pop(binary=True) is None
    f.feed(b"1234\r")
    assert f.pop(binary=True) == b"ERROR0C1234\r"


finite = st.floats(-1e3, 1e3, allow_nan=False, width=32)
unit = st.floats(-1.0, 1.0, allow_nan=False, width=32)
handles = st.builds(
    HandleData,
    handle=st.integers(1, 255),
    status=st.sampled_from(["valid", "missing", "unoccupied", "disabled"]),
    quaternion_wxyz=st.tuples(unit, unit, unit, unit),
    position_mm=st.tuples(finite, finite, finite),
    error_mm=st.floats(0.0, 9.0, width=32),
    port_status=st.integers(0, 0xFFFFFFFF),
    frame_number=st.integers(0, 0xFFFFFFFF),
)


@settings(max_examples=150, deadline=None)
@given(st.lists(handles, max_size=6), st.integers(0, 0xFFFF))
def test_bx_round_trip(hs: list[HandleData], system: int) -> None:
    reply = TrackingReply(tuple(hs), system)
    back = codec.decode_bx(codec.encode_bx(reply))
    assert back.system_status == system
    for a, b in zip(hs, back.handles, strict=True):
        assert b.handle == a.handle
        if a.status == "valid":
            assert b == a
        elif a.status == "disabled":
            assert b.status == "disabled"
        else:  # BX has no "unoccupied": missing with the occupied bit cleared
            assert b.status == ("missing" if a.port_status & codec.PORT_OCCUPIED else "unoccupied")
            assert (b.port_status, b.frame_number) == (a.port_status, a.frame_number)


@settings(max_examples=150, deadline=None)
@given(st.lists(handles, max_size=6), st.integers(0, 0xFFFF))
def test_tx_round_trip_within_quantisation(hs: list[HandleData], system: int) -> None:
    reply = TrackingReply(tuple(hs), system)
    back = codec.decode_tx(codec.decode_text_reply(codec.encode_tx(reply)))
    assert back.system_status == system
    for a, b in zip(hs, back.handles, strict=True):
        assert (b.handle, b.status) == (a.handle, a.status)
        if a.status == "valid":
            assert max(abs(x - y) for x, y in zip(a.quaternion_wxyz, b.quaternion_wxyz,
                                                  strict=True)) <= 0.5e-4 + 1e-9
            assert max(abs(x - y) for x, y in zip(a.position_mm, b.position_mm,
                                                  strict=True)) <= 0.005 + 1e-6
        if a.status != "disabled":
            assert (b.port_status, b.frame_number) == (a.port_status, a.frame_number)


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_decoders_raise_only_protocol_errors(data: bytes) -> None:
    for fn in (codec.decode_bx, codec.decode_text_reply,
               lambda d: codec.decode_tx(d.decode("latin-1")),
               lambda d: codec.decode_phsr(d.decode("latin-1"))):
        with contextlib.suppress(NdiProtocolError):
            fn(data)
    f = ReplyFramer()
    f.feed(data)
    f.pop(binary=True)
    f.pop(binary=False)
