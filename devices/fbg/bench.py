"""``hil bench devices.fbg``: sustained FBG scan rate and loss, emulator process -> driver.

For each scan rate (default 1 kHz and 5 kHz, helical fiber, 1 channel x 16 gratings) it starts
``python -m devices.fbg.serve`` as its own process sending to a loopback UDP socket here, feeds
every datagram to `FbgDriver` for a few seconds, and reports the received scan rate, frame
losses/duplicates/reordering from the frame counter, and the driver's time per datagram and per
scan (decode plus building one FbgPeaks message per scan, as the driver node does).
"""

from __future__ import annotations

import argparse
import re
import socket
import subprocess
import sys
import time
from dataclasses import dataclass

from rich.console import Console
from rich.table import Table

from devices.fbg.driver import FbgDriver
from devices.fbg.messages import FbgPeaks
from hil.argtypes import positive_float
from hil.process import served

READY = re.compile(r"maintenance <- udp://([\d.]+):(\d+)")
RCVBUF_BYTES = 8 * 1024 * 1024


@dataclass(frozen=True)
class BenchResult:
    """One run's figures."""

    rate_hz: float
    fiber: str
    duration_s: float
    datagrams: int
    scans: int
    scans_per_datagram: int
    sustained_hz: float
    lost: int
    duplicated: int
    out_of_order: int
    bad: int
    decode_us_per_datagram: float
    decode_us_per_scan: float


def run_one(rate_hz: float, duration_s: float, fiber: str = "helical_16",
            timeout_s: float = 10.0) -> BenchResult:
    """Serve at ``rate_hz`` for ``duration_s`` and decode everything it sends."""
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.5)
    port = rx.getsockname()[1]
    driver = FbgDriver()
    decode_s = 0.0
    first_t = last_t = 0.0
    spd = 0
    with rx, served("devices.fbg.serve", "--dest", f"127.0.0.1:{port}", "--maintenance-port",
                    "0", "--rate", str(rate_hz), "--fiber", fiber, "--duration",
                    str(duration_s + 1.0), what="fbg serve", deadline_s=timeout_s,
                    stderr=subprocess.DEVNULL) as (_, line):
        if not READY.search(line):
            raise RuntimeError(f"fbg serve did not start: {line!r}")
        deadline = time.monotonic() + timeout_s
        t_end = None
        while time.monotonic() < deadline:
            try:
                data = rx.recv(65535)
            except TimeoutError:
                if t_end is not None:
                    break
                continue
            now = time.perf_counter()
            t0 = time.perf_counter()
            batch = driver.feed(data)
            if batch is not None:  # what the driver node does: one FbgPeaks per scan
                for f in range(batch.t_device_s.shape[0]):
                    FbgPeaks(t_sample_s=float(batch.t_device_s[f]),
                             wavelength_nm=batch.wavelength_nm[f],
                             frame_counter=int(batch.scan_counter[f]))
            decode_s += time.perf_counter() - t0
            if batch is None:
                continue
            spd = batch.t_device_s.shape[0]
            if driver.stats.datagrams == 1:
                first_t = now
                t_end = now + duration_s
            last_t = now
            if t_end is not None and now >= t_end:
                break
    s = driver.stats
    span = max(last_t - first_t, 1e-9)
    # scans between the first and last datagram's arrival: (n - 1) datagrams' worth
    sustained = (s.scans - spd) / span if s.datagrams > 1 else 0.0
    return BenchResult(rate_hz, fiber, span, s.datagrams, s.scans, spd, sustained,
                       s.lost_frames, s.duplicated_frames, s.out_of_order_frames, s.bad_packets,
                       1e6 * decode_s / max(s.datagrams, 1), 1e6 * decode_s / max(s.scans, 1))


def main(argv: list[str]) -> int:
    """Print the bench table (and a warning line if any run lost datagrams); returns 0."""
    ap = argparse.ArgumentParser(prog="hil bench devices.fbg", description=__doc__)
    ap.add_argument("--rates", type=positive_float, nargs="+", default=[1000.0, 5000.0])
    ap.add_argument("--duration", type=positive_float, default=3.0, help="seconds per rate")
    ap.add_argument("--fiber", default="helical_16")
    args = ap.parse_args(argv)
    results = [run_one(r, args.duration, args.fiber) for r in args.rates]
    table = Table(title=f"FBG interrogator, SmartScan UDP, {args.fiber}: emulator process -> "
                        "driver on loopback")
    for col in ("scan Hz", "scans/dgram", "s", "datagrams", "scans", "sustained Hz", "lost",
                "dup", "reordered", "bad", "driver µs/dgram", "driver µs/scan"):
        table.add_column(col, justify="right")
    for r in results:
        table.add_row(f"{r.rate_hz:g}", str(r.scans_per_datagram), f"{r.duration_s:.2f}",
                      str(r.datagrams), str(r.scans), f"{r.sustained_hz:.1f}", str(r.lost),
                      str(r.duplicated), str(r.out_of_order), str(r.bad),
                      f"{r.decode_us_per_datagram:.1f}", f"{r.decode_us_per_scan:.2f}")
    console = Console(width=max(Console().width, 130))
    console.print(table)
    bad = [r for r in results if r.lost or r.datagrams == 0]
    if bad:
        console.print(f"[red]loss or no data at {', '.join(f'{r.rate_hz:g} Hz' for r in bad)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
