"""NDI Combined API bytes as an Aurora speaks them (protocols.md §1.2-§1.8). No I/O here.

Commands (host -> device), both forms accepted:

* ``CMD:params`` + 4 hex CRC-16/ARC (over ``CMD:params``) + ``\\r``  (ndicapi, PLUS, sksurgery)
* ``CMD params\\r`` or ``CMD\\r`` with no CRC                       (sawNDITracker, NDI sample)

Replies (device -> host) always carry a CRC: text + 4 uppercase hex CRC + ``\\r``; BX replies
are binary (little-endian header ``C4 A5``, length, header CRC, body, body CRC).
Hex is parsed case-insensitively (scikit-surgerynditracker sends ``PINIT:0a0DEA``).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from devices.em_tracker.crc import crc16, crc16_hex
from hil.errors import HilError

CR = b"\r"
BX_START = b"\xc4\xa5"  # 0xA5C4 little-endian
MAX_COMMAND_BYTES = 1024  # longer lines get ERROR02 (PVWR is the longest real command, ~140 B)

# -- error codes (index of ndicapi ndiErrorString; protocols.md §1.2) -----------------------
ERR_INVALID_COMMAND = 0x01
ERR_TOO_LONG = 0x02
ERR_TOO_SHORT = 0x03
ERR_BAD_CRC = 0x04
ERR_COMM_PARAMS = 0x06
ERR_PARAM_COUNT = 0x07
ERR_BAD_HANDLE = 0x08
ERR_BAD_PRIORITY = 0x09
ERR_WRONG_MODE = 0x0C
ERR_NO_TOOL = 0x0D
ERR_NOT_INITIALISED = 0x0E
ERR_NOT_ENABLED = 0x0F
ERR_SYSTEM_NOT_INITIALISED = 0x10
ERR_PARAM_RANGE = 0x23
ERR_UNOCCUPIED = 0x2C

# -- reply options (ndicapi.h) --------------------------------------------------------------
OPT_XFORMS = 0x0001
OPT_NOT_NORMALLY_REPORTED = 0x0800  # "report all transformations" incl. out of volume
SUPPORTED_OPTIONS = OPT_XFORMS | OPT_NOT_NORMALLY_REPORTED

# -- handle status (BX) and port / system status bits (protocols.md §1.8) --------------------
HANDLE_VALID = 0x01
HANDLE_MISSING = 0x02
HANDLE_DISABLED = 0x04

PORT_OCCUPIED = 0x01
PORT_INITIALISED = 0x10
PORT_ENABLED = 0x20
PORT_OUT_OF_VOLUME = 0x40
PORT_PARTIALLY_OUT = 0x80

SYS_PORT_OCCUPIED = 0x0040
SYS_PORT_UNOCCUPIED = 0x0080

#: COMM baud character -> baud rate (ndicapi.h NDI_9600 ...).
COMM_BAUD = {"0": 9600, "1": 14400, "2": 19200, "3": 38400, "4": 57600, "5": 115200,
             "6": 921600, "7": 1228739, "A": 230400}


class NdiProtocolError(HilError):
    """Bytes that do not follow the NDI Combined API; names the packet, field and expectation."""


class NdiCommandError(NdiProtocolError):
    """A command the device answers with ``ERRORxx`` (``code`` is the xx)."""

    def __init__(self, code: int, message: str) -> None:
        self.code = code
        super().__init__(f"ERROR{code:02X}: {message}")


class NdiReplyCrcError(NdiProtocolError):
    """A reply whose CRC does not match its bytes (the host should retry the command)."""


class NdiErrorReply(NdiProtocolError):
    """The device answered ``ERRORxx``."""

    def __init__(self, code: int, command: str = "") -> None:
        self.code = code
        super().__init__(f"device replied ERROR{code:02X} to {command or 'a command'}")


# ---------------------------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Command:
    """A parsed command: ``name`` upper case, ``args`` as sent, ``crc`` True for the colon form."""

    name: str
    args: str = ""
    crc: bool = True


def encode_command(name: str, args: str = "", *, crc: bool = True) -> bytes:
    """``NAME:args`` + CRC + CR, or ``NAME args`` + CR when ``crc`` is False."""
    if crc:
        body = f"{name}:{args}".encode("ascii")
        return body + crc16_hex(body) + CR
    return f"{name} {args}".encode("ascii") + CR


def parse_command(line: bytes) -> Command:
    """Parse one command line (without its CR). Raise NdiCommandError with the NDI code."""
    if len(line) > MAX_COMMAND_BYTES:
        raise NdiCommandError(ERR_TOO_LONG, f"command of {len(line)} bytes")
    try:
        text = line.decode("ascii")
    except UnicodeDecodeError:
        raise NdiCommandError(ERR_INVALID_COMMAND, "command: non-ASCII byte") from None
    colon = text.find(":")
    if colon >= 0:  # colon form: the CRC is checked first, as a bit error anywhere breaks it
        crc_txt = text[-4:] if len(text) - colon - 1 >= 4 else ""
        try:
            crc_value = int(crc_txt, 16) if crc_txt else -1
        except ValueError:
            crc_value = -1
        if crc_value < 0 or crc16(line[:-4]) != crc_value:
            raise NdiCommandError(ERR_BAD_CRC, f"command {text[:16]!r}: CRC missing or wrong")
    i = 0
    while i < len(text) and (text[i].isascii() and text[i].isalnum()):
        i += 1
    name = text[:i].upper()
    if not name:
        raise NdiCommandError(ERR_INVALID_COMMAND, f"command {text[:16]!r}: no command name")
    rest = text[i:]
    if rest == "":
        return Command(name, "", crc=False)
    sep, body = rest[0], rest[1:]
    if sep == " ":
        if any(not (" " <= c <= "~") for c in body):
            raise NdiCommandError(ERR_INVALID_COMMAND, f"{name}: control character in parameters")
        return Command(name, body.rstrip(" "), crc=False)
    if sep != ":":
        raise NdiCommandError(ERR_INVALID_COMMAND,
                              f"{name}: expected ':' or ' ' after the command name, got {sep!r}")
    return Command(name, body[:-4], crc=True)  # CRC checked above


# ---------------------------------------------------------------------------------------------
# Text replies
# ---------------------------------------------------------------------------------------------
def text_reply(text: str) -> bytes:
    """``text`` + 4 uppercase hex CRC + CR (the CRC covers every character, ``\\n`` included)."""
    body = text.encode("ascii")
    return body + crc16_hex(body) + CR


def error_reply(code: int) -> bytes:
    """``ERRORxx`` + CRC + CR."""
    return text_reply(f"ERROR{code:02X}")


def decode_text_reply(frame: bytes) -> str:
    """Check the CRC of one text reply (with its CR) and return the text before the CRC."""
    if frame.endswith(CR):
        frame = frame[:-1]
    if len(frame) < 4:
        raise NdiProtocolError(f"text reply {frame!r}: shorter than its 4-character CRC")
    body, crc_txt = frame[:-4], frame[-4:]
    try:
        expected = int(crc_txt.decode("ascii"), 16)
    except (UnicodeDecodeError, ValueError):
        raise NdiReplyCrcError(f"text reply {frame[:24]!r}: CRC field {crc_txt!r} is not hex")\
            from None
    if crc16(body) != expected:
        raise NdiReplyCrcError(f"text reply {frame[:24]!r}: CRC {crc16(body):04X} != "
                               f"{expected:04X}")
    try:
        return body.decode("ascii")
    except UnicodeDecodeError:
        raise NdiProtocolError(f"text reply {frame[:24]!r}: non-ASCII byte") from None


def error_code_of(text: str) -> int | None:
    """The xx of an ``ERRORxx`` reply text, else None."""
    if text.startswith("ERROR") and len(text) >= 7:
        try:
            return int(text[5:7], 16)
        except ValueError:
            return None
    return None


# ---------------------------------------------------------------------------------------------
# Tracking data (BX / TX)
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class HandleData:
    """One port handle in a BX/TX reply.

    ``status``: "valid", "missing", "disabled" or "unoccupied" (TX only; BX reports an
    unplugged sensor as missing with the occupied bit cleared). Quaternion wxyz, mm.
    """

    handle: int
    status: str
    quaternion_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    position_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    error_mm: float = 0.0
    port_status: int = 0
    frame_number: int = 0


@dataclass(frozen=True)
class TrackingReply:
    """A decoded BX or TX reply."""

    handles: tuple[HandleData, ...] = field(default_factory=tuple)
    system_status: int = 0

    def by_handle(self, handle: int) -> HandleData | None:
        return next((h for h in self.handles if h.handle == handle), None)


_BX_STATUS = {"valid": HANDLE_VALID, "missing": HANDLE_MISSING, "unoccupied": HANDLE_MISSING,
              "disabled": HANDLE_DISABLED}
_F8 = struct.Struct("<8f")
_II = struct.Struct("<II")


def encode_bx(reply: TrackingReply) -> bytes:
    """Binary BX reply for option 0x0001 (0x0800 changes the content, not the layout)."""
    body = bytearray([len(reply.handles)])
    for h in reply.handles:
        status = _BX_STATUS[h.status]
        body += bytes([h.handle & 0xFF, status])
        if status == HANDLE_DISABLED:
            continue
        if status == HANDLE_VALID:
            body += _F8.pack(*h.quaternion_wxyz, *h.position_mm, h.error_mm)
        body += _II.pack(h.port_status & 0xFFFFFFFF, h.frame_number & 0xFFFFFFFF)
    body += struct.pack("<H", reply.system_status & 0xFFFF)
    header = BX_START + struct.pack("<H", len(body))
    header += struct.pack("<H", crc16(header))
    return header + bytes(body) + struct.pack("<H", crc16(bytes(body)))


def bx_frame_length(buf: bytes) -> int | None:
    """Total length of the BX reply starting ``buf`` (header + body + CRC), None if < 6 bytes."""
    if len(buf) < 6:
        return None
    return 6 + struct.unpack_from("<H", buf, 2)[0] + 2


def decode_bx(frame: bytes) -> TrackingReply:
    """Decode one binary BX reply (option 0x0001[|0x0800]); check both CRCs."""
    if len(frame) < 6 or frame[:2] != BX_START:
        raise NdiProtocolError(f"BX reply: expected start sequence C4 A5, got {frame[:2].hex()}")
    (length,) = struct.unpack_from("<H", frame, 2)
    (hcrc,) = struct.unpack_from("<H", frame, 4)
    if crc16(frame[:4]) != hcrc:
        raise NdiReplyCrcError(f"BX reply: header CRC {crc16(frame[:4]):04X} != {hcrc:04X}")
    if len(frame) != 6 + length + 2:
        raise NdiProtocolError(f"BX reply: reply length field says {length} body bytes, frame "
                               f"has {len(frame) - 8}")
    body = frame[6:6 + length]
    (bcrc,) = struct.unpack_from("<H", frame, 6 + length)
    if crc16(body) != bcrc:
        raise NdiReplyCrcError(f"BX reply: body CRC {crc16(body):04X} != {bcrc:04X}")
    try:
        return _decode_bx_body(body)
    except struct.error:
        raise NdiProtocolError(f"BX reply: body of {length} bytes ends inside a handle") from None


def _decode_bx_body(body: bytes) -> TrackingReply:
    n, off = body[0], 1
    handles = []
    for _ in range(n):
        handle, status = body[off], body[off + 1]
        off += 2
        if status == HANDLE_DISABLED:
            handles.append(HandleData(handle, "disabled"))
            continue
        if status == HANDLE_VALID:
            v = _F8.unpack_from(body, off)
            off += _F8.size
            port, frame_no = _II.unpack_from(body, off)
            off += _II.size
            handles.append(HandleData(handle, "valid", (v[0], v[1], v[2], v[3]),
                                      (v[4], v[5], v[6]), v[7], port, frame_no))
        elif status == HANDLE_MISSING:
            port, frame_no = _II.unpack_from(body, off)
            off += _II.size
            kind = "missing" if port & PORT_OCCUPIED else "unoccupied"
            handles.append(HandleData(handle, kind, port_status=port, frame_number=frame_no))
        else:
            raise NdiProtocolError(f"BX reply: handle {handle:02X} status {status:#04x}, expected "
                                   "0x01 valid, 0x02 missing or 0x04 disabled")
    (system,) = struct.unpack_from("<H", body, off)
    if off + 2 != len(body):
        raise NdiProtocolError(f"BX reply: {len(body) - off - 2} bytes after the system status")
    return TrackingReply(tuple(handles), system)


def _signed(value: float, digits: int, scale: float) -> str:
    """Sign + ``digits`` digits of value*scale (clipped), e.g. +10000 for 1.0 at 5/1e4."""
    limit = 10**digits - 1
    v = round(value * scale) if math.isfinite(value) else 0
    v = max(-limit, min(limit, v))
    return f"{'-' if v < 0 else '+'}{abs(v):0{digits}d}"


def encode_tx_text(reply: TrackingReply) -> str:
    """TX text for option 0x0001 (without CRC): handles, port status, frame, system status.

    ``MISSING`` / ``UNOCCUPIED`` are followed by the 8-hex port status and 8-hex frame number
    and a line feed, as sawNDITracker (tested on real Aurora hardware) parses them. ndicapi's
    ``ndiTXHelper`` instead expects nothing after ``UNOCCUPIED`` and misreads the handles that
    follow one (they come back ``DISABLED``); its BX path is unaffected.
    """
    parts = [f"{len(reply.handles):02X}"]
    for h in reply.handles:
        line = f"{h.handle:02X}"
        if h.status == "valid":
            line += "".join(_signed(q, 5, 1e4) for q in h.quaternion_wxyz)
            line += "".join(_signed(p, 6, 1e2) for p in h.position_mm)
            line += _signed(h.error_mm, 5, 1e4)
        else:
            line += h.status.upper()
        if h.status != "disabled":
            line += f"{h.port_status & 0xFFFFFFFF:08X}{h.frame_number & 0xFFFFFFFF:08X}"
        parts.append(line + "\n")
    return "".join(parts) + f"{reply.system_status & 0xFFFF:04X}"


def encode_tx(reply: TrackingReply) -> bytes:
    """TX reply bytes (text + CRC + CR)."""
    return text_reply(encode_tx_text(reply))


def _hex(text: str, start: int, n: int, what: str) -> int:
    chunk = text[start:start + n]
    try:
        if len(chunk) != n:
            raise ValueError
        return int(chunk, 16)
    except ValueError:
        raise NdiProtocolError(f"TX reply: {what} at offset {start}: expected {n} hex "
                               f"characters, got {chunk!r}") from None


def _dec(text: str, start: int, n: int, scale: float, what: str) -> float:
    chunk = text[start:start + n]
    if len(chunk) != n or chunk[0] not in "+-" or not chunk[1:].isdigit():
        raise NdiProtocolError(f"TX reply: {what} at offset {start}: expected sign + {n - 1} "
                               f"digits, got {chunk!r}")
    return int(chunk) / scale


def decode_tx(text: str) -> TrackingReply:
    """Decode TX option 0x0001 text (after the CRC check, i.e. without CRC and CR)."""
    n = _hex(text, 0, 2, "number of handles")
    off = 2
    handles = []
    for _ in range(n):
        handle = _hex(text, off, 2, "port handle")
        off += 2
        word = next((w for w in ("MISSING", "DISABLED", "UNOCCUPIED") if text.startswith(w, off)),
                    None)
        if word == "DISABLED":
            off += len(word)
            handles.append(HandleData(handle, "disabled"))
        elif word is not None:
            off += len(word)
            port, frame_no = _hex(text, off, 8, "port status"), _hex(text, off + 8, 8, "frame")
            off += 16
            handles.append(HandleData(handle, word.lower(), port_status=port,
                                      frame_number=frame_no))
        else:
            q = tuple(_dec(text, off + 6 * k, 6, 1e4, "quaternion") for k in range(4))
            p = tuple(_dec(text, off + 24 + 7 * k, 7, 1e2, "position") for k in range(3))
            err = _dec(text, off + 45, 6, 1e4, "error")
            off += 51
            port, frame_no = _hex(text, off, 8, "port status"), _hex(text, off + 8, 8, "frame")
            off += 16
            handles.append(HandleData(handle, "valid", (q[0], q[1], q[2], q[3]),
                                      (p[0], p[1], p[2]), err, port, frame_no))
        if text[off:off + 1] != "\n":
            raise NdiProtocolError(f"TX reply: expected a line feed after handle {handle:02X} at "
                                   f"offset {off}, got {text[off:off + 1]!r}")
        off += 1
    system = _hex(text, off, 4, "system status")
    if off + 4 != len(text):
        raise NdiProtocolError(f"TX reply: {len(text) - off - 4} characters after system status")
    return TrackingReply(tuple(handles), system)


# ---------------------------------------------------------------------------------------------
# PHSR
# ---------------------------------------------------------------------------------------------
def encode_phsr(entries: list[tuple[int, int]]) -> str:
    """PHSR reply text: 2-hex count + per handle 2-hex handle + 3-hex status."""
    return f"{len(entries):02X}" + "".join(f"{h:02X}{s & 0xFFF:03X}" for h, s in entries)


def decode_phsr(text: str) -> list[tuple[int, int]]:
    """Inverse of `encode_phsr`."""
    try:
        n = int(text[:2], 16)
        out = [(int(text[2 + 5 * i:4 + 5 * i], 16), int(text[4 + 5 * i:7 + 5 * i], 16))
               for i in range(n)]
    except ValueError:
        raise NdiProtocolError(f"PHSR reply {text[:32]!r}: expected NN + NN x (HH SSS) hex") \
            from None
    if len(text) != 2 + 5 * n:
        raise NdiProtocolError(f"PHSR reply {text[:32]!r}: {n} handles need {2 + 5 * n} "
                               f"characters, got {len(text)}")
    return out


# ---------------------------------------------------------------------------------------------
# Reply framing on the host side
# ---------------------------------------------------------------------------------------------
class ReplyFramer:
    """Cut a byte stream into replies: text up to CR, or a BX binary frame by its length.

    ``pop(binary=True)`` expects a BX reply; an ``ERROR..`` text reply is still recognised.
    """

    def __init__(self, max_bytes: int = 65536) -> None:
        self.buffer = bytearray()
        self.max_bytes = max_bytes

    def feed(self, data: bytes) -> None:
        self.buffer += data
        if len(self.buffer) > self.max_bytes:
            del self.buffer[: len(self.buffer) - self.max_bytes]

    def clear(self) -> None:
        self.buffer.clear()

    def pop(self, binary: bool) -> bytes | None:
        """The next complete reply (bytes, CR included for text), or None if incomplete."""
        buf = self.buffer
        if binary and buf[:2] == BX_START:
            total = bx_frame_length(bytes(buf[:6]))
            if total is None or len(buf) < total:
                return None
            frame = bytes(buf[:total])
            del buf[:total]
            return frame
        if binary and len(buf) < 2 and buf[:1] in (b"", BX_START[:1]):
            return None
        end = buf.find(CR)
        if end < 0:
            return None
        frame = bytes(buf[: end + 1])
        del buf[: end + 1]
        return frame
