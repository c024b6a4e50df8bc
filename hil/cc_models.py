"""Nominal kinematic models in actuator units: constant curvature (for controllers and fusion).

These are what a model-based controller or a fuser *believes* (Eq. 3.2, 3.19, 3.20-3.21,
6.41); the plant may differ. Each model maps actuator positions q (n,) to the tip position (3,)
mm and gives the analytic Jacobian dp/dq (3, n).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np
from numpy.typing import NDArray

from hil import kinematics

FloatArray = NDArray[np.float64]


class KinematicModel(Protocol):
    """Forward kinematics and Jacobian in actuator units."""

    def tip_position_mm(self, q: FloatArray) -> FloatArray: ...
    def jacobian(self, q: FloatArray) -> FloatArray: ...


@dataclass(frozen=True)
class TendonCCModel:
    """2-tendon robot with insertion and rotation: q = [insertion_mm, rotation_rad, tendon_mm]."""

    length_mm: float = 65.0
    tendon_spacing_mm: float = 2.0

    def tip_position_mm(self, q: FloatArray) -> FloatArray:
        return kinematics.tendon_tip_position(q, self.length_mm, self.tendon_spacing_mm)

    def jacobian(self, q: FloatArray) -> FloatArray:
        return kinematics.tendon_jacobian(q, self.length_mm, self.tendon_spacing_mm)


@dataclass(frozen=True)
class ChamberCCModel:
    """3-chamber robot, q = stepper steps; chamber length l = l0 + q / alpha (linear Eq. 6.41)."""

    length_mm: float = 90.0
    chamber_offset_mm: float = 4.0
    steps_per_mm: tuple[float, float, float] = (100.0, 100.0, 100.0)

    def _lengths(self, q: FloatArray) -> FloatArray:
        return self.length_mm + np.asarray(q, dtype=float) / np.asarray(self.steps_per_mm)

    def tip_position_mm(self, q: FloatArray) -> FloatArray:
        return kinematics.chamber_lengths_tip_position(self._lengths(q), self.chamber_offset_mm)

    def jacobian(self, q: FloatArray) -> FloatArray:
        j_len = kinematics.chamber_lengths_jacobian(self._lengths(q), self.chamber_offset_mm)
        return j_len / np.asarray(self.steps_per_mm)[None, :]


@dataclass(frozen=True)
class NominalModelParams:
    """A scenario table naming a nominal CC model and its datasheet parameters."""

    model: Literal["tendon_planar", "pneumatic_3ch"] = "pneumatic_3ch"
    length_mm: float = 90.0
    """Bendable length (mm), nominal."""
    tendon_spacing_mm: float = 2.0
    """Tendon spacing (mm), tendon model only."""
    chamber_offset_mm: float = 4.0
    """Chamber offset (mm), pneumatic model only."""
    steps_per_mm: tuple[float, float, float] = (100.0, 100.0, 100.0)
    """Linear stepper map of Eq. 6.41 (steps/mm), pneumatic model only."""

    def build(self) -> KinematicModel:
        if self.model == "tendon_planar":
            return TendonCCModel(self.length_mm, self.tendon_spacing_mm)
        return ChamberCCModel(self.length_mm, self.chamber_offset_mm, self.steps_per_mm)
