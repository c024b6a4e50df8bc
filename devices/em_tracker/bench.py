"""`hil bench devices.em_tracker`: the emulated Aurora at 40 Hz over a pty, polled by our driver.

Starts ``python -m devices.em_tracker.serve`` as its own process, connects `AuroraClient`
(INIT, COMM 115200, PINIT/PENA, TSTART), polls ``BX:0801`` (and ``TX:0801``) paced at 40 Hz for
``--seconds`` and reports the round trip p50/p99, frame gaps and retries in a rich table; once
on a plain pty (instant bytes) and once with ``--pace`` (UART timing at 115200 baud).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from devices.em_tracker.driver import AuroraClient
from hil.argtypes import int_in, positive_float
from hil.process import served


def _run(url: str, use_tx: bool, seconds: float, rate_hz: float) -> dict[str, float]:
    client = AuroraClient(url, use_tx=use_tx)
    t0 = time.perf_counter()
    client.connect()
    connect_s = time.perf_counter() - t0
    rtts = []
    period = 1.0 / rate_hz
    next_t = time.perf_counter()
    end = next_t + seconds
    while next_t < end:
        rtts.append(client.poll().round_trip_s)
        next_t += period
        time.sleep(max(0.0, next_t - time.perf_counter()))
    st = client.stats
    client.close()
    r = np.asarray(rtts) * 1e3
    return {"connect_ms": connect_s * 1e3, "polls": float(len(r)),
            "p50_ms": float(np.percentile(r, 50)), "p99_ms": float(np.percentile(r, 99)),
            "max_ms": float(r.max()), "lost": float(st.lost_frames),
            "repeated": float(st.repeated_frames), "retries": float(st.retries)}


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="hil bench devices.em_tracker", description=__doc__)
    ap.add_argument("--seconds", type=positive_float, default=3.0, help="seconds per run")
    ap.add_argument("--rate-hz", type=positive_float, default=40.0, help="frame rate (Hz)")
    ap.add_argument("--sensors", type=int_in(1, 4), default=4, help="6-DoF sensors (1..4)")
    args = ap.parse_args(argv)
    from rich.console import Console
    from rich.table import Table

    rows = []
    for label, extra in (("", ()), ("@115k2", ("--pace",))):
        with served("devices.em_tracker.serve", "--sensors", str(args.sensors), *extra,
                    what="em-tracker emulator") as (_, line):
            url = line.split()[0]
            rows += [(f"{name}{label}", _run(url, tx, args.seconds, args.rate_hz))
                     for name, tx in (("BX", False), ("TX", True))]
    table = Table(title=f"NDI Aurora emulator, {args.sensors} sensors, reply option 0801, "
                        f"{args.rate_hz:g} Hz polls by our driver")
    table.add_column("poll", no_wrap=True)
    for col in ("connect ms", "polls", "RTT p50 ms", "RTT p99 ms", "RTT max ms", "lost",
                "repeat", "retry"):
        table.add_column(col, justify="right")
    table.caption = ("BX/TX: plain pty (bytes instant); @115k2: pty paced like a UART at "
                     "115200 baud (10 bits/byte)")
    for name, r in rows:
        table.add_row(name, f"{r['connect_ms']:.0f}", f"{r['polls']:.0f}", f"{r['p50_ms']:.2f}",
                      f"{r['p99_ms']:.2f}", f"{r['max_ms']:.2f}", f"{r['lost']:.0f}",
                      f"{r['repeated']:.0f}", f"{r['retries']:.0f}")
    Console().print(table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
