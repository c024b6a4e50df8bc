"""The drive's expedited SDO server (CiA 301): upload, download, segmented string upload.

`SdoServer` is the SDO half of `devices.can_stepper.drive.Drive`, kept apart so that each reads
in one sitting. It answers a client's SDO request with the response or a CiA 301 abort code:
unknown object / subindex, read-only, write-only, length mismatch, value range, PDO mapping
checks. The drive supplies the object dictionary (``_var``, ``store``, ``get``) and the write
with its side effects (``_write``).
"""

from __future__ import annotations

from collections import Counter
from typing import Any

from canopen.objectdictionary import ODVariable

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, MappedObject, SdoAbort

Key = tuple[int, int]


class SdoServer:
    """SDO requests in, responses out; the object dictionary comes from the class using it."""

    node_id: int
    errors: Counter[str]
    #: A segmented upload in progress: (index, subindex, bytes, offset, toggle bit).
    _segment: tuple[int, int, bytes, int, int] | None

    def _var(self, index: int, subindex: int) -> ODVariable | SdoAbort:
        raise NotImplementedError

    @property
    def store(self) -> dict[Key, Any]:
        raise NotImplementedError

    def get(self, index: int, subindex: int = 0) -> Any:
        raise NotImplementedError

    def _write(self, index: int, sub: int, value: int) -> SdoAbort | None:
        raise NotImplementedError

    def _count(self, what: str, detail: str) -> None:
        raise NotImplementedError

    def _on_sdo(self, data: bytes) -> list[CanFrame]:
        if len(data) != 8:
            self._count("sdo_dlc", f"SDO request with dlc {len(data)}, expected 8: ignored")
            return []
        sdo = codec.decode_sdo(data)
        reply = self._sdo_reply(sdo)
        return [] if reply is None else [CanFrame(codec.SDO_TX_BASE + self.node_id, reply)]

    def _sdo_reply(self, sdo: codec.SdoFrame) -> bytes | None:
        ccs = sdo.ccs
        if ccs == 4:  # abort from the client
            self._segment = None
            return None
        if ccs == 3:  # upload segment request
            return self._upload_segment(sdo)
        if ccs == 2:
            self._segment = None
            return self._upload(sdo.index, sdo.subindex)
        if ccs == 1:
            self._segment = None
            return self._download(sdo)
        self._count("sdo_command", f"SDO command 0x{sdo.command:02X} not supported")
        return codec.sdo_abort(sdo.index, sdo.subindex, SdoAbort.COMMAND_SPECIFIER)

    def _abort(self, index: int, subindex: int, code: SdoAbort) -> bytes:
        self.errors[f"sdo_abort_{code.name.lower()}"] += 1
        return codec.sdo_abort(index, subindex, code)

    def _upload(self, index: int, subindex: int) -> bytes:
        var = self._var(index, subindex)
        if isinstance(var, SdoAbort):
            return self._abort(index, subindex, var)
        if not var.readable:
            return self._abort(index, subindex, SdoAbort.WRITE_ONLY)
        raw = var.encode_raw(self.store[(index, subindex)])
        if 1 <= len(raw) <= 4:
            return codec.sdo_upload_response(index, subindex, raw)
        # segmented upload (strings): initiate response with the size indicated
        self._segment = (index, subindex, raw, 0, 0)
        return codec.SDO_STRUCT.pack(0x41, index, subindex, len(raw).to_bytes(4, "little"))

    def _upload_segment(self, sdo: codec.SdoFrame) -> bytes:
        if self._segment is None:
            return self._abort(0, 0, SdoAbort.COMMAND_SPECIFIER)
        index, subindex, raw, offset, toggle = self._segment
        if (sdo.command >> 4) & 1 != toggle:
            self._segment = None
            return self._abort(index, subindex, SdoAbort.TOGGLE_BIT)
        chunk = raw[offset:offset + 7]
        last = offset + 7 >= len(raw)
        command = (toggle << 4) | ((7 - len(chunk)) << 1) | int(last)
        self._segment = None if last else (index, subindex, raw, offset + 7, toggle ^ 1)
        return bytes((command,)) + chunk.ljust(7, b"\0")

    def _download(self, sdo: codec.SdoFrame) -> bytes:
        index, sub = sdo.index, sdo.subindex
        var = self._var(index, sub)
        if isinstance(var, SdoAbort):
            return self._abort(index, sub, var)
        if not var.writable:
            return self._abort(index, sub, SdoAbort.READ_ONLY)
        if not sdo.command & 0x02:
            return self._abort(index, sub, SdoAbort.COMMAND_SPECIFIER)  # segmented download
        payload = codec.expedited_payload(sdo)
        size = len(var) // 8
        if sdo.command & 0x01 and len(payload) != size:
            return self._abort(index, sub, SdoAbort.LENGTH_MISMATCH)
        value = var.decode_raw(payload[:size])
        if var.min is not None and value < var.min:
            return self._abort(index, sub, SdoAbort.VALUE_TOO_LOW)
        if var.max is not None and value > var.max:
            return self._abort(index, sub, SdoAbort.VALUE_TOO_HIGH)
        code = self._write(index, sub, value)
        if code is not None:
            return self._abort(index, sub, code)
        return codec.sdo_download_ack(index, sub)

    def _check_mapping(self, index: int, sub: int, value: int) -> SdoAbort | None:
        comm = index - 0x200  # 0x1600 -> 0x1400, 0x1A00 -> 0x1800
        if not int(self.get(comm, 1)) & 0x8000_0000 and sub == 0:
            return SdoAbort.DEVICE_STATE  # PDO must be disabled (cob-id bit 31) to re-map
        if sub == 0:
            if value > 8:
                return SdoAbort.VALUE_TOO_HIGH
            bits = 0
            for k in range(1, value + 1):
                m = MappedObject.from_entry(int(self.get(index, k)))
                var = self._var(m.index, m.subindex)
                if isinstance(var, SdoAbort) or not var.pdo_mappable or len(var) != m.bits:
                    return SdoAbort.NOT_MAPPABLE
                bits += m.bits
            if bits > 64:
                return SdoAbort.PDO_LENGTH
        elif int(self.get(index, 0)) != 0:
            return SdoAbort.DEVICE_STATE  # entries change only while sub0 == 0
        return None
