"""CANopen (CiA 301) frame helpers for the CiA 402 drives: no I/O, bytes in and out.

Services and COB-IDs (``research/protocols.md`` §3.1): NMT 0x000, SYNC 0x080, EMCY 0x080+node,
TPDO1-4 0x180/0x280/0x380/0x480+node, RPDO1-4 0x200/0x300/0x400/0x500+node, SDO request
0x600+node, SDO response 0x580+node, heartbeat / boot-up 0x700+node.

Link framing (one Link unit = one CAN frame: ``CanFrame``, ``encode_frame``, ``decode_frame``)
is the core's, `hil.links.can_frame`, shared with the python-can link; it is re-exported here so
the drives' modules speak CAN through one codec.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

# re-exported: the drives' modules build and parse frames through this codec
from hil.links.can_frame import CanFrame as CanFrame
from hil.links.can_frame import CanFrameError as CanFrameError
from hil.links.can_frame import decode_frame as decode_frame
from hil.links.can_frame import encode_frame as encode_frame

# -- function codes ----------------------------------------------------------------------------
NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO_BASE = (0x180, 0x280, 0x380, 0x480)
RPDO_BASE = (0x200, 0x300, 0x400, 0x500)
SDO_TX_BASE = 0x580  # drive -> client (response)
SDO_RX_BASE = 0x600  # client -> drive (request)
HEARTBEAT_BASE = 0x700


def split_cob_id(can_id: int) -> tuple[int, int]:
    """(function code, node id) of a standard CANopen COB-ID."""
    return can_id & 0x780, can_id & 0x7F


# -- NMT ---------------------------------------------------------------------------------------
class NmtCommand(IntEnum):
    """NMT command specifiers (byte 0 of a 0x000 frame)."""

    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    """NMT states as sent in heartbeat frames."""

    BOOT_UP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def nmt_frame(command: NmtCommand, node_id: int = 0) -> CanFrame:
    """NMT command to one node (or all when ``node_id`` is 0)."""
    return CanFrame(NMT_ID, bytes((int(command), node_id)))


def decode_nmt(data: bytes) -> tuple[NmtCommand, int]:
    """(command, node id) of an NMT frame."""
    if len(data) != 2:
        raise CanFrameError(f"NMT frame: dlc {len(data)}, expected 2 (command, node id)")
    try:
        command = NmtCommand(data[0])
    except ValueError:
        raise CanFrameError(f"NMT frame: command specifier 0x{data[0]:02X}, expected one of "
                            "01 02 80 81 82") from None
    if data[1] > 127:
        raise CanFrameError(f"NMT frame: node id {data[1]}, expected 0..127")
    return command, data[1]


def heartbeat_frame(node_id: int, state: NmtState) -> CanFrame:
    """Heartbeat (or boot-up, state 0) of ``node_id``."""
    return CanFrame(HEARTBEAT_BASE + node_id, bytes((int(state),)))


def decode_heartbeat(data: bytes) -> NmtState:
    if len(data) != 1:
        raise CanFrameError(f"heartbeat frame: dlc {len(data)}, expected 1 (NMT state)")
    try:
        return NmtState(data[0] & 0x7F)
    except ValueError:
        raise CanFrameError(f"heartbeat frame: state 0x{data[0]:02X}, expected 00 04 05 7F") \
            from None


# -- SYNC --------------------------------------------------------------------------------------
def sync_frame(counter: int | None = None) -> CanFrame:
    """SYNC with no data, or with the optional 1-byte counter (1..240)."""
    return CanFrame(SYNC_ID, b"" if counter is None else bytes((counter,)))


# -- EMCY --------------------------------------------------------------------------------------
EMCY_STRUCT = struct.Struct("<HB5s")


class EmcyCode(IntEnum):
    """Emergency error codes used by the drives (CiA 301 / CiA 402)."""

    NO_ERROR = 0x0000
    GENERIC = 0x1000
    FOLLOWING_ERROR = 0x8611
    REFERENCE_LIMIT = 0x8612
    HEARTBEAT_CONSUMER = 0x8130
    PDO_LENGTH = 0x8210


@dataclass(frozen=True)
class Emcy:
    """One emergency message: error code, error register (0x1001) and 5 vendor bytes."""

    code: int
    register: int
    vendor: bytes = b"\0" * 5


def emcy_frame(node_id: int, emcy: Emcy) -> CanFrame:
    return CanFrame(EMCY_BASE + node_id, EMCY_STRUCT.pack(emcy.code, emcy.register,
                                                          emcy.vendor.ljust(5, b"\0")[:5]))


def decode_emcy(data: bytes) -> Emcy:
    if len(data) != 8:
        raise CanFrameError(f"EMCY frame: dlc {len(data)}, expected 8 (code u16, register u8, "
                            "5 vendor bytes)")
    code, register, vendor = EMCY_STRUCT.unpack(data)
    return Emcy(code, register, vendor)


# -- SDO (expedited + the segmented upload of strings) -----------------------------------------
class SdoAbort(IntEnum):
    """SDO abort codes (CiA 301 §7.2.4.3.17) the drive answers with."""

    TOGGLE_BIT = 0x0503_0000
    TIMEOUT = 0x0504_0000
    COMMAND_SPECIFIER = 0x0504_0001
    UNSUPPORTED_ACCESS = 0x0601_0000
    WRITE_ONLY = 0x0601_0001
    READ_ONLY = 0x0601_0002
    NO_OBJECT = 0x0602_0000
    NOT_MAPPABLE = 0x0604_0041
    PDO_LENGTH = 0x0604_0042
    LENGTH_MISMATCH = 0x0607_0010
    NO_SUBINDEX = 0x0609_0011
    VALUE_RANGE = 0x0609_0030
    VALUE_TOO_HIGH = 0x0609_0031
    VALUE_TOO_LOW = 0x0609_0032
    GENERAL = 0x0800_0000
    DEVICE_STATE = 0x0800_0022
    NO_DATA = 0x060A_0023


SDO_STRUCT = struct.Struct("<BHB4s")
SDO_UPLOAD_REQUEST = 0x40
SDO_DOWNLOAD_ACK = 0x60
SDO_ABORT = 0x80


@dataclass(frozen=True)
class SdoFrame:
    """An 8-byte SDO frame split into command byte, index, subindex and 4 data bytes."""

    command: int
    index: int
    subindex: int
    data: bytes

    @property
    def ccs(self) -> int:
        """Command specifier (bits 5..7)."""
        return self.command >> 5


def decode_sdo(data: bytes) -> SdoFrame:
    """Split an SDO frame; SDO frames always have dlc 8 (CiA 301)."""
    if len(data) != 8:
        raise CanFrameError(f"SDO frame: dlc {len(data)}, expected 8 (command, index u16, "
                            "subindex, 4 data bytes)")
    command, index, subindex, payload = SDO_STRUCT.unpack(data)
    return SdoFrame(command, index, subindex, payload)


def sdo_upload_request(index: int, subindex: int) -> bytes:
    return SDO_STRUCT.pack(SDO_UPLOAD_REQUEST, index, subindex, b"\0" * 4)


def sdo_download_request(index: int, subindex: int, value: bytes) -> bytes:
    """Expedited download (1..4 bytes, size indicated): 2F/2B/27/23."""
    if not 1 <= len(value) <= 4:
        raise CanFrameError(f"SDO download 0x{index:04X}:{subindex}: {len(value)} bytes, "
                            "expected 1..4 for an expedited transfer")
    command = 0x23 | ((4 - len(value)) << 2)
    return SDO_STRUCT.pack(command, index, subindex, value.ljust(4, b"\0"))


def sdo_upload_response(index: int, subindex: int, value: bytes) -> bytes:
    """Expedited upload response (1..4 bytes): 4F/4B/47/43."""
    command = 0x43 | ((4 - len(value)) << 2)
    return SDO_STRUCT.pack(command, index, subindex, value.ljust(4, b"\0"))


def sdo_download_ack(index: int, subindex: int) -> bytes:
    return SDO_STRUCT.pack(SDO_DOWNLOAD_ACK, index, subindex, b"\0" * 4)


def sdo_abort(index: int, subindex: int, code: int) -> bytes:
    return SDO_STRUCT.pack(SDO_ABORT, index, subindex, struct.pack("<I", int(code)))


def expedited_payload(sdo: SdoFrame) -> bytes:
    """The data bytes of an expedited download request / upload response (size from n bits)."""
    if not sdo.command & 0x02:
        raise CanFrameError(f"SDO 0x{sdo.index:04X}:{sdo.subindex}: command 0x{sdo.command:02X} "
                            "is not expedited")
    if sdo.command & 0x01:
        return sdo.data[: 4 - ((sdo.command >> 2) & 0x03)]
    return sdo.data


def abort_code(sdo: SdoFrame) -> int:
    return int(struct.unpack("<I", sdo.data)[0])


# -- PDO mapping pack / unpack -----------------------------------------------------------------
@dataclass(frozen=True)
class MappedObject:
    """One PDO mapping entry (0x1600/0x1A00 sub n): index, subindex and length in bits."""

    index: int
    subindex: int
    bits: int
    signed: bool = False

    @classmethod
    def from_entry(cls, entry: int, signed: bool = False) -> MappedObject:
        """Decode a mapping word ``index << 16 | subindex << 8 | bits``."""
        return cls(entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF, signed)

    @property
    def entry(self) -> int:
        return self.index << 16 | self.subindex << 8 | self.bits


def pdo_length_bytes(mapping: tuple[MappedObject, ...]) -> int:
    return (sum(m.bits for m in mapping) + 7) // 8


def pack_pdo(mapping: tuple[MappedObject, ...], values: dict[tuple[int, int], int]) -> bytes:
    """Pack mapped values little-endian, bit by bit in mapping order (CiA 301 §7.4.7)."""
    acc, offset = 0, 0
    for m in mapping:
        raw = values[(m.index, m.subindex)] & ((1 << m.bits) - 1)
        acc |= raw << offset
        offset += m.bits
    if offset > 64:
        raise CanFrameError(f"PDO mapping is {offset} bits, more than 64")
    return acc.to_bytes((offset + 7) // 8, "little")


def unpack_pdo(mapping: tuple[MappedObject, ...], data: bytes) -> dict[tuple[int, int], int]:
    """Inverse of `pack_pdo`; a PDO shorter than its mapping is an error (CiA 301 EMCY 0x8210)."""
    need = pdo_length_bytes(mapping)
    if len(data) < need:
        raise CanFrameError(f"PDO: dlc {len(data)}, mapping needs {need} bytes")
    acc = int.from_bytes(data, "little")
    out: dict[tuple[int, int], int] = {}
    offset = 0
    for m in mapping:
        raw = (acc >> offset) & ((1 << m.bits) - 1)
        if m.signed and raw >> (m.bits - 1):
            raw -= 1 << m.bits
        out[(m.index, m.subindex)] = raw
        offset += m.bits
    return out
