"""Rigid constant-curvature bending fixtures for the catheter shape-sensing test (§5.7.2).

3D-printed grooves (2.7 mm wide, about the catheter's outer diameter) hold the catheter in a
plane: a constant-curvature arc of 55 mm bending 0-105° to either side, then straight. Seven
angles per side (Fig. 5.17a); the first FBG is aligned with the start of the arc. Units: mm, rad.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from hil import kinematics

FloatArray = NDArray[np.float64]

GROOVE_ARC_MM = 55.0
"""Length of the constant-curvature arc of every groove (mm)."""
GROOVE_WIDTH_MM = 2.7
"""Groove width (mm) ~ catheter outer diameter."""
GROOVE_ANGLES_DEG = (15.0, 30.0, 45.0, 60.0, 75.0, 90.0, 105.0)
"""The seven bend angles per side (deg); 0° is the straight reference."""
MAX_ANGLE_DEG = 105.0


def groove_segments(angle_deg: float, section_length_mm: float
                    ) -> tuple[FloatArray, FloatArray]:
    """PCC description (curvatures (2,) 1/mm, lengths (2,) mm) of a section held in a groove.

    Signed ``angle_deg`` (+ bends towards +x of the bending plane); the arc covers the first
    55 mm (or all of a shorter section), the rest runs straight out of the groove.
    """
    if not abs(angle_deg) <= MAX_ANGLE_DEG + 1e-9:
        raise ValueError(f"fixture angle must be within ±{MAX_ANGLE_DEG}°, got {angle_deg}")
    if not section_length_mm > 0:
        raise ValueError(f"section_length_mm must be > 0, got {section_length_mm}")
    arc = min(GROOVE_ARC_MM, section_length_mm)
    kappa = math.radians(angle_deg) / GROOVE_ARC_MM
    return np.array([kappa, 0.0]), np.array([arc, section_length_mm - arc])


def groove_curvature_per_mm(angle_deg: float, s_mm: FloatArray) -> FloatArray:
    """Curvature (m,) 1/mm at arc positions ``s_mm`` (m,) along a grooved section."""
    s = np.asarray(s_mm, dtype=float)
    kappa = math.radians(angle_deg) / GROOVE_ARC_MM
    return np.where((s >= 0) & (s <= GROOVE_ARC_MM), kappa, 0.0)


def groove_backbone_mm(angle_deg: float, section_length_mm: float, n_points: int = 50
                       ) -> FloatArray:
    """Ground-truth centre line (n_points, 3) mm of the groove, in the x-z plane."""
    kappa, lengths = groove_segments(angle_deg, section_length_mm)
    return kinematics.pcc_backbone(kappa, lengths, 0.0, n_points)
