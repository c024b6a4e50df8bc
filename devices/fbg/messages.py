"""Messages of the FBG interrogator family (imports only `hil`, so estimators may read them)."""

from __future__ import annotations

from dataclasses import dataclass

from hil.messages import FloatArray, Message


@dataclass(frozen=True, kw_only=True, eq=False)
class FbgPeaks(Message):
    """One interrogator scan: peak wavelengths (channels, gratings) in nm, NaN for 'no peak'."""

    wavelength_nm: FloatArray
    frame_counter: int
