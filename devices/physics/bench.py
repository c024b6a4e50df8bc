"""``hil bench plant``: physics throughput of the plants, native vs FMU actuator.

Measures the plants the way the simulator drives them: the model ``advance``s at the physics
rate (1 kHz) between samples, with the command held between 20 Hz control updates (a
deterministic sweep, no RNG), and the outputs (tip, rotation, backbone) are evaluated at each
sample: (a) at 1 kHz, like an FBG interrogator reading the shape (the rod body, a zero-order
hold at ``body_rate_hz``, then solves at most once per body tick), and (b) at 20 Hz, like the
control loop alone. Prints real-time factors, costs per sample / physics step / rod solve, the
targets of issue 8, and the native-vs-FMU chamber actuator agreement.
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
from hil.argtypes import positive_float, positive_int

TARGET_ROD_RTF = 20.0
"""Rod-body soft robot, case (a), on the users' reference machine (issue 8)."""
TARGET_CATHETER_RTF = 10.0
"""Catheter, case (a), on the reference machine."""
REFERENCE_SLOWDOWN = 3.4
"""How much slower the reference machine (2 cores, 2.0 GHz) ran the same code."""


@functools.lru_cache(maxsize=4)
def _staircase(k: int) -> np.ndarray:
    t = k / 20.0
    return _message_array([700 + 600 * math.sin(0.7 * t), 700 + 600 * math.sin(0.7 * t + 2.1),
                           700 + 600 * math.sin(0.7 * t + 4.2)])


def _message_array(values: list[float]) -> np.ndarray:
    """A read-only array, like an `ActuatorCommand`'s ``position`` (what the node passes)."""
    arr = np.array(values)
    arr.setflags(write=False)
    return arr


def _command(t_s: float) -> np.ndarray:
    """A 20 Hz staircase sweeping the three steppers around the workspace (steps), as a 20 Hz
    controller's latest command (computed once per control step, read-only)."""
    return _staircase(math.floor(t_s * 20.0 + 1e-9))


class _Timed:
    """Wraps a rod model's ``_solve`` to count solves and their CPU time."""

    def __init__(self, model: object) -> None:
        self.calls, self.cpu_s = 0, 0.0
        self._real = getattr(model, "_solve", None)
        if self._real is not None:
            model._solve = self  # type: ignore[attr-defined]

    def __call__(self, *args: object) -> object:
        c0 = time.process_time()
        try:
            return self._real(*args)  # type: ignore[misc]
        finally:
            self.cpu_s += time.process_time() - c0
            self.calls += 1


@functools.lru_cache(maxsize=4)
def _catheter_step(k: int) -> np.ndarray:
    t = k / 20.0
    return _message_array([0.3 * math.sin(0.5 * t), 0.5 * math.sin(0.2 * t),
                           5 * math.sin(0.1 * t)])


def _catheter_command(t_s: float) -> np.ndarray:
    """Knob, rotation and insertion sweeps as a 20 Hz controller's latest command (computed
    once per control step, read-only)."""
    return _catheter_step(math.floor(t_s * 20.0 + 1e-9))


def _time_plant(model: object, seconds: float, rate_hz: float, sample_hz: float,
                command: Callable[[float], np.ndarray]) -> dict[str, float]:
    """Advance ``model`` between samples at ``sample_hz`` (tip, rotation, backbone read at each)
    for ``seconds`` simulated at the physics rate ``rate_hz``, the command held between
    20 Hz control updates. Returns wall/CPU real-time factors and costs per sample/step/solve."""
    dt = 1.0 / rate_hz
    n_total = int(round(seconds * rate_hz))
    per_sample = max(1, int(round(rate_hz / sample_hz)))
    per_command = max(1, int(round(rate_hz / 20.0)))
    state = model.initial_state()  # type: ignore[attr-defined]
    timed = _Timed(model)
    advance = model.advance  # type: ignore[attr-defined]
    tip, rot, bb = (model.tip_position_mm, model.tip_rotation,  # type: ignore[attr-defined]
                    model.backbone_mm)  # type: ignore[attr-defined]
    k, samples = 0, 0
    t0, c0 = time.perf_counter(), time.process_time()
    while k < n_total:
        cmd = command(k * dt)
        n = min(per_sample - k % per_sample, per_command - k % per_command, n_total - k)
        state = advance(state, cmd, n, dt)
        k += n
        if k % per_sample == 0:
            tip(state)
            rot(state)
            bb(state, 20)
            samples += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    close = getattr(model, "close", None)
    if close is not None:
        close(state)
    sim = n_total * dt
    return {"rtf_wall": sim / wall, "rtf_cpu": sim / max(cpu, 1e-9),
            "us_sample": 1e6 * cpu / max(samples, 1), "us_step": 1e6 * cpu / n_total,
            "solves": timed.calls, "us_solve": 1e6 * timed.cpu_s / max(timed.calls, 1)}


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
    ap.add_argument("--seconds", type=positive_float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=positive_int, default=3,
                    help="timed runs per plant and case; the best is shown (default 3)")
    ap.add_argument("--rate-hz", type=positive_float, default=1000.0,
                    help="physics (actuator) rate")
    ap.add_argument("--body-rate-hz", type=positive_float, default=100.0, help="rod solve rate")
    ap.add_argument("--fmu", default="builtin", help="actuator FMU (default: build ours)")
    ap.add_argument("--fbg-hz", type=positive_float, default=1000.0,
                    help="sample rate of case (a), like an FBG interrogator reading the shape")
    args = ap.parse_args(argv)
    console = Console(width=max(Console().width, 130))
    sec, rate = args.seconds, args.rate_hz

    act = _actuators(sec, rate, args.fmu)
    act_table = Table(title=f"chamber actuator alone, step by step at {rate:g} Hz")
    for col in ("what", "steps/s", "x real time (wall)"):
        act_table.add_column(col, justify="right" if col != "what" else "left")
    act_table.add_row("chamber actuator, native Python", f"{act['native']:,.0f}",
                      f"{act['native'] / rate:,.1f}x")
    act_table.add_row("chamber actuator, FMU (fmpy)", f"{act['fmu']:,.0f}",
                      f"{act['fmu'] / rate:,.1f}x")
    plants: dict[str, tuple[object, Callable[[float], np.ndarray], float]] = {
        "soft robot ideal (cc, Eq. 6.41)": (Pneumatic3ChamberRobot(Pneumatic3ChamberParams()),
                                            _command, 0.0),
        "soft robot real (rod, native)": (Pneumatic3ChamberRobot(Pneumatic3ChamberParams(
            body="rod", actuator="native", body_rate_hz=args.body_rate_hz)), _command,
            TARGET_ROD_RTF),
        "soft robot real (rod, FMU)": (Pneumatic3ChamberRobot(Pneumatic3ChamberParams(
            body="rod", actuator=f"fmu:{args.fmu}", body_rate_hz=args.body_rate_hz)), _command,
            TARGET_ROD_RTF),
        "EP catheter (PCC 8, phantom)": (CatheterRobot(CatheterPlantParams()), _catheter_command,
                                         TARGET_CATHETER_RTF),
    }
    cases = (("a", args.fbg_hz, "outputs at the FBG rate"), ("b", 20.0, "outputs at 20 Hz"))
    verdicts = []
    for case, hz, what in cases:
        table = Table(title=f"({case}) {what}: tip + rotation + backbone every "
                            f"{1e3 / hz:g} ms; physics {rate:g} Hz, rod body "
                            f"{args.body_rate_hz:g} Hz, {sec:g} s simulated")
        for col in ("plant", "x real time (CPU)", "x real time (wall)", "us/sample",
                    "us/physics step", "rod solves", "us/solve"):
            table.add_column(col, justify="left" if col == "plant" else "right")
        for name, (model, command, target) in plants.items():
            runs = [_time_plant(model, sec, rate, hz, command) for _ in range(args.repeat)]
            r = max(runs, key=lambda run: run["rtf_cpu"])  # best of N: other load only adds
            solves = f"{r['solves']:.0f}" if r["solves"] else ""
            per_solve = f"{r['us_solve']:.0f}" if r["solves"] else ""
            table.add_row(name, f"{r['rtf_cpu']:,.1f}x", f"{r['rtf_wall']:,.1f}x",
                          f"{r['us_sample']:.1f}", f"{r['us_step']:.2f}", solves, per_solve)
            if case == "a" and target:
                here = target * REFERENCE_SLOWDOWN
                ok = r["rtf_cpu"] >= here
                verdicts.append(f"{name}: {r['rtf_cpu']:.1f}x per CPU second in (a); target "
                                f"{target:g}x on the reference machine = {here:g}x here: "
                                f"{'met' if ok else 'NOT met'}")
        console.print(table)
    console.print(act_table)
    console.print(f"native vs FMU actuator max difference: {act['agree']:.3g} "
                  "(kPa / mm^3, same inputs)")
    for line in verdicts:
        console.print(line)
    console.print(f"(reference machine: 2 cores at 2.0 GHz, taken as {REFERENCE_SLOWDOWN:g}x "
                  "slower than the machine these targets were set on; real-time factors per CPU "
                  "second, since other load on the machine lowers the wall figure)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
