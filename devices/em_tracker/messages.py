"""Messages of the EM tracker family (imports only `hil`, so estimators may read them)."""

from __future__ import annotations

from dataclasses import dataclass

from hil.messages import FloatArray, Message


@dataclass(frozen=True, kw_only=True, eq=False)
class EmSensorPose(Message):
    """One EM sensor reading: position (3,) mm, quaternion (4,) wxyz, RMS error, missing flag.

    ``port_status`` is the NDI port status word; ``out_of_volume`` / ``partially_out`` are its
    0x40 / 0x80 bits, so a pose reported outside the field volume (option 0x0800) is not taken
    for a good one downstream.
    """

    position_mm: FloatArray
    quaternion_wxyz: FloatArray
    rms_error_mm: float
    missing: bool
    frame_number: int
    port_status: int = 0
    out_of_volume: bool = False
    partially_out: bool = False
