"""``hil bench plant``: physics throughput of the plants, native vs FMU actuator.

Measures, on this machine, steps per second of the chamber actuator (native Python vs the
compiled FMU through fmpy), warm-started rod solves per second, and the real-time factor of
whole plants: the realistic soft robot (actuator at the physics rate >= 1 kHz, rod body at
>= 100 Hz), the same with the FMU actuator, the ideal CC plant and the catheter. Commands change
at 20 Hz like the thesis's control loop (a deterministic sweep, no RNG).
"""

from __future__ import annotations

import argparse
import functools
import math
import sys
import time
from collections.abc import Callable

import numpy as np
from rich.console import Console
from rich.table import Table

from devices.physics import chamber
from devices.physics.catheter_plant import CatheterPlantParams, CatheterRobot
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot

TARGET_RTF = 20.0


@functools.lru_cache(maxsize=4)
def _staircase(k: int) -> np.ndarray:
    t = k / 20.0
    return np.array([700 + 600 * math.sin(0.7 * t), 700 + 600 * math.sin(0.7 * t + 2.1),
                     700 + 600 * math.sin(0.7 * t + 4.2)])


def _command(t_s: float) -> np.ndarray:
    """A 20 Hz staircase sweeping the three steppers around the workspace (steps), as a 20 Hz
    controller's latest command (computed once per control step)."""
    return _staircase(math.floor(t_s * 20.0 + 1e-9))


def _time_plant(model: object, seconds: float, rate_hz: float,
                command: Callable[[float], np.ndarray]) -> tuple[float, float]:
    """(steps/s wall, steps/s CPU) stepping ``model`` for ``seconds`` simulated at ``rate_hz``."""
    dt = 1.0 / rate_hz
    state = model.initial_state()  # type: ignore[attr-defined]
    n = int(round(seconds * rate_hz))
    t0, c0 = time.perf_counter(), time.process_time()
    for k in range(n):
        state = model.step(state, command(k * dt), dt)  # type: ignore[attr-defined]
        model.tip_position_mm(state)  # type: ignore[attr-defined]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    close = getattr(model, "close", None)
    if close is not None:
        close(state)
    return n / wall, n / max(cpu, 1e-9)


def _actuators(seconds: float, rate_hz: float, fmu: str) -> dict[str, float]:
    p = Pneumatic3ChamberParams()
    cp = p.chamber
    lim = (p.max_actuator_speed, p.lower_limits, p.upper_limits)
    dt, n = 1.0 / rate_hz, int(seconds * rate_hz)
    state = chamber.equilibrium(cp, p.lower_limits)
    t0 = time.perf_counter()
    for k in range(n):
        state = chamber.step(cp, state, _command(k * dt), dt, *lim)
    native = n / (time.perf_counter() - t0)
    from devices.physics.fmu_plant import FmuChamberActuator

    act = FmuChamberActuator(fmu, cp, *lim)
    slave, fstate = act.open(p.lower_limits)
    t0 = time.perf_counter()
    for k in range(n):
        fstate = act.step(slave, _command(k * dt), dt)
    fmu_rate = n / (time.perf_counter() - t0)
    slave.close()
    agree = float(np.max(np.abs(np.concatenate([state.pressure_kpa - fstate.pressure_kpa,
                                                state.volume_mm3 - fstate.volume_mm3]))))
    return {"native": native, "fmu": fmu_rate, "agree": agree}


def main(argv: list[str]) -> int:
    """Print the plant physics figures as a table; returns 0."""
    ap = argparse.ArgumentParser(prog="hil bench plant", description=__doc__)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--rate-hz", type=float, default=1000.0, help="physics (actuator) rate")
    ap.add_argument("--body-rate-hz", type=float, default=100.0, help="rod solve rate")
    ap.add_argument("--fmu", default="builtin", help="actuator FMU (default: build ours)")
    args = ap.parse_args(argv)
    console = Console()
    sec, rate = args.seconds, args.rate_hz

    act = _actuators(sec, rate, args.fmu)
    table = Table(title=f"plant physics ({sec:g} s simulated, physics {rate:g} Hz, "
                        f"rod body {args.body_rate_hz:g} Hz)")
    for col in ("what", "steps/s", "x real time (wall)", "x real time (CPU)"):
        table.add_column(col, justify="right" if col != "what" else "left")
    table.add_row("chamber actuator, native Python", f"{act['native']:,.0f}",
                  f"{act['native'] / rate:,.1f}x", "")
    table.add_row("chamber actuator, FMU (fmpy)", f"{act['fmu']:,.0f}",
                  f"{act['fmu'] / rate:,.1f}x", "")
    plants = {
        "soft robot ideal (cc, Eq. 6.41)": Pneumatic3ChamberParams(),
        "soft robot real (rod, native)": Pneumatic3ChamberParams(
            body="rod", actuator="native", body_rate_hz=args.body_rate_hz),
        "soft robot real (rod, FMU)": Pneumatic3ChamberParams(
            body="rod", actuator=f"fmu:{args.fmu}", body_rate_hz=args.body_rate_hz),
    }
    worst, worst_cpu = math.inf, math.inf
    for name, params in plants.items():
        steps, cpu = _time_plant(Pneumatic3ChamberRobot(params), sec, rate, _command)
        if "real " in name:
            worst, worst_cpu = min(worst, steps / rate), min(worst_cpu, cpu / rate)
        table.add_row(name, f"{steps:,.0f}", f"{steps / rate:,.1f}x", f"{cpu / rate:,.1f}x")
    cath = CatheterRobot(CatheterPlantParams())
    steps, cpu = _time_plant(cath, sec, rate, lambda t: np.array(
        [0.3 * math.sin(0.5 * t), 0.5 * math.sin(0.2 * t), 5 * math.sin(0.1 * t)]))
    table.add_row("EP catheter (PCC 8, phantom)", f"{steps:,.0f}", f"{steps / rate:,.1f}x",
                  f"{cpu / rate:,.1f}x")
    console.print(table)
    console.print(f"native vs FMU actuator max difference: {act['agree']:.3g} "
                  "(kPa / mm^3, same inputs)")
    ok = worst >= TARGET_RTF
    console.print(f"realistic soft robot: {worst:.1f}x real time wall clock, {worst_cpu:.1f}x "
                  f"per CPU second ({'meets' if ok else 'BELOW'} the {TARGET_RTF:g}x target on "
                  "the wall clock; other load on the machine lowers the wall figure)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
