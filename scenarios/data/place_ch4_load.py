"""Where ch4-load's scene point and "∞" path go on the horizontal, sagging robot (§4.3.3.4).

Run ``python scenarios/data/place_ch4_load.py`` (from the repository root, in the venv). It
solves the scenario's plant (rod body, native actuation, gravity across the axis) statically:

1. the first frame's centre ray (6 g balloon, steppers at 0) meets the LEGO plane at the scene
   point the task scores (``task.feature_mm``);
2. over the pre-training walk's range (0 to the scenario's ``controller.explore_upper`` steps
   per chamber, one chamber at 0: Eq. 4.12, on a 20-step grid, ~10 px apart) it projects that
   point at 6, 18.5 and 21 g of tip load, and prints, for a few path placements, how many of
   the 72 path points are more than 10 px from every walk pose: the ones the LGPR would have
   to reach from outside its data.
"""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np

from controllers.image_path import ImagePathParams, load_pixel_path
from devices.physics import soft_rod
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from hil.tasks import ImageTargetParams

HERE = Path(__file__).resolve().parent
SCENARIO = HERE.parent / "ch4-load.toml"
LOADS_G = (6.0, 18.5, 21.0)
PLACEMENTS = (((140.0, 200.0), 0.25), ((200.0, 200.0), 0.25), ((140.0, 200.0), 0.5),
              ((200.0, 200.0), 0.5), ((200.0, 200.0), 1.0))


def main() -> None:
    sc = tomllib.loads(SCENARIO.read_text())
    plant, plane_z = sc["plant"], sc["estimators"]["template"]["truth_plane_z_mm"]
    gravity = tuple(plant["gravity_m_s2"])
    params = Pneumatic3ChamberParams(length_mm=plant["length_mm"],
                                     chamber_offset_mm=plant["chamber_offset_mm"], body="rod",
                                     actuator=plant["actuator"], gravity_m_s2=gravity)
    robot = Pneumatic3ChamberRobot(params)

    def pose(steps: tuple[float, float, float], load_g: float) -> soft_rod.RodSolution:
        q0, length = robot.free_curvature(RobotState(np.array(steps, float), 0.0))
        return soft_rod.solve(params.rod, q0, length, params.chamber_offset_mm,
                              soft_rod.RodLoad(gravity, load_g), None)

    first = pose((0.0, 0.0, 0.0), LOADS_G[0])
    axis = first.tip_rotation[:, 2]
    feature = first.tip_mm + (plane_z - first.tip_mm[2]) / axis[2] * axis
    tilt = np.degrees(np.arccos(axis[2]))
    print(f"first frame (6 g): tip axis tilted {tilt:.1f} deg; feature_mm = "
          f"[{feature[0]:.4f}, {feature[1]:.4f}, {feature[2]:.1f}]")
    cam = ImageTargetParams(feature_mm=tuple(feature))
    upper = int(sc["controller"]["explore_upper"])
    walk = [s for a in range(0, upper + 1, 20) for b in range(0, upper + 1, 20)
            for s in ((0, a, b), (a, 0, b), (a, b, 0))]
    seen = {}
    for load in LOADS_G:
        sols = [pose(s, load) for s in walk]
        seen[load] = cam.project(np.array([p.tip_mm for p in sols]),
                                 np.array([p.tip_rotation for p in sols]))
        print(f"  {load:4.1f} g: steppers at 0 show it at u = {seen[load][0, 0]:.0f} px")
    for origin, scale in PLACEMENTS:
        path = load_pixel_path(ImagePathParams(path="infinity.csv", origin_px=origin,
                                               scale=scale), str(HERE))
        for load in LOADS_G:
            gap = np.min(np.linalg.norm(seen[load][None] - path[:, None], axis=2), axis=1)
            print(f"origin {origin} scale {scale}: {load:4.1f} g: {np.sum(gap > 10)}/72 "
                  f"points > 10 px from the walk (worst {gap.max():.0f} px)")


if __name__ == "__main__":
    main()
