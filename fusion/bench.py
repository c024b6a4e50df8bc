"""Time per fusion update of the GTSAM fixed-lag smoother, with every sensor at its rate.

Synthetic streams on a smooth 3-D tip trajectory: EM 40 Hz, FBG-ELM 50 Hz (in bursts of
one 50 ms FBG datagram) and SLAM 30 Hz absolute positions, 6-50 ms late, and the model's
motion at each 50 Hz step (SLAM only as absolute: as relative too it would count twice), with
its per-axis scale-error state (``motion_scale_error``, as the ch. 6 scenarios; ``--no-scale``
without).
Prints the mean / p99 / max time per update (add the state, attach the
measurements, iSAM2 update, newest estimate and marginal). Target (issue 10): mean ≤ 2 ms and
p99 ≤ 10 ms on a 2-core 2.0 GHz machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from rich.console import Console
from rich.table import Table

from fusion.factor_graph import FactorGraphConfig, FixedLagGraph
from hil.argtypes import positive_float

#: (name, rate Hz, latency s, 1-sigma mm)
STREAMS = (("em", 40.0, 0.006, 0.4), ("elm", 50.0, 0.05, 0.8), ("slam", 30.0, 0.03, 0.5))


def _truth(t: float) -> np.ndarray:
    return np.array([15 * np.sin(0.2 * t), 10 * np.sin(0.4 * t), 90.0 + 2 * np.cos(0.2 * t)])


def run(duration_s: float, lag_s: float, seed: int = 1, scale: bool = True) -> np.ndarray:
    """Seconds per update over ``duration_s`` of 50 Hz steps."""
    rng = np.random.default_rng(seed)
    rate = 50.0
    g = FixedLagGraph(FactorGraphConfig(rate_hz=rate, lag_s=lag_s,
                                        motion_scale_error=0.2 if scale else 0.0,
                                        motion_error_correlation_s=2.0), _truth(0.0))
    due = {name: 0.0 for name, *_ in STREAMS}
    times = []
    for k in range(int(duration_s * rate)):
        t = k / rate
        arrived = []
        for name, hz, latency, sigma in STREAMS:
            while due[name] + latency <= t:
                z = _truth(due[name]) + rng.normal(0, sigma, 3)
                arrived.append((name, due[name], z, sigma))
                due[name] += 1.0 / hz
        t0 = time.perf_counter()
        motion = _truth(t) - _truth(t - 1 / rate) + rng.normal(0, 0.02, 3) if k else None
        g.add_state(k, motion, np.eye(3) * 0.03 ** 2 if k else None)
        for name, ts, z, sigma in arrived:
            g.add_position(ts, z, np.eye(3) * sigma ** 2, name)
        g.update()
        times.append(time.perf_counter() - t0)
    return np.array(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench fusion", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=positive_float, default=60.0,
                    help="simulated seconds (default 60)")
    ap.add_argument("--lag", type=positive_float, default=2.0,
                    help="smoother window, s (default 2)")
    ap.add_argument("--no-scale", action="store_true", help="no scale-error state on the motion")
    args = ap.parse_args(argv)
    dt = run(args.duration, args.lag, scale=not args.no_scale) * 1e3
    table = Table(title=f"gtsam_fixed_lag: {len(dt)} updates at 50 Hz, lag {args.lag:g} s, "
                  "EM 40 Hz + ELM 50 Hz + SLAM 30 Hz"
                  + ("" if args.no_scale else ", motion scale state"))
    for col in ("mean ms", "p50 ms", "p99 ms", "max ms", "target (2.0 GHz)"):
        table.add_column(col, justify="right")
    table.add_row(f"{dt.mean():.3f}", f"{np.percentile(dt, 50):.3f}",
                  f"{np.percentile(dt, 99):.3f}", f"{dt.max():.2f}", "mean ≤ 2, p99 ≤ 10")
    Console().print(table)
    return 0
