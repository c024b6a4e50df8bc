"""CANopen frame helpers: link framing, NMT, SDO, EMCY, heartbeat, PDO pack/unpack."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, CanFrameError, MappedObject, NmtCommand, NmtState
from hil.links.can import bytes_to_message, message_to_bytes

std_frames = st.builds(CanFrame, st.integers(0, 0x7FF), st.binary(max_size=8))
ext_frames = st.builds(CanFrame, st.integers(0, 0x1FFFFFFF), st.binary(max_size=8),
                       st.just(True))
rtr_frames = st.builds(CanFrame, st.integers(0, 0x7FF), st.just(b""), st.just(False),
                       st.just(True))


@given(st.one_of(std_frames, ext_frames, rtr_frames))
def test_link_framing_round_trip(frame: CanFrame) -> None:
    raw = codec.encode_frame(frame)
    assert len(raw) == 5 + len(frame.data)
    assert codec.decode_frame(raw) == frame
    # the python-can link frames through the same hil.links.can_frame: same bytes
    assert message_to_bytes(bytes_to_message(raw)) == raw


def test_link_framing_layout() -> None:
    assert codec.encode_frame(codec.sync_frame()) == bytes.fromhex("0000008000")
    assert codec.encode_frame(codec.nmt_frame(NmtCommand.START)) == bytes.fromhex("00000000020100")
    ext = CanFrame(0x1ABCDE, b"\x01", extended=True)
    assert codec.encode_frame(ext)[:4] == (0x8000_0000 | 0x1ABCDE).to_bytes(4, "big")


@pytest.mark.parametrize("raw, field", [
    (b"", "at least 5"),
    (bytes.fromhex("0000008009") + bytes(9), "dlc 9"),
    (bytes.fromhex("000000800201"), "dlc 2 but 1"),
    (bytes.fromhex("2000008000"), "reserved bit 29"),
    (bytes.fromhex("0000080000"), "11-bit id"),
])
def test_bad_link_frames_name_the_field(raw: bytes, field: str) -> None:
    with pytest.raises(CanFrameError, match=field):
        codec.decode_frame(raw)
    with pytest.raises(CanFrameError, match=field):  # the python-can link rejects it alike
        bytes_to_message(raw)


@given(st.binary(max_size=20))
def test_random_link_bytes_decode_or_clear_error(raw: bytes) -> None:
    try:
        frame = codec.decode_frame(raw)
    except CanFrameError as exc:
        assert "link CAN frame" in str(exc) or "CAN frame" in str(exc)
    else:
        assert codec.encode_frame(frame) == raw


def test_frame_rejects_bad_id_and_length() -> None:
    with pytest.raises(CanFrameError, match="11-bit"):
        CanFrame(0x800)
    with pytest.raises(CanFrameError, match="0..8"):
        CanFrame(0x181, bytes(9))


def test_nmt_and_heartbeat() -> None:
    assert codec.nmt_frame(NmtCommand.RESET_COMMUNICATION, 1).data == b"\x82\x01"
    assert codec.decode_nmt(b"\x01\x00") == (NmtCommand.START, 0)
    with pytest.raises(CanFrameError, match="command specifier 0x03"):
        codec.decode_nmt(b"\x03\x00")
    with pytest.raises(CanFrameError, match="dlc 1"):
        codec.decode_nmt(b"\x01")
    hb = codec.heartbeat_frame(5, NmtState.OPERATIONAL)
    assert (hb.can_id, hb.data) == (0x705, b"\x05")
    assert codec.decode_heartbeat(b"\x7f") is NmtState.PRE_OPERATIONAL
    with pytest.raises(CanFrameError, match="state 0x33"):
        codec.decode_heartbeat(b"\x33")


def test_sdo_expedited_bytes() -> None:
    # command bytes of protocols.md §3.1
    assert codec.sdo_download_request(0x1017, 0, b"\x64\x00")[0] == 0x2B
    assert codec.sdo_download_request(0x6060, 0, b"\x01")[0] == 0x2F
    assert codec.sdo_download_request(0x607A, 0, bytes(4))[0] == 0x23
    assert codec.sdo_upload_response(0x6041, 0, b"\x50\x06") == bytes.fromhex("4B41600050060000")
    assert codec.sdo_upload_request(0x6041, 0) == bytes.fromhex("4041600000000000")
    abort = codec.decode_sdo(codec.sdo_abort(0x2000, 0, codec.SdoAbort.NO_OBJECT))
    assert abort.command == 0x80 and codec.abort_code(abort) == 0x06020000
    resp = codec.decode_sdo(codec.sdo_upload_response(0x1017, 0, b"\x64\x00"))
    assert codec.expedited_payload(resp) == b"\x64\x00"
    with pytest.raises(CanFrameError, match="dlc 7"):
        codec.decode_sdo(bytes(7))
    with pytest.raises(CanFrameError, match="expected 1..4"):
        codec.sdo_download_request(0x1008, 0, bytes(5))


def test_emcy_layout() -> None:
    frame = codec.emcy_frame(2, codec.Emcy(0x8611, 0x21))
    assert frame.can_id == 0x82 and frame.data == bytes.fromhex("1186210000000000")
    assert codec.decode_emcy(frame.data) == codec.Emcy(0x8611, 0x21)
    with pytest.raises(CanFrameError, match="EMCY frame: dlc 2"):
        codec.decode_emcy(b"\x00\x00")


mappings = st.lists(st.tuples(st.sampled_from([8, 16, 32]), st.booleans()), min_size=1,
                    max_size=4).filter(lambda m: sum(b for b, _ in m) <= 64)


@given(mappings, st.data())
def test_pdo_pack_unpack_round_trip(spec: list[tuple[int, bool]], data: st.DataObject) -> None:
    mapping = tuple(MappedObject(0x6000 + i, 0, bits, signed)
                    for i, (bits, signed) in enumerate(spec))
    values = {}
    for m in mapping:
        lo, hi = (-(1 << (m.bits - 1)), (1 << (m.bits - 1)) - 1) if m.signed else \
            (0, (1 << m.bits) - 1)
        values[(m.index, 0)] = data.draw(st.integers(lo, hi))
    raw = codec.pack_pdo(mapping, values)
    assert len(raw) == codec.pdo_length_bytes(mapping)
    assert codec.unpack_pdo(mapping, raw) == values


def test_pdo_layout_and_short_pdo() -> None:
    mapping = (MappedObject(0x6041, 0, 16), MappedObject(0x6061, 0, 8, True))
    assert codec.pack_pdo(mapping, {(0x6041, 0): 0x0637, (0x6061, 0): 1}) == b"\x37\x06\x01"
    assert MappedObject.from_entry(0x60640020) == MappedObject(0x6064, 0, 32)
    with pytest.raises(CanFrameError, match="mapping needs 3 bytes"):
        codec.unpack_pdo(mapping, b"\x37\x06")
