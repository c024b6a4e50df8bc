"""Bench: a 3-drive CAN bus with SYNC at 100 Hz across processes through the socketcand hub.

Starts ``hil can-hub`` and ``hil serve stepper`` as their own processes, runs the
`Cia402Master` in this process on python-can's ``socketcand`` interface, brings the drives
to OPERATION ENABLED, streams profile-position targets, and reports bus frames/s and the
SYNC-to-TPDO latency (SYNC sent -> TPDO2 of each drive received; and -> the last of the three).

First it times the emulator alone in simulated time (`measure_ticks`): the drives' 1 ms motion
ticks, with the master's SYNC, RPDOs and TPDOs delivered in-process, while every drive moves
and while the bus is idle (the simulated run's hot path).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Callable

import numpy as np
from rich.console import Console
from rich.table import Table

from devices.can_stepper.codec import CanFrame
from devices.can_stepper.driver import Cia402Master, MasterConfig, run_master_on_bus
from devices.can_stepper.emulator import DriveBus
from hil.argtypes import int_in, positive_float
from hil.links.can import open_bus
from hil.process import served

START_TIMEOUT_S = 10.0


def measure_ticks(n_drives: int = 3, sim_s: float = 10.0, sync_hz: float = 20.0,
                  tick_s: float = 1e-3) -> dict[str, float]:
    """Emulated motion ticks in simulated time: wall cost of the bus (ticks + frames in).

    The master (in-process, frames delivered at once) brings the drives to OPERATION ENABLED,
    streams targets that keep every drive moving at its profile velocity for ``sim_s``, then
    holds them for ``sim_s`` (idle bus, after 0.5 s to settle). What reaches the bus (ticks,
    frames) is recorded, then replayed on a fresh bus and timed alone, so the master's own work
    does not count. Figures: motion ticks/s of the whole bus and microseconds per drive and
    tick, moving and idle.
    """
    master = Cia402Master(MasterConfig(node_ids=tuple(range(1, n_drives + 1)),
                                       steps_per_unit=(1.0,) * n_drives,
                                       profile_velocity_steps_s=1000,
                                       profile_acceleration_steps_s2=20000))
    bus = DriveBus(n_drives)
    log: list[tuple[float, CanFrame | None]] = []  # (t, frame in) or (t, None) = a motion tick

    def deliver(frames: list[CanFrame], t_s: float) -> None:
        while frames:
            replies: list[CanFrame] = []
            for f in frames:
                log.append((t_s, f))
                replies += bus.handle(f, t_s)
            frames = [m for r in replies for m in master.on_frame(r, t_s)]

    def run(k0: int, k1: int, target: Callable[[float, int], int]) -> int:
        sync_every = round(1.0 / (sync_hz * tick_s))
        for k in range(k0, k1):
            t_s = k * tick_s
            log.append((t_s, None))
            deliver([m for r in bus.advance(t_s) for m in master.on_frame(r, t_s)], t_s)
            if k % sync_every == 0:
                for i, n in enumerate(master.config.node_ids):
                    master.set_target(n, target(t_s, i))
                deliver(master.cycle(t_s), t_s)
        return len(log)

    log.append((0.0, None))
    bus.boot(0.0)
    deliver(master.start(0.0), 0.0)
    k = 1
    while not master.all_enabled:
        run(k, k + 100, lambda t, i: 0)
        k += 100
        if k * tick_s > START_TIMEOUT_S:
            raise RuntimeError(f"drives not enabled within {START_TIMEOUT_S} s (simulated)")
    n, settle = round(sim_s / tick_s), round(0.5 / tick_s)
    marks = [len(log), run(k, k + n, lambda t, i: int(1000.0 * t) * (1 if i % 2 else -1))]
    held = [d.position_steps for d in bus.drives]
    marks.append(run(k + n, k + n + settle, lambda t, i: held[i]))
    marks.append(run(k + n + settle, k + 2 * n + settle, lambda t, i: held[i]))
    if any(d.errors for d in bus.drives):
        raise RuntimeError(f"drive errors during the bench: {[d.errors for d in bus.drives]}")

    replay = DriveBus(n_drives)
    spent: list[float] = []
    start = 0
    for stop in marks:
        t0 = time.perf_counter()
        for t_s, frame in log[start:stop]:
            if frame is None and t_s == 0.0:
                replay.boot(t_s)
            elif frame is None:
                replay.advance(t_s)
            else:
                replay.handle(frame, t_s)
        spent.append(time.perf_counter() - t0)
        start = stop
    if replay.positions_steps() != bus.positions_steps():
        raise RuntimeError("the replayed bus did not end where the recorded one did")
    moving_s, idle_s = spent[1], spent[3]
    return {"moving_ticks_per_s": n / moving_s, "moving_us": moving_s / n / n_drives * 1e6,
            "idle_ticks_per_s": n / idle_s, "idle_us": idle_s / n / n_drives * 1e6}


def measure(url: str, n_drives: int, rate_hz: float, duration_s: float) -> dict[str, float]:
    """Run the master on ``url`` for ``duration_s`` after bring-up; figures in a dict."""
    bus = open_bus(url)
    master = Cia402Master(MasterConfig(node_ids=tuple(range(1, n_drives + 1)),
                                       steps_per_unit=(1.0,) * n_drives,
                                       profile_velocity_steps_s=2000,
                                       profile_acceleration_steps_s2=4000))
    period = 1.0 / rate_hz
    tpdo2 = {0x280 + n for n in range(1, n_drives + 1)}
    st: dict[str, float] = {"t_enabled": math.nan, "sync_wall": math.nan, "frames": 0}
    per_tpdo: list[float] = []
    last_of_cycle: list[float] = []
    seen: set[int] = set()

    def measuring(now: float) -> bool:
        return not math.isnan(st["t_enabled"]) and now >= st["t_enabled"]

    def on_cycle(now: float) -> None:
        st["sync_wall"] = time.perf_counter()
        seen.clear()
        if math.isnan(st["t_enabled"]) and master.all_enabled:
            st["t_enabled"] = now + 0.2  # settle, then measure
        if measuring(now):
            st["frames"] += 3 * n_drives + 1  # RPDO1, RPDO2 per drive and SYNC sent
            for k, n in enumerate(master.config.node_ids):
                master.set_target(n, int(2000 * math.sin(2 * math.pi * 0.5 * now + k)))

    def on_frame(now: float, frame: CanFrame) -> None:
        if not measuring(now):
            return
        st["frames"] += 1
        if frame.can_id in tpdo2 and not math.isnan(st["sync_wall"]):
            dt = time.perf_counter() - st["sync_wall"]
            per_tpdo.append(dt)
            seen.add(frame.can_id)
            if len(seen) == n_drives:
                last_of_cycle.append(dt)

    def until(now: float) -> bool:
        if math.isnan(st["t_enabled"]):
            if now > START_TIMEOUT_S:
                raise RuntimeError(f"drives not enabled within {START_TIMEOUT_S} s: "
                                   f"{[d.state for d in master.drives.values()]}")
            return False
        return now >= st["t_enabled"] + duration_s

    try:
        run_master_on_bus(bus, master, period, until, on_frame, on_cycle)
    finally:
        bus.shutdown()
    lat = np.array(per_tpdo) * 1e3
    last = np.array(last_of_cycle) * 1e3
    cycles = duration_s * rate_hz
    return {
        "frames_per_s": st["frames"] / duration_s,
        "p50_ms": float(np.percentile(lat, 50)) if lat.size else math.nan,
        "p99_ms": float(np.percentile(lat, 99)) if lat.size else math.nan,
        "last_p50_ms": float(np.percentile(last, 50)) if last.size else math.nan,
        "last_p99_ms": float(np.percentile(last, 99)) if last.size else math.nan,
        "complete_cycles_pct": 100.0 * last.size / cycles,
        "tpdo_missed": float(master.stats["tpdo_missed"]),
        "emcy": float(master.stats["emcy"]),
    }


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil bench devices.can_stepper",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=positive_float, default=3.0, help="measured seconds")
    parser.add_argument("--rate", type=positive_float, default=100.0, help="SYNC rate (Hz)")
    parser.add_argument("--nodes", type=int_in(1, 127), default=3, help="drives (1..127)")
    args = parser.parse_args(argv)
    ticks = measure_ticks(args.nodes)
    sim = Table(title=f"emulated CiA 402 bus in simulated time: {args.nodes} drives, 1 ms motion "
                      "ticks, SYNC 20 Hz (in-process)")
    sim.add_column("figure")
    sim.add_column("value", justify="right")
    sim.add_row(f"motion ticks/s, {args.nodes} drives moving / idle",
                f"{ticks['moving_ticks_per_s']:.0f} / {ticks['idle_ticks_per_s']:.0f}")
    sim.add_row("us per drive-tick, moving / idle (incl. SYNC, RPDO, TPDO frames)",
                f"{ticks['moving_us']:.2f} / {ticks['idle_us']:.2f}")
    Console().print(sim)
    with served("devices.can_stepper.hub", "--port", "0", what="can-hub",
                deadline_s=START_TIMEOUT_S) as (_, addr):
        url = f"socketcand://{addr}/can0"
        with served("devices.can_stepper.serve", "--can", url, "--nodes", str(args.nodes),
                    what="serve stepper", deadline_s=START_TIMEOUT_S):
            time.sleep(0.1)  # the hub admits a client after its join grace
            r = measure(url, args.nodes, args.rate, args.duration)
    table = Table(title=f"CiA 402 bus: {args.nodes} drives, SYNC {args.rate:g} Hz, "
                        f"socketcand hub across processes, {args.duration:g} s")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("bus frames/s (SYNC + RPDO1/2 + TPDO1/2 + heartbeat)",
                  f"{r['frames_per_s']:.0f}")
    table.add_row("SYNC -> TPDO2 latency p50 / p99 (ms), each drive",
                  f"{r['p50_ms']:.2f} / {r['p99_ms']:.2f}")
    table.add_row(f"SYNC -> last of {args.nodes} TPDO2 p50 / p99 (ms)",
                  f"{r['last_p50_ms']:.2f} / {r['last_p99_ms']:.2f}")
    table.add_row("cycles with every TPDO2 (%)", f"{r['complete_cycles_pct']:.1f}")
    table.add_row("TPDOs missed (master count) / EMCY", f"{r['tpdo_missed']:.0f} / "
                  f"{r['emcy']:.0f}")
    Console().print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
