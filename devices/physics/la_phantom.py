"""Left-atrium phantom: a wall around the catheter with a pulmonary-vein ostium (pure).

Thesis §5.6.3, §5.7.7-5.7.8: the catheter enters the LA simulator through a sheath at the
septal puncture; ablation targets lie on the wall around the PV ostium (PVO), and RF ablation
needs tissue contact with impedance < 200 Ω. Model (base frame of the catheter, mm):

* the wall is a sphere (``center_mm``, ``radius_mm``) with a circular opening, the ostium,
  centred on the wall in direction ``ostium_direction`` with radius ``ostium_radius_mm``;
* a tip pushed beyond the wall is held back: the catheter (lateral stiffness
  ``catheter_stiffness_n_mm``) and the tissue (``tissue_stiffness_n_mm``) share the free
  penetration as springs in series, which gives the contact force and the remaining indentation;
* impedance falls from the blood-pool value towards the tissue value with contact force:
  Z = Z_blood - (Z_blood - Z_tissue)(1 - exp(-F/F_ref)).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PhantomParams:
    """LA simulator geometry and tissue figures."""

    center_mm: tuple[float, float, float] = (0.0, 0.0, 40.0)
    """Centre of the spherical wall in the catheter base frame (mm)."""
    radius_mm: float = 40.0
    """Wall radius (mm); the septal puncture (catheter base) lies on the wall."""
    ostium_direction: tuple[float, float, float] = (0.5, 0.0, 0.866)
    """Direction from the centre to the PV ostium (30° off the sheath axis)."""
    ostium_radius_mm: float = 7.0
    """Radius of the PV opening (mm); no wall inside it."""
    tissue_stiffness_n_mm: float = 0.10
    """Wall (silicone + 3 mm swine tissue) indentation stiffness (N/mm) (assumed)."""
    catheter_stiffness_n_mm: float = 0.02
    """Lateral stiffness of the catheter tip against the wall (N/mm) (assumed)."""
    blood_impedance_ohm: float = 250.0
    """Impedance with the tip free in the liquid (Ω) (> 200 Ω: no ablation)."""
    tissue_impedance_ohm: float = 110.0
    """Impedance with firm contact (Ω)."""
    force_ref_n: float = 0.05
    """Contact force scale of the impedance drop (N)."""

    def __post_init__(self) -> None:
        for name in ("radius_mm", "tissue_stiffness_n_mm", "catheter_stiffness_n_mm",
                     "force_ref_n", "tissue_impedance_ohm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.ostium_radius_mm < 0:
            raise ValueError(f"ostium_radius_mm must be >= 0, got {self.ostium_radius_mm}")
        if not self.blood_impedance_ohm > self.tissue_impedance_ohm:
            raise ValueError("blood_impedance_ohm must exceed tissue_impedance_ohm")
        if np.linalg.norm(self.ostium_direction) == 0:
            raise ValueError("ostium_direction must be non-zero")


@dataclass(frozen=True)
class Contact:
    """Contact of the tip with the wall."""

    in_contact: bool
    force_n: float
    indentation_mm: float
    impedance_ohm: float
    normal: FloatArray
    """Outward wall normal at the contact (3,) (zeros when free)."""
    correction_mm: FloatArray
    """Displacement (3,) that holds the free tip back at the wall."""


def ostium_center_mm(params: PhantomParams) -> FloatArray:
    """Centre of the PV opening on the wall (3,) mm."""
    d = np.asarray(params.ostium_direction, dtype=float)
    return np.asarray(params.center_mm) + params.radius_mm * d / np.linalg.norm(d)


class _Geometry:
    """Scalars of a PhantomParams used per sample (centre, unit ostium direction)."""

    __slots__ = ("params", "center", "direction", "free")

    def __init__(self, params: PhantomParams) -> None:
        self.params = params
        self.center = tuple(float(v) for v in params.center_mm)
        d = [float(v) for v in params.ostium_direction]
        norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        self.direction = (d[0] / norm, d[1] / norm, d[2] / norm)
        self.free = Contact(False, 0.0, 0.0, params.blood_impedance_ohm, _ZERO3, _ZERO3)
        """The (immutable) no-contact result, shared."""


_GEOMETRY: dict[int, _Geometry] = {}


def _geometry(params: PhantomParams) -> _Geometry:
    geo = _GEOMETRY.get(id(params))
    if geo is None or geo.params is not params:  # the entry keeps its params alive
        if len(_GEOMETRY) > 64:
            _GEOMETRY.clear()
        geo = _GEOMETRY[id(params)] = _Geometry(params)
    return geo


_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


def in_ostium(params: PhantomParams, point_mm: ArrayLike) -> bool:
    """True if the radial line through ``point_mm`` passes through the PV opening."""
    x, y, z = (float(v) for v in np.asarray(point_mm, dtype=float).ravel())
    return _in_ostium(_geometry(params), x, y, z)


def _in_ostium(geo: _Geometry, x: float, y: float, z: float) -> bool:
    cx, cy, cz = geo.center
    rx, ry, rz = x - cx, y - cy, z - cz
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    if r == 0:
        return False
    dx, dy, dz = geo.direction
    cos_a = (rx * dx + ry * dy + rz * dz) / r
    params = geo.params
    return math.acos(max(-1.0, min(1.0, cos_a))) * params.radius_mm < params.ostium_radius_mm


def contact(params: PhantomParams, free_tip_mm: ArrayLike) -> Contact:
    """Contact state for a tip whose unobstructed position is ``free_tip_mm`` (3,)."""
    tip = free_tip_mm if isinstance(free_tip_mm, list | tuple) else \
        np.asarray(free_tip_mm, dtype=float).ravel().tolist()
    if len(tip) != 3:
        raise ValueError(f"free_tip_mm must have 3 values, got {len(tip)}")
    x, y, z = tip
    geo = _geometry(params)
    cx, cy, cz = geo.center
    rx, ry, rz = x - cx, y - cy, z - cz
    r = math.sqrt(rx * rx + ry * ry + rz * rz)
    pen = r - params.radius_mm
    if pen <= 0 or r == 0 or _in_ostium(geo, x, y, z):
        return geo.free
    nx, ny, nz = rx / r, ry / r, rz / r
    kc, kt = params.catheter_stiffness_n_mm, params.tissue_stiffness_n_mm
    force = kc * kt / (kc + kt) * pen
    indent = force / kt
    zb = params.blood_impedance_ohm - (params.blood_impedance_ohm - params.tissue_impedance_ohm) \
        * (1.0 - math.exp(-force / params.force_ref_n))
    back = -(pen - indent)
    return Contact(True, force, indent, zb, np.array([nx, ny, nz]),
                   np.array([back * nx, back * ny, back * nz]))


def wall_point_mm(params: PhantomParams, polar_rad: float, azimuth_rad: float) -> FloatArray:
    """A point on the wall (3,) mm at polar/azimuth angles about the ostium direction."""
    d = np.asarray(params.ostium_direction, dtype=float)
    d = d / np.linalg.norm(d)
    helper = np.array([0.0, 1.0, 0.0]) if abs(d[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(helper, d)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(d, e1)
    v = (math.cos(polar_rad) * d + math.sin(polar_rad)
         * (math.cos(azimuth_rad) * e1 + math.sin(azimuth_rad) * e2))
    return np.asarray(params.center_mm) + params.radius_mm * v


def ablation_targets_mm(params: PhantomParams, n: int = 15, margin_mm: float = 3.0
                        ) -> FloatArray:
    """n targets (n,3) mm on the wall in a ring around the ostium (the PVI lesion line)."""
    polar = (params.ostium_radius_mm + margin_mm) / params.radius_mm
    return np.array([wall_point_mm(params, polar, 2 * math.pi * k / n) for k in range(n)])
