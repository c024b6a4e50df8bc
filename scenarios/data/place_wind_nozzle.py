"""How big ch6-wind's air nozzle can be: the thesis's "6 bar almost the maximum" (§6.3.4).

Run ``python scenarios/data/place_wind_nozzle.py`` (from the repository root, in the venv).
The thesis gives the jet's supply pressure (4 bar, then 6 bar) and distance (5 cm), not the
nozzle, and says of its robot: "the 6-bar pressure was almost the maximum at which the robot
could sustain stable tracking". That sentence is a bound on the jet's force against the
robot's authority, so it sets the one free parameter of the jet model, ``nozzle_diameter_mm``:

for each trial diameter it solves the scenario's plant (rod body, its gravity) statically at
every point of the Batman path in mm (the variant estimation_half's, 20 mm at z = 95 mm: where
the tip is held), with the jet's force taken at that point (a held tip is where the force
acts), for the stepper positions that put the tip there (scipy ``least_squares`` within the
plant's stepper limits). A point the steppers cannot hold leaves a miss (mm). It prints the
worst miss at 4 and 6 bar, and the tip's displacement when the jet comes on at 4 bar with the
steppers at the pre-extension (what the camera sees in the onset).

The scenario takes the largest diameter at which every path point is held at 6 bar (the 6 bar
is then the largest the robot sustains along the path): the nozzle is not tuned on any
tracking result.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from devices.physics import disturbances as dist
from devices.physics import soft_rod
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from hil.paths import csv_path

HERE = Path(__file__).resolve().parent
SCENARIO = HERE.parent / "ch6-wind.toml"
DIAMETERS_MM = (1.0, 0.7, 0.5, 0.4, 0.3)
#: The largest held diameter is bisected to this (mm).
RESOLUTION_MM = 0.005
#: A path point counts as held when the static tip is within this (mm) of it.
HELD_MM = 0.05
#: Simulated time (s) for the steppers to reach the start pose (500 steps at 1000 steps/s).
ONSET_SETTLE_S = 2.0


def jet_event(table: dict[str, Any], diameter_mm: float, bar: float) -> dist.Event:
    """The scenario's jet at a constant ``bar`` with a trial nozzle diameter."""
    params = dict(dist.KINDS["air_jet"])
    params.update({k: v for k, v in table.items() if k in params})
    params.update(nozzle_diameter_mm=diameter_mm, from_bar=bar, to_bar=bar)
    params = {k: tuple(v) if isinstance(v, list) else v for k, v in params.items()}
    return dist.Event("air_jet", 0.0, math.inf, params)


class JetStatics:
    """ch6-wind's plant solved statically under a trial jet (see the module docstring)."""

    def __init__(self, scenario: Path = SCENARIO) -> None:
        sc = tomllib.loads(scenario.read_text())
        plant = sc["plant"]
        self.params = Pneumatic3ChamberParams(length_mm=plant["length_mm"],
                                              chamber_offset_mm=plant["chamber_offset_mm"],
                                              body="rod")
        self.robot = Pneumatic3ChamberRobot(self.params)
        self.lower, self.upper = (np.asarray(v, float) for v in self.robot.actuator_limits())
        task = sc["variants"]["estimation_half"]["task"]
        self.path = csv_path(HERE / Path(task["path"]).name, 1.0, tuple(task["offset_mm"]),
                             plane=task["plane"], size_mm=task["size_mm"])[:-1]
        self.table: dict[str, Any] = sc["disturbances"][0]
        self.start = np.asarray(sc["controller"]["start_position"], float)

    def tip(self, steps: np.ndarray, force_n: np.ndarray,
            guess: soft_rod.RodSolution | None) -> soft_rod.RodSolution:
        """The rod's equilibrium for stepper positions and a fixed tip force (N)."""
        p = self.params
        q0, length = self.robot.free_curvature(RobotState(np.asarray(steps, float), 0.0))
        load = soft_rod.RodLoad(p.gravity_m_s2, 0.0, tuple(float(f) for f in force_n))
        return soft_rod.solve(p.rod, q0, length, p.chamber_offset_mm, load, guess)

    def hold(self, point: np.ndarray, event: dist.Event,
             x0: np.ndarray) -> tuple[np.ndarray, float]:
        """Stepper positions that put the tip at ``point`` in the jet, and the miss (mm)."""
        force = dist.air_jet_force_n(event, 1.0, point)
        guess: list[soft_rod.RodSolution | None] = [None]

        def residual(steps: np.ndarray) -> np.ndarray:
            sol = self.tip(steps, force, guess[0])
            guess[0] = sol
            return sol.tip_mm - point

        fit = least_squares(residual, x0, bounds=(self.lower, self.upper), diff_step=1e-3,
                            xtol=1e-8)
        return fit.x, float(np.linalg.norm(fit.fun))

    def misses(self, diameter_mm: float, bar: float,
               points: np.ndarray | None = None) -> list[float]:
        """The miss (mm) at each path point (or ``points``), walked in order, warm-started."""
        event, x0, out = jet_event(self.table, diameter_mm, bar), self.start.copy(), []
        for point in self.path if points is None else points:
            steps, miss = self.hold(point, event, x0)
            if miss > HELD_MM:  # a local minimum at a bound? retry from the start pose
                steps2, miss2 = self.hold(point, event, self.start)
                steps, miss = (steps2, miss2) if miss2 < miss else (steps, miss)
            out.append(miss)
            x0 = steps
        return out

    def onset_mm(self, diameter_mm: float, bar: float) -> float:
        """How far the jet moves the tip of the robot at its start pose (mm): the plant itself
        (its consistent-tip solve of a tip-dependent load), with and without the jet."""
        tips = []
        for events in ([], [jet_event(self.table, diameter_mm, bar)]):
            robot = Pneumatic3ChamberRobot(self.params, events)
            state = robot.initial_state()
            while state.time_s < ONSET_SETTLE_S:  # the steppers reach the start pose
                state = robot.step(state, self.start, 0.01)
            tips.append(robot.tip_position_mm(state))
        return float(np.linalg.norm(tips[1] - tips[0]))

def main() -> None:
    statics = JetStatics()
    path = statics.path
    print(f"{len(path)} path points, {path[:, 0].min():.1f} to {path[:, 0].max():.1f} mm in x; "
          f"steppers {statics.lower.min():.0f}-{statics.upper.max():.0f}")

    def row(diameter: float) -> bool:
        worst = {}
        for bar in (4.0, 6.0):
            misses = statics.misses(diameter, bar)
            worst[bar] = (max(misses), sum(m > HELD_MM for m in misses))
        (m4, n4), (m6, n6) = worst[4.0], worst[6.0]
        print(f"nozzle {diameter:.3f} mm: worst miss at 4 bar {m4:5.2f} mm ({n4} points), at "
              f"6 bar {m6:5.2f} mm ({n6} points); the 4 bar onset moves the tip "
              f"{statics.onset_mm(diameter, 4.0):.1f} mm")
        return n6 == 0

    held = [d for d in DIAMETERS_MM if row(d)]
    lo = max(held)
    hi = min(d for d in DIAMETERS_MM if d > lo)
    while hi - lo > RESOLUTION_MM:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if row(mid) else (lo, mid)
    print(f"largest nozzle whose 6 bar jet the robot holds on every path point: {lo:.3f} mm "
          f"(ch6-wind: nozzle_diameter_mm = {statics.table.get('nozzle_diameter_mm', 'default')})")


if __name__ == "__main__":
    main()
