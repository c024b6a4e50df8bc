"""Smart Fibres SmartScan UDP bytes: continuous peak-data datagrams and maintenance messages.

No I/O here. Layout (research/protocols.md §2c, from the PhotoNext SmartScan client), all
big-endian:

Continuous peak data (host port 30002), 36-byte header then payload, at most 1464 bytes::

    0  u16 usFrameSize      total bytes - 2
    2  u8  ucHdrSizex4      header bytes / 4 = 9
    3  u8  ucFrameFormat    (gratings << 4) | channels; gratings nibble 0 means 16
    4  u32 ulFrameCount     incremented once per datagram
    8  u32 ulTimeStampH     UTC seconds of the first scan
    12 u32 ulTimeStampL     fraction of a second, 2^-32 s (0x80000000 = 0.5 s)
    16 u32 ulTimeCodeH      UTC seconds at transmission
    20 u16 usTimeInterval   microseconds between the scans of the datagram
    22 u16 spare
    24 u16 usMinChannel     (meaning not documented; we send 0)
    26 u16 usMaxChannel     (we send channels - 1)
    28 u32 ulMinWaveFreq    (units not documented; we send 0)
    32 u32 spare
    36 F scans x channels x gratings x u16 peak code, channel-major inside a scan

Scan f was taken at ``H + L / 2^32 + f * usTimeInterval µs``. Peak code -> wavelength:
``f_GHz = code / 128 * 12.5 + 191125``, ``λ_nm = 299792458 / f_GHz``; code 0 = no peak.
One code step is ~0.78 pm at 1550 nm; codes span about 1517.7-1568.6 nm.

Maintenance (interrogator port 30070): ``AA 55 E0 0E`` cookie, u8 spare, u8 state, then TLV
records ``[cmd u8][len u8][data]``, zero padding so that (length - 6) is a multiple of 4 once
the ``FF`` terminator is added. Return records use cmd + 128.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil.errors import HilError

FloatArray = NDArray[np.float64]
CodeArray = NDArray[np.uint16]


class FbgPacketError(HilError):
    """Bytes that are not a valid SmartScan datagram or maintenance message."""

    def __init__(self, packet: str, field_name: str, problem: str) -> None:
        self.packet = packet
        self.field = field_name
        super().__init__(f"SmartScan {packet}: field {field_name}: {problem}")


# ------------------------------------------------------------------------- constants

MTU_BYTES = 1464
HEADER = struct.Struct(">HBBIIIIHHHHII")
HEADER_BYTES = HEADER.size  # 36
HEADER_SIZE_X4 = 9
DATA_PORT = 30002
MAINTENANCE_PORT = 30070

SPEED_OF_LIGHT_M_S = 299792458.0
LASER_CHANNEL_MULT = 128.0
CH0_FREQ_GHZ = 191125.0
SMARTSCAN_40_MULT_GHZ = 12.5
#: Wavelength of the largest code (65535) and of code 1, nm.
LAMBDA_MIN_NM = SPEED_OF_LIGHT_M_S / (65535 / LASER_CHANNEL_MULT * SMARTSCAN_40_MULT_GHZ
                                      + CH0_FREQ_GHZ)
LAMBDA_MAX_NM = SPEED_OF_LIGHT_M_S / (1 / LASER_CHANNEL_MULT * SMARTSCAN_40_MULT_GHZ
                                      + CH0_FREQ_GHZ)
FRAC_PER_S = 2**32

MAINT_COOKIE = 0xAA55E00E
MAINT_HEADER = struct.Struct(">IBB")
MAINT_HEADER_BYTES = MAINT_HEADER.size  # 6
MAINT_MAX_BYTES = MAINT_HEADER_BYTES + 1023
MAINT_TERMINATOR = 0xFF

STATE_NO_CHANGE, STATE_STANDBY, STATE_OPERATIONAL, STATE_MAINTENANCE, STATE_TEST = 0, 1, 2, 3, 4
STATE_NAMES = {0: "no change", 1: "standby", 2: "operational", 3: "maintenance", 4: "test"}

CMD_SET_STATE = 1
CMD_SET_DEMO = 2
CMD_SET_SCAN_RATE = 3  # raw-scan data rate
CMD_SET_CONT_RATE = 4  # continuous TX rate: transmit every N-th scan
CMD_SET_CH_FORMAT = 5  # bit 15 CPU, bit 14 DSP, bits 8..4 gratings, bits 3..0 channels
CMD_SET_SCAN_SPEED = 9  # scan time code
RET = 128
CMD_RET_STATE = RET + CMD_SET_STATE  # 129
CMD_RET_CONT_RATE = RET + CMD_SET_CONT_RATE  # 132 ("data code TX")
CMD_RET_CH_FORMAT = RET + CMD_SET_CH_FORMAT  # 133
CMD_RET_SCAN_CODE = 137
CMD_RET_SW_VERSION = 140
CMD_RET_SERIAL = 222
#: Data lengths of the records we interpret (others are kept opaque).
RECORD_LENGTHS = {CMD_SET_STATE: 1, CMD_SET_DEMO: 1, CMD_SET_SCAN_RATE: 2, CMD_SET_CONT_RATE: 2,
                  CMD_SET_CH_FORMAT: 2, CMD_SET_SCAN_SPEED: 2, CMD_RET_STATE: 1,
                  CMD_RET_CONT_RATE: 2, CMD_RET_CH_FORMAT: 2, CMD_RET_SCAN_CODE: 2,
                  CMD_RET_SW_VERSION: 2, CMD_RET_SERIAL: 4}
_CYCLE_STEP_US = (1, 2, 5, 10, 20, 50)
_MODE0_STEPS = (400, 200, 100, 50)


# ------------------------------------------------------------------------- wavelengths


def codes_to_wavelengths_nm(codes: ArrayLike) -> FloatArray:
    """Peak codes (any shape, u16) -> wavelengths nm; code 0 -> NaN (no peak)."""
    c = np.asarray(codes, dtype=np.float64)
    freq_ghz = c / LASER_CHANNEL_MULT * SMARTSCAN_40_MULT_GHZ + CH0_FREQ_GHZ
    lam = SPEED_OF_LIGHT_M_S / freq_ghz
    return np.where(c == 0, np.nan, lam)


def wavelengths_to_codes(wavelengths_nm: ArrayLike) -> CodeArray:
    """Wavelengths nm -> nearest peak codes; NaN or outside 1..65535 -> 0 (no peak)."""
    lam = np.asarray(wavelengths_nm, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        code = np.rint((SPEED_OF_LIGHT_M_S / lam - CH0_FREQ_GHZ) / SMARTSCAN_40_MULT_GHZ
                       * LASER_CHANNEL_MULT)
    ok = np.isfinite(code) & (code >= 1) & (code <= 65535)
    return np.where(ok, code, 0).astype(np.uint16)


def code_resolution_nm(wavelength_nm: float) -> float:
    """Wavelength step of one code at ``wavelength_nm`` (~0.78 pm at 1550 nm)."""
    return wavelength_nm**2 * (SMARTSCAN_40_MULT_GHZ / LASER_CHANNEL_MULT) / SPEED_OF_LIGHT_M_S


def split_timestamp(t_s: float) -> tuple[int, int]:
    """Seconds -> (ulTimeStampH, ulTimeStampL): whole seconds (mod 2^32) and 2^-32 fraction."""
    if not math.isfinite(t_s) or t_s < 0:
        raise FbgPacketError("peak datagram", "ulTimeStampH", f"time must be >= 0 s, got {t_s}")
    whole = math.floor(t_s)
    frac = round((t_s - whole) * FRAC_PER_S)
    if frac >= FRAC_PER_S:
        whole, frac = whole + 1, 0
    return whole % 2**32, frac


def join_timestamp(high: int, low: int) -> float:
    """(ulTimeStampH, ulTimeStampL) -> seconds."""
    return high + low / FRAC_PER_S


# ------------------------------------------------------------------------- peak datagram


def max_scans_per_datagram(channels: int, gratings: int) -> int:
    """F = floor((1464 - 36) / (2 * channels * gratings)) (PhotoNext client rule)."""
    return (MTU_BYTES - HEADER_BYTES) // (2 * channels * gratings)


@dataclass(frozen=True, eq=False)
class PeakDatagram:
    """One continuous-data datagram: ``codes`` (scans, channels, gratings) u16 peak codes."""

    frame_count: int
    timestamp_h: int
    timestamp_l: int
    time_code_h: int
    interval_us: int
    codes: CodeArray
    min_channel: int = 0
    max_channel: int = -1  # -1: channels - 1
    min_wave_freq: int = 0

    @property
    def scans(self) -> int:
        return int(self.codes.shape[0])

    @property
    def channels(self) -> int:
        return int(self.codes.shape[1])

    @property
    def gratings(self) -> int:
        return int(self.codes.shape[2])

    @property
    def timestamp_s(self) -> float:
        """Time of the first scan, s."""
        return join_timestamp(self.timestamp_h, self.timestamp_l)

    def scan_times_s(self) -> FloatArray:
        """Time of each scan (scans,) s: first scan + f * interval."""
        return self.timestamp_s + np.arange(self.scans) * (self.interval_us * 1e-6)

    def wavelengths_nm(self) -> FloatArray:
        """(scans, channels, gratings) nm, NaN for no peak."""
        return codes_to_wavelengths_nm(self.codes)


def _u(value: int, bits: int, packet: str, name: str) -> int:
    if not 0 <= int(value) < 2**bits:
        raise FbgPacketError(packet, name, f"must fit u{bits}, got {value}")
    return int(value)


def encode_peak_datagram(d: PeakDatagram) -> bytes:
    """PeakDatagram -> bytes (<= 1464). Raises FbgPacketError for values that do not fit."""
    pkt = "peak datagram"
    codes = np.asarray(d.codes)
    if codes.ndim != 3 or min(codes.shape) < 1:
        raise FbgPacketError(pkt, "payload", f"codes must be (scans, channels, gratings) with "
                             f"every size >= 1, got shape {codes.shape}")
    f, ch, gr = codes.shape
    if ch > 15:
        raise FbgPacketError(pkt, "ucFrameFormat", f"channels must be 1..15, got {ch}")
    if gr > 16:
        raise FbgPacketError(pkt, "ucFrameFormat", f"gratings must be 1..16, got {gr}")
    total = HEADER_BYTES + 2 * f * ch * gr
    if total > MTU_BYTES:
        top = max_scans_per_datagram(ch, gr)
        raise FbgPacketError(pkt, "usFrameSize", f"{f} scans of {ch}x{gr} make {total} bytes, "
                             f"over the {MTU_BYTES}-byte limit (max {top} scans)")
    if codes.dtype.kind not in "ui" or codes.min() < 0 or codes.max() > 0xFFFF:
        raise FbgPacketError(pkt, "payload", "peak codes must be integers in 0..65535")
    max_ch = ch - 1 if d.max_channel < 0 else d.max_channel
    header = HEADER.pack(
        total - 2, HEADER_SIZE_X4, ((gr & 0x0F) << 4) | ch,
        _u(d.frame_count, 32, pkt, "ulFrameCount"), _u(d.timestamp_h, 32, pkt, "ulTimeStampH"),
        _u(d.timestamp_l, 32, pkt, "ulTimeStampL"), _u(d.time_code_h, 32, pkt, "ulTimeCodeH"),
        _u(d.interval_us, 16, pkt, "usTimeInterval"), 0, _u(d.min_channel, 16, pkt,
                                                              "usMinChannel"),
        _u(max_ch, 16, pkt, "usMaxChannel"), _u(d.min_wave_freq, 32, pkt, "ulMinWaveFreq"), 0)
    return header + codes.astype(">u2").tobytes()


def decode_peak_datagram(data: bytes) -> PeakDatagram:
    """Bytes -> PeakDatagram. Any F >= 1 whole scans is accepted (the PhotoNext client insists
    on the maximum F); raises FbgPacketError naming the field otherwise."""
    pkt = "peak datagram"
    n = len(data)
    if n < HEADER_BYTES:
        raise FbgPacketError(pkt, "header", f"truncated: {n} bytes, expected at least "
                             f"{HEADER_BYTES}")
    if n > MTU_BYTES:
        raise FbgPacketError(pkt, "usFrameSize", f"{n} bytes is over the {MTU_BYTES}-byte limit")
    (size, hdr4, fmt, count, ts_h, ts_l, tc_h, interval, _spare, min_ch, max_ch, min_freq,
     _spare2) = HEADER.unpack_from(data)
    if size != n - 2:
        raise FbgPacketError(pkt, "usFrameSize", f"says {size} (+2 = {size + 2} bytes) but the "
                             f"datagram has {n} bytes (truncated or padded?)")
    if hdr4 != HEADER_SIZE_X4:
        raise FbgPacketError(pkt, "ucHdrSizex4", f"expected {HEADER_SIZE_X4} (36-byte header), "
                             f"got {hdr4}")
    channels = fmt & 0x0F
    gratings = (fmt >> 4) or 16
    if channels == 0:
        raise FbgPacketError(pkt, "ucFrameFormat", f"0x{fmt:02x} has 0 channels")
    scan_bytes = 2 * channels * gratings
    payload = n - HEADER_BYTES
    if payload == 0 or payload % scan_bytes:
        raise FbgPacketError(pkt, "payload", f"{payload} bytes is not a whole number (>= 1) of "
                             f"{channels}x{gratings} scans of {scan_bytes} bytes")
    scans = payload // scan_bytes
    codes = np.frombuffer(data, dtype=">u2", offset=HEADER_BYTES).astype(np.uint16)
    codes = codes.reshape(scans, channels, gratings)
    codes.setflags(write=False)
    return PeakDatagram(count, ts_h, ts_l, tc_h, interval, codes, min_ch, max_ch, min_freq)


def looks_like_maintenance(data: bytes) -> bool:
    """True when ``data`` starts with the maintenance cookie AA 55 E0 0E.

    A peak datagram starts with usFrameSize <= 1462 (0x05B6), so the two never collide.
    """
    return len(data) >= 4 and data[:4] == b"\xaa\x55\xe0\x0e"


# ------------------------------------------------------------------------- maintenance


@dataclass(frozen=True)
class Record:
    """One maintenance TLV record: command code and its data bytes."""

    cmd: int
    data: bytes = b""

    def u8(self) -> int:
        return self.data[0]

    def u16(self) -> int:
        return int.from_bytes(self.data[:2], "big")

    def u32(self) -> int:
        return int.from_bytes(self.data[:4], "big")


@dataclass(frozen=True)
class MaintenanceMessage:
    """A maintenance message: header ``state`` (0 = no change) and TLV ``records``."""

    state: int = STATE_NO_CHANGE
    records: tuple[Record, ...] = field(default_factory=tuple)

    def find(self, cmd: int) -> Record | None:
        """The last record with command ``cmd`` (None if absent)."""
        hits = [r for r in self.records if r.cmd == cmd]
        return hits[-1] if hits else None


def encode_maintenance(msg: MaintenanceMessage) -> bytes:
    """MaintenanceMessage -> bytes: header, records, zero padding, FF terminator."""
    pkt = "maintenance message"
    out = bytearray(MAINT_HEADER.pack(MAINT_COOKIE, 0, _u(msg.state, 8, pkt, "ucState")))
    for i, rec in enumerate(msg.records):
        _u(rec.cmd, 8, pkt, f"record[{i}].cmd")
        if rec.cmd in (0, MAINT_TERMINATOR):
            raise FbgPacketError(pkt, f"record[{i}].cmd", "0x00 and 0xFF are padding/terminator")
        if len(rec.data) > 255:
            raise FbgPacketError(pkt, f"record[{i}].len", f"at most 255 bytes, got "
                                 f"{len(rec.data)}")
        out += bytes((rec.cmd, len(rec.data))) + rec.data
    pad = 4 - ((len(out) - MAINT_HEADER_BYTES) % 4)
    out += b"\x00" * (pad - 1) + bytes((MAINT_TERMINATOR,))
    if len(out) > MAINT_MAX_BYTES:
        raise FbgPacketError(pkt, "length", f"{len(out)} bytes, over {MAINT_MAX_BYTES}")
    return bytes(out)


def decode_maintenance(data: bytes) -> MaintenanceMessage:
    """Bytes -> MaintenanceMessage; raises FbgPacketError naming the field on bad input."""
    pkt = "maintenance message"
    n = len(data)
    if n < MAINT_HEADER_BYTES + 1:
        raise FbgPacketError(pkt, "header", f"truncated: {n} bytes, expected at least "
                             f"{MAINT_HEADER_BYTES + 1} (header + FF terminator)")
    if n > MAINT_MAX_BYTES:
        raise FbgPacketError(pkt, "length", f"{n} bytes, over {MAINT_MAX_BYTES}")
    cookie, _spare, state = MAINT_HEADER.unpack_from(data)
    if cookie != MAINT_COOKIE:
        raise FbgPacketError(pkt, "ulCodeStamp", f"expected 0x{MAINT_COOKIE:08X}, got "
                             f"0x{cookie:08X}")
    if (n - MAINT_HEADER_BYTES) % 4:
        raise FbgPacketError(pkt, "padding", f"length - 6 = {n - MAINT_HEADER_BYTES} is not a "
                             "multiple of 4 (32-bit alignment)")
    records: list[Record] = []
    i = MAINT_HEADER_BYTES
    while True:
        if i >= n:
            raise FbgPacketError(pkt, "terminator", "no FF terminator before the end")
        cmd = data[i]
        if cmd == MAINT_TERMINATOR:
            if any(data[i + 1:]):
                raise FbgPacketError(pkt, "terminator", f"non-zero bytes after FF at {i}")
            break
        if cmd == 0:  # zero padding
            i += 1
            continue
        if i + 1 >= n:
            raise FbgPacketError(pkt, f"record[{len(records)}].len", f"cmd {cmd} truncated")
        length = data[i + 1]
        if i + 2 + length > n:
            raise FbgPacketError(pkt, f"record[{len(records)}].data", f"cmd {cmd} says {length} "
                                 f"bytes, only {n - i - 2} left")
        want = RECORD_LENGTHS.get(cmd)
        if want is not None and length != want:
            raise FbgPacketError(pkt, f"record[{len(records)}].len", f"cmd {cmd} needs {want} "
                                 f"data bytes, got {length}")
        records.append(Record(cmd, bytes(data[i + 2:i + 2 + length])))
        i += 2 + length
    return MaintenanceMessage(state, tuple(records))


# ------------------------------------------------------------- maintenance helpers


def state_record(state: int) -> Record:
    """cmd 1: go to ``state`` (1 standby, 2 operational, 3 maintenance, 4 test)."""
    if state not in (1, 2, 3, 4):
        raise FbgPacketError("maintenance message", "state", f"expected 1..4, got {state}")
    return Record(CMD_SET_STATE, bytes((state,)))


def cont_rate_record(every_n_scans: int) -> Record:
    """cmd 4: continuous TX rate, transmit every N-th scan (N >= 1)."""
    if not 1 <= every_n_scans <= 0xFFFF:
        raise FbgPacketError("maintenance message", "continuous TX rate",
                             f"expected 1..65535 scans, got {every_n_scans}")
    return Record(CMD_SET_CONT_RATE, every_n_scans.to_bytes(2, "big"))


def encode_channel_format(channels: int, gratings: int, cpu: bool = True, dsp: bool = True) -> int:
    """Channel format word: bit 15 CPU, bit 14 DSP, bits 8..4 gratings, bits 3..0 channels."""
    if not (1 <= channels <= 15 and 1 <= gratings <= 31):
        raise FbgPacketError("maintenance message", "channel format",
                             f"channels 1..15 and gratings 1..31, got {channels}, {gratings}")
    return (int(cpu) << 15) | (int(dsp) << 14) | (gratings << 4) | channels


def decode_channel_format(word: int) -> tuple[int, int]:
    """Channel format word -> (channels, gratings)."""
    return word & 0x000F, (word & 0x01F0) >> 4


def channel_format_record(channels: int, gratings: int) -> Record:
    """cmd 5: channel format."""
    return Record(CMD_SET_CH_FORMAT, encode_channel_format(channels, gratings).to_bytes(2, "big"))


def decode_scan_time_us(code: int) -> int:
    """Scan speed code (cmd 9) -> scan time µs, as the PhotoNext emulator decodes it.

    Mode bit 15 = 0: steps {400, 200, 100, 50}[bits 2..0], cycle step bits 5..3;
    mode 1: steps = bits 8..0, cycle step bits 12..10; cycle steps {1, 2, 5, 10, 20, 50} µs.
    """
    if code & 0x8000:
        steps = code & 0x01FF
        cycle = (code & 0x1C00) >> 10
    else:
        step_code = code & 0x0007
        steps = _MODE0_STEPS[step_code] if step_code < 4 else 400
        cycle = (code & 0x0038) >> 3
    step_us = _CYCLE_STEP_US[cycle] if cycle < len(_CYCLE_STEP_US) else 1
    return steps * step_us


def encode_scan_time_us(scan_time_us: int) -> int:
    """Scan time µs -> mode-1 scan speed code (smallest cycle step that fits 9 bits)."""
    for cycle, step in enumerate(_CYCLE_STEP_US):
        if scan_time_us % step == 0 and 1 <= scan_time_us // step <= 0x01FF:
            return 0x8000 | (cycle << 10) | (scan_time_us // step)
    raise FbgPacketError("maintenance message", "scan speed",
                         f"{scan_time_us} µs is not steps (1..511) x {_CYCLE_STEP_US} µs")


def nearest_scan_time_us(scan_time_us: float) -> int:
    """The representable scan time (steps 1..511 x 1/2/5/10/20/50 µs) nearest to the request."""
    best = 0
    for step in _CYCLE_STEP_US:
        steps = min(max(round(scan_time_us / step), 1), 0x01FF)
        if abs(steps * step - scan_time_us) < abs(best - scan_time_us):
            best = steps * step
    return best


def scan_speed_record(scan_time_us: int) -> Record:
    """cmd 9: scan speed, i.e. the scan period (5 kHz = 200 µs)."""
    return Record(CMD_SET_SCAN_SPEED, encode_scan_time_us(scan_time_us).to_bytes(2, "big"))
