"""SmartScan codec: round trips, the documented layout, and clear errors on bad bytes."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.fbg import codec
from devices.fbg.codec import FbgPacketError

U32 = st.integers(0, 2**32 - 1)


@st.composite
def datagrams(draw: st.DrawFn) -> codec.PeakDatagram:
    channels = draw(st.integers(1, 15))
    gratings = draw(st.integers(1, 16))
    scans = draw(st.integers(1, codec.max_scans_per_datagram(channels, gratings)))
    codes = draw(st.lists(st.integers(0, 0xFFFF), min_size=scans * channels * gratings,
                          max_size=scans * channels * gratings))
    return codec.PeakDatagram(
        frame_count=draw(U32), timestamp_h=draw(U32), timestamp_l=draw(U32),
        time_code_h=draw(U32), interval_us=draw(st.integers(0, 0xFFFF)),
        codes=np.array(codes, dtype=np.uint16).reshape(scans, channels, gratings),
        min_channel=draw(st.integers(0, 0xFFFF)), max_channel=draw(st.integers(0, 0xFFFF)),
        min_wave_freq=draw(U32))


@given(datagrams())
@settings(max_examples=150, deadline=None)
def test_peak_datagram_round_trip(d: codec.PeakDatagram) -> None:
    data = codec.encode_peak_datagram(d)
    assert len(data) <= codec.MTU_BYTES
    back = codec.decode_peak_datagram(data)
    assert (back.frame_count, back.timestamp_h, back.timestamp_l, back.time_code_h,
            back.interval_us, back.min_channel, back.max_channel, back.min_wave_freq) == (
        d.frame_count, d.timestamp_h, d.timestamp_l, d.time_code_h, d.interval_us,
        d.min_channel, d.max_channel, d.min_wave_freq)
    np.testing.assert_array_equal(back.codes, d.codes)
    assert codec.encode_peak_datagram(back) == data


def test_header_layout_matches_the_documented_offsets() -> None:
    codes = np.arange(1, 1 + 11 * 4 * 16, dtype=np.uint16).reshape(11, 4, 16)
    d = codec.PeakDatagram(7, 1_700_000_000, 0x80000000, 1_700_000_001, 200, codes)
    data = codec.encode_peak_datagram(d)
    assert len(data) == 1444  # 4 ch x 16 gratings: F = 11 (protocols.md §2c)
    assert struct.unpack_from(">H", data, 0)[0] == 1442  # usFrameSize = total - 2
    assert data[2] == 9 and data[3] == 0x04  # 16 gratings -> nibble 0, 4 channels
    assert struct.unpack_from(">IIII", data, 4) == (7, 1_700_000_000, 0x80000000, 1_700_000_001)
    assert struct.unpack_from(">H", data, 20)[0] == 200
    # channel-major inside a scan: scan 0, channel 1, grating 0 is the 17th code
    assert struct.unpack_from(">H", data, 36 + 2 * 16)[0] == 17
    back = codec.decode_peak_datagram(data)
    assert back.timestamp_s == pytest.approx(1_700_000_000.5)
    np.testing.assert_allclose(back.scan_times_s() - back.timestamp_s, np.arange(11) * 200e-6,
                               atol=1e-6)  # float64 at 1.7e9 s resolves ~0.24 µs


def test_wavelength_code_mapping() -> None:
    # protocols.md: lcn = code/128, f = lcn*12.5 + 191125 GHz, λ = c/f; 1550 nm ~ code 23444
    assert int(codec.wavelengths_to_codes(1550.0)) == 23444
    lam = float(codec.codes_to_wavelengths_nm(23444))
    assert lam == pytest.approx(299792458.0 / (23444 / 128 * 12.5 + 191125.0))
    assert np.isnan(codec.codes_to_wavelengths_nm(0))
    assert abs(codec.LAMBDA_MIN_NM - 1517.745) < 1e-3
    assert abs(codec.LAMBDA_MAX_NM - 1568.567) < 1e-3
    assert codec.code_resolution_nm(1550.0) == pytest.approx(0.78e-3, abs=0.01e-3)
    # outside the code range, or NaN: no peak
    np.testing.assert_array_equal(codec.wavelengths_to_codes([1500.0, 1600.0, np.nan]), [0, 0, 0])


@given(st.floats(codec.LAMBDA_MIN_NM + 1e-3, codec.LAMBDA_MAX_NM - 1e-3))
def test_wavelength_quantisation_within_half_a_code(lam: float) -> None:
    back = float(codec.codes_to_wavelengths_nm(codec.wavelengths_to_codes(lam)))
    assert abs(back - lam) <= 0.5 * codec.code_resolution_nm(lam) * 1.01


@given(st.floats(0, 2**32 - 1, allow_nan=False))
def test_timestamp_split_join(t: float) -> None:
    h, low = codec.split_timestamp(t)
    assert 0 <= low < 2**32
    assert codec.join_timestamp(h, low) == pytest.approx(t, abs=1e-6)


@given(st.binary(max_size=1600))
@settings(max_examples=300)
def test_random_bytes_decode_or_raise_a_named_error(data: bytes) -> None:
    for decode in (codec.decode_peak_datagram, codec.decode_maintenance):
        try:
            decode(data)
        except FbgPacketError as exc:
            assert "SmartScan" in str(exc) and exc.field


@given(datagrams(), st.data())
@settings(max_examples=100, deadline=None)
def test_truncated_datagrams_raise_naming_the_field(d: codec.PeakDatagram, data: st.DataObject
                                                   ) -> None:
    raw = codec.encode_peak_datagram(d)
    cut = data.draw(st.integers(0, len(raw) - 1))
    with pytest.raises(FbgPacketError) as err:
        codec.decode_peak_datagram(raw[:cut])
    assert err.value.packet == "peak datagram"
    assert err.value.field in ("header", "usFrameSize")


def test_bad_header_fields_are_named() -> None:
    good = codec.encode_peak_datagram(
        codec.PeakDatagram(0, 0, 0, 0, 1000, np.ones((2, 1, 16), dtype=np.uint16)))
    with pytest.raises(FbgPacketError, match="ucHdrSizex4"):
        codec.decode_peak_datagram(good[:2] + b"\x08" + good[3:])
    with pytest.raises(FbgPacketError, match="ucFrameFormat"):
        codec.decode_peak_datagram(good[:3] + b"\x00" + good[4:])
    with pytest.raises(FbgPacketError, match="payload"):  # 3 channels: 64 bytes is not 96*k
        codec.decode_peak_datagram(good[:3] + b"\x03" + good[4:])
    with pytest.raises(FbgPacketError, match="usFrameSize"):
        codec.decode_peak_datagram(good + b"\x00\x00")
    with pytest.raises(FbgPacketError, match="over the 1464-byte limit"):
        codec.encode_peak_datagram(
            codec.PeakDatagram(0, 0, 0, 0, 1000, np.ones((45, 1, 16), dtype=np.uint16)))


# ------------------------------------------------------------------- maintenance


records = st.builds(
    codec.Record,
    st.integers(1, 254).filter(lambda c: c not in codec.RECORD_LENGTHS),
    st.binary(max_size=12))


@given(st.integers(0, 255), st.lists(records, max_size=8))
def test_maintenance_round_trip(state: int, recs: list[codec.Record]) -> None:
    msg = codec.MaintenanceMessage(state, tuple(recs))
    data = codec.encode_maintenance(msg)
    assert data[:4] == b"\xaa\x55\xe0\x0e" and data[-1] == 0xFF
    assert (len(data) - 6) % 4 == 0
    assert codec.decode_maintenance(data) == msg


def test_maintenance_example_from_the_client_source() -> None:
    # protocols.md §2c: channel format 4x16, TX rate 25, start channel, scan speed, operational
    raw = bytes.fromhex("aa55e00e0000" "05024104" "04020019" "08020000" "09028190" "010102" "ff")
    msg = codec.decode_maintenance(raw)
    fmt = msg.find(codec.CMD_SET_CH_FORMAT)
    assert fmt is not None and codec.decode_channel_format(fmt.u16()) == (4, 16)
    rate = msg.find(codec.CMD_SET_CONT_RATE)
    assert rate is not None and rate.u16() == 25
    speed = msg.find(codec.CMD_SET_SCAN_SPEED)
    assert speed is not None and codec.decode_scan_time_us(speed.u16()) == 400
    state = msg.find(codec.CMD_SET_STATE)
    assert state is not None and state.u8() == codec.STATE_OPERATIONAL
    assert codec.encode_maintenance(msg) == raw


def test_scan_speed_codes() -> None:
    assert codec.decode_scan_time_us(0x8190) == 400  # mode 1: 400 steps x 1 µs
    assert codec.decode_scan_time_us(0x001A) == 1000  # mode 0: 100 steps x 10 µs
    for us in (200, 250, 400, 1000, 2000, 10000):
        assert codec.decode_scan_time_us(codec.encode_scan_time_us(us)) == us
    with pytest.raises(FbgPacketError, match="scan speed"):
        codec.encode_scan_time_us(1013)


def test_bad_maintenance_messages_are_named() -> None:
    with pytest.raises(FbgPacketError, match="ulCodeStamp"):
        codec.decode_maintenance(b"\xaa\x55\xe0\x0f\x00\x00\x00\xff" + b"\x00" * 2)
    with pytest.raises(FbgPacketError, match="padding"):
        codec.decode_maintenance(b"\xaa\x55\xe0\x0e\x00\x00\x01\x01\x02\x00\xff")
    with pytest.raises(FbgPacketError, match=r"record\[0\].len"):
        codec.decode_maintenance(b"\xaa\x55\xe0\x0e\x00\x00\x01\x02\x02\x00\x00\x00\x00\xff")
    with pytest.raises(FbgPacketError, match="terminator"):
        codec.decode_maintenance(b"\xaa\x55\xe0\x0e\x00\x00\x00\x00\x00\x00")
    with pytest.raises(FbgPacketError, match="header"):
        codec.decode_maintenance(b"\xaa\x55")


def test_nearest_scan_time() -> None:
    assert codec.nearest_scan_time_us(200) == 200
    assert codec.nearest_scan_time_us(1e6 / 1500) == 666  # 333 steps x 2 µs
    assert codec.nearest_scan_time_us(1e6 / 39.2) == 25500  # 510 x 50 µs
    for us in (200, 333, 666, 1000, 25550):
        t = codec.nearest_scan_time_us(us)
        assert codec.decode_scan_time_us(codec.encode_scan_time_us(t)) == t
