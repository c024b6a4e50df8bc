"""The shipped EDS and the PDO mappings read from it (shared by the drive and the master)."""

from __future__ import annotations

from functools import cache
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable
from canopen.objectdictionary.datatypes import SIGNED_TYPES

from devices.can_stepper.codec import MappedObject

EDS_PATH = Path(__file__).with_name("eds") / "cia402_stepper.eds"


@cache
def load_od(node_id: int, eds_path: str = str(EDS_PATH)) -> canopen.ObjectDictionary:
    """The object dictionary of ``node_id`` ($NODEID substituted) from an EDS (cached)."""
    return canopen.import_od(eds_path, node_id)


def lookup(od: canopen.ObjectDictionary, index: int, subindex: int) -> ODVariable | None:
    """The variable at ``index:subindex``, or None."""
    if index not in od:
        return None
    obj = od[index]
    if isinstance(obj, ODRecord | ODArray):
        return obj[subindex] if subindex in obj.subindices else None
    return obj if subindex == 0 else None


def default_mapping(od: canopen.ObjectDictionary, map_index: int) -> tuple[MappedObject, ...]:
    """The EDS default mapping of a PDO (0x1600.. RPDO, 0x1A00.. TPDO), signedness from the OD."""
    record = od[map_index]
    out = []
    for k in range(1, int(record[0].default) + 1):
        m = MappedObject.from_entry(int(record[k].default))
        var = lookup(od, m.index, m.subindex)
        out.append(MappedObject(m.index, m.subindex, m.bits,
                                var is not None and var.data_type in SIGNED_TYPES))
    return tuple(out)


def default_cob_id(od: canopen.ObjectDictionary, comm_index: int) -> int | None:
    """COB-ID of a PDO from its communication record (None when disabled, bit 31)."""
    cob = int(od[comm_index][1].default)
    return None if cob & 0x8000_0000 else cob & 0x7FF
