"""CRC-16/ARC as the NDI Combined API uses it (protocols.md §1.3).

Polynomial x^16 + x^15 + x^2 + 1 (0x8005, reflected 0xA001), init 0x0000, no final XOR,
LSB first. Check value: ``crc16(b"123456789") == 0xBB3D``.
"""

from __future__ import annotations


def _make_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = (crc >> 1) ^ 0xA001 if crc & 1 else crc >> 1
        table.append(crc)
    return tuple(table)


_TABLE = _make_table()


def crc16(data: bytes, crc: int = 0) -> int:
    """CRC-16/ARC of ``data`` (continuing from ``crc``)."""
    for b in data:
        crc = (crc >> 8) ^ _TABLE[(crc ^ b) & 0xFF]
    return crc


def crc16_hex(data: bytes) -> bytes:
    """The 4 uppercase hex characters a text reply or colon command carries."""
    return b"%04X" % crc16(data)
