"""Nominal kinematic models in actuator units: constant curvature (for controllers and fusion).

These are what a model-based controller or a fuser *believes* (Eq. 3.2, 3.19, 3.20-3.21,
6.41, 5.1-5.2 / 5.11-5.12); the plant may differ. Each model maps actuator positions q (n,)
to the tip position (3,) mm and gives the analytic Jacobian dp/dq (3, n).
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


def _check_positive(model: object, *names: str) -> None:
    """ValueError naming the first of ``names`` that is not > 0 (a zero or negative length
    divides by zero or mirrors the model, and the run would end with garbage, not an error)."""
    for name in names:
        if not getattr(model, name) > 0:
            raise ValueError(f"{name} must be > 0, got {getattr(model, name)}")


@dataclass(frozen=True)
class TendonCCModel:
    """2-tendon robot with insertion and rotation: q = [insertion_mm, rotation_rad, tendon_mm]."""

    length_mm: float = 65.0
    tendon_spacing_mm: float = 2.0

    def __post_init__(self) -> None:
        _check_positive(self, "length_mm", "tendon_spacing_mm")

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

    def __post_init__(self) -> None:
        _check_positive(self, "length_mm", "chamber_offset_mm")
        if not all(s > 0 for s in self.steps_per_mm):
            raise ValueError(f"steps_per_mm must be > 0, got {self.steps_per_mm}")

    def _lengths(self, q: FloatArray) -> FloatArray:
        return self.length_mm + np.asarray(q, dtype=float) / np.asarray(self.steps_per_mm)

    def tip_position_mm(self, q: FloatArray) -> FloatArray:
        return kinematics.chamber_lengths_tip_position(self._lengths(q), self.chamber_offset_mm)

    def jacobian(self, q: FloatArray) -> FloatArray:
        j_len = kinematics.chamber_lengths_jacobian(self._lengths(q), self.chamber_offset_mm)
        return j_len / np.asarray(self.steps_per_mm)[None, :]


@dataclass(frozen=True)
class CatheterCCModel:
    """Tendon EP catheter, CC + rigid tip (§5.4.2.1): q = [knob_rad, rotation_rad, insertion_mm].

    The knob pulls the tendons by dL = 2 r_cam sin(phi) (Eq. 5.12) and bends the section by
    theta = dL / dR (Eq. 5.11, tendons pre-tensioned: k = 1 in Eq. 5.1); the bending plane is
    rotated by theta_r = K alpha, the base is inserted by d along the sheath (z), and the rigid
    tip d0 continues straight from the end of the arc (Eq. 5.2 / 5.10 with one CC segment).
    Parameters are nominal (datasheet), never the plant's.
    """

    bendable_length_mm: float = 63.4
    """Bendable length l (mm)."""
    tip_length_mm: float = 14.0
    """Rigid tip d0 (mm)."""
    cam_radius_mm: float = 5.0
    """Knob cam radius r_cam (mm)."""
    tendon_spacing_mm: float = 2.0
    """Tendon separation dR (mm)."""
    torsion_k: float = 1.0
    """Torsional transmission K (1 in a PTFE sheath, §5.4.2.1)."""

    def __post_init__(self) -> None:
        for name in ("bendable_length_mm", "cam_radius_mm", "tendon_spacing_mm", "torsion_k"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.tip_length_mm < 0:
            raise ValueError(f"tip_length_mm must be >= 0, got {self.tip_length_mm}")

    def _split(self, q: FloatArray) -> tuple[float, float, float]:
        q = np.asarray(q, dtype=float)
        if q.shape != (3,):
            raise ValueError(f"q must have shape (3,) [knob_rad, rotation_rad, insertion_mm], "
                             f"got {q.shape}")
        return float(q[0]), float(q[1]), float(q[2])

    def bend_rad(self, knob_rad: float) -> float:
        """Tip bend theta = 2 r_cam sin(phi) / dR (rad), Eq. 5.11-5.12."""
        return 2.0 * self.cam_radius_mm * float(np.sin(knob_rad)) / self.tendon_spacing_mm

    def _tendon_q(self, q: FloatArray) -> FloatArray:
        phi, alpha, d = self._split(q)
        return np.array([d, self.torsion_k * alpha, 2.0 * self.cam_radius_mm * np.sin(phi)])

    def tip_position_mm(self, q: FloatArray) -> FloatArray:
        """Tip position (3,) mm: end of the arc plus d0 along its tangent."""
        phi, alpha, _ = self._split(q)
        end = kinematics.tendon_tip_position(self._tendon_q(q), self.bendable_length_mm,
                                             self.tendon_spacing_mm)
        theta, rot = self.bend_rad(phi), self.torsion_k * alpha
        tangent = np.array([np.sin(theta) * np.cos(rot), np.sin(theta) * np.sin(rot),
                            np.cos(theta)])
        return end + self.tip_length_mm * tangent

    def jacobian(self, q: FloatArray) -> FloatArray:
        """Analytic dp/dq (3, 3), columns [mm/rad (knob), mm/rad (rotation), mm/mm]."""
        phi, alpha, _ = self._split(q)
        j_t = kinematics.tendon_jacobian(self._tendon_q(q), self.bendable_length_mm,
                                         self.tendon_spacing_mm)  # [insertion, rot, dL]
        dl_dphi = 2.0 * self.cam_radius_mm * np.cos(phi)
        theta, rot, k = self.bend_rad(phi), self.torsion_k * alpha, self.torsion_k
        d0 = self.tip_length_mm
        d_tangent_dtheta = np.array([np.cos(theta) * np.cos(rot), np.cos(theta) * np.sin(rot),
                                     -np.sin(theta)])
        d_tangent_drot = np.array([-np.sin(theta) * np.sin(rot), np.sin(theta) * np.cos(rot),
                                   0.0])
        jac = np.empty((3, 3))
        jac[:, 0] = (j_t[:, 2] + d0 * d_tangent_dtheta / self.tendon_spacing_mm) * dl_dphi
        jac[:, 1] = k * (j_t[:, 1] + d0 * d_tangent_drot)
        jac[:, 2] = j_t[:, 0]
        return jac


@dataclass(frozen=True)
class NominalModelParams:
    """A scenario table naming a nominal CC model and its datasheet parameters."""

    model: Literal["tendon_planar", "pneumatic_3ch", "catheter_cc"] = "pneumatic_3ch"
    length_mm: float = 90.0
    """Bendable length (mm), nominal."""
    tendon_spacing_mm: float = 2.0
    """Tendon spacing (mm), tendon model only."""
    chamber_offset_mm: float = 4.0
    """Chamber offset (mm), pneumatic model only."""
    steps_per_mm: tuple[float, float, float] = (100.0, 100.0, 100.0)
    """Linear stepper map of Eq. 6.41 (steps/mm), pneumatic model only."""
    cam_radius_mm: float = 5.0
    """Knob cam radius r_cam (mm), catheter model only."""
    tip_length_mm: float = 14.0
    """Rigid tip d0 (mm), catheter model only."""

    def __post_init__(self) -> None:
        self.build()  # the model's own checks (lengths > 0), at load time rather than mid-run

    def build(self) -> KinematicModel:
        if self.model == "tendon_planar":
            return TendonCCModel(self.length_mm, self.tendon_spacing_mm)
        if self.model == "catheter_cc":
            return CatheterCCModel(self.length_mm, self.tip_length_mm, self.cam_radius_mm,
                                   self.tendon_spacing_mm)
        return ChamberCCModel(self.length_mm, self.chamber_offset_mm, self.steps_per_mm)


#: The EP catheter's actuators (plant ``ep_catheter``), in the order every catheter model uses.
CATHETER_ACTUATORS = ("knob_rad", "rotation_rad", "insertion_mm")
