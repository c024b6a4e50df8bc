"""Bench: a 3-drive CAN bus with SYNC at 100 Hz across processes through the socketcand hub.

Starts ``hil can-hub`` and ``hil serve stepper`` as their own processes, runs the
`Cia402Master` in this process on python-can's ``socketcand`` interface, brings the drives
to OPERATION ENABLED, streams profile-position targets, and reports bus frames/s and the
SYNC-to-TPDO latency (SYNC sent -> TPDO2 of each drive received; and -> the last of the three).
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np
from rich.console import Console
from rich.table import Table

from devices.can_stepper.codec import CanFrame
from devices.can_stepper.driver import Cia402Master, MasterConfig, run_master_on_bus
from hil.links.can import open_bus
from hil.process import served

START_TIMEOUT_S = 10.0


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
    parser.add_argument("--duration", type=float, default=3.0, help="measured seconds")
    parser.add_argument("--rate", type=float, default=100.0, help="SYNC rate (Hz)")
    parser.add_argument("--nodes", type=int, default=3)
    args = parser.parse_args(argv)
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
