"""Print the 121 lesion targets of ch5-teleop (thesis §5.4.4) as TOML rows for ``targets_mm``.

The thesis shows a roadmap of 121 spheres around the pulmonary-vein ostium (PVO) on the inner
surface of the LA model, registered to the simulator. Not traced from its figure: here they lie
on the LA phantom's wall (the default ``ep_catheter`` phantom: the same virtual model the
simulator is built from) in a closed ring 3 mm outside the ostium edge, in order around it, so
the operator ablates a continuous lesion line (~0.5 mm between targets).
Run: ``python scenarios/data/make_lesion_roadmap.py``.
"""

from __future__ import annotations

import math

from devices.physics.la_phantom import PhantomParams, wall_point_mm

N_TARGETS = 121
MARGIN_MM = 3.0


def roadmap() -> list[list[float]]:
    """The targets (121 x [x, y, z] mm), from the ring's point nearest the sheath axis."""
    p = PhantomParams()
    polar = (p.ostium_radius_mm + MARGIN_MM) / p.radius_mm
    return [[round(float(v), 3) for v in wall_point_mm(p, polar, math.pi + 2 * math.pi * k
                                                       / N_TARGETS)] for k in range(N_TARGETS)]


if __name__ == "__main__":
    rows = roadmap()
    print("targets_mm = [")
    for i in range(0, len(rows), 3):
        print("    " + ", ".join(f"[{x}, {y}, {z}]" for x, y, z in rows[i:i + 3]) + ",")
    print("]")
