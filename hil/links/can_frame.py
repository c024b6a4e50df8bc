"""One classic CAN frame and its link framing: the single definition, bytes only, no I/O.

One Link unit = one CAN frame, on memory links (the drives' codec and nodes) and on python-can
buses (`hil.links.can`) alike, so both transports frame identically::

    arbitration_id  u32 big-endian   bit 31 = extended (29-bit) id, bit 30 = RTR, bits 0..28 = id
    dlc             u8               0..8 (0 for a remote frame)
    data            dlc bytes

so a SYNC is ``00 00 00 80 00`` and an NMT start-all ``00 00 00 00 02 01 00``. It lives in the
core because the link layer may not import a device family; ``devices.can_stepper.codec``
builds CANopen on top of it.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from hil.errors import LinkError

EXTENDED_FLAG = 0x8000_0000
RTR_FLAG = 0x4000_0000
ID_MASK = 0x1FFF_FFFF
STD_ID_MAX = 0x7FF
FRAME_HEADER = struct.Struct(">IB")


class CanFrameError(LinkError):
    """A CAN frame or CANopen payload that does not match the expected layout."""


@dataclass(frozen=True)
class CanFrame:
    """One classic CAN frame: 11-bit (or 29-bit when ``extended``) id and 0..8 data bytes."""

    can_id: int
    data: bytes = b""
    extended: bool = False
    rtr: bool = False

    def __post_init__(self) -> None:
        limit = ID_MASK if self.extended else STD_ID_MAX
        if not 0 <= self.can_id <= limit:
            kind = "29-bit" if self.extended else "11-bit"
            raise CanFrameError(f"CAN frame: arbitration id 0x{self.can_id:X} is not a {kind} id")
        if len(self.data) > 8:
            raise CanFrameError(f"CAN frame 0x{self.can_id:03X}: {len(self.data)} data bytes "
                                "(classic CAN allows 0..8)")
        if self.rtr and self.data:
            raise CanFrameError(f"CAN frame 0x{self.can_id:03X}: a remote frame carries no data")
        object.__setattr__(self, "data", bytes(self.data))

    def __str__(self) -> str:
        return f"{self.can_id:03X} [{len(self.data)}] {self.data.hex(' ').upper()}"


def encode_frame(frame: CanFrame) -> bytes:
    """Link framing: arbitration id u32 BE (bit 31 extended, bit 30 RTR), dlc u8, data."""
    word = frame.can_id | (EXTENDED_FLAG if frame.extended else 0) | (RTR_FLAG if frame.rtr else 0)
    return FRAME_HEADER.pack(word, len(frame.data)) + frame.data


def decode_frame(raw: bytes) -> CanFrame:
    """Inverse of `encode_frame`; CanFrameError names the field that is wrong."""
    if len(raw) < FRAME_HEADER.size:
        raise CanFrameError(f"link CAN frame: {len(raw)} bytes, expected at least 5 "
                            "(arbitration id u32 + dlc u8)")
    word, dlc = FRAME_HEADER.unpack_from(raw)
    if dlc > 8:
        raise CanFrameError(f"link CAN frame: dlc {dlc}, expected 0..8")
    if len(raw) != FRAME_HEADER.size + dlc:
        raise CanFrameError(f"link CAN frame: dlc {dlc} but {len(raw) - FRAME_HEADER.size} "
                            "data bytes follow")
    if word & ~(EXTENDED_FLAG | RTR_FLAG | ID_MASK):
        raise CanFrameError(f"link CAN frame: arbitration id word 0x{word:08X} has reserved "
                            "bit 29 set")
    return CanFrame(word & ID_MASK, raw[FRAME_HEADER.size:], bool(word & EXTENDED_FLAG),
                    bool(word & RTR_FLAG))
