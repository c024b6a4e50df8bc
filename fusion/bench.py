"""Time per fusion update of the GTSAM fixed-lag smoother, with every sensor at its rate.

Synthetic streams on a smooth 3-D tip trajectory: EM 40 Hz, FBG-ELM 50 Hz (in bursts of
one 50 ms FBG datagram) and SLAM 30 Hz absolute positions, 6-50 ms late, and the model's
motion at each 50 Hz step (SLAM only as absolute: as relative too it would count twice).
SLAM and the ELM carry a Gauss-Markov bias (correlation 1 s and 0.5 s, half of their error
variance) and go in with a bias state each (``correlated_error = "bias"``), as in the ch. 6
scenarios; ``--no-bias`` takes them as white.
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

#: (name, rate Hz, latency s, 1-sigma mm, error correlation time s (0: white))
STREAMS = (("em", 40.0, 0.006, 0.4, 0.0), ("elm", 50.0, 0.05, 0.8, 0.5),
           ("slam", 30.0, 0.03, 0.5, 1.0))


def _truth(t: float) -> np.ndarray:
    return np.array([15 * np.sin(0.2 * t), 10 * np.sin(0.4 * t), 90.0 + 2 * np.cos(0.2 * t)])


def run(duration_s: float, lag_s: float, seed: int = 1, bias: bool = True) -> np.ndarray:
    """Seconds per update over ``duration_s`` of 50 Hz steps."""
    rng = np.random.default_rng(seed)
    rate = 50.0
    g = FixedLagGraph(FactorGraphConfig(rate_hz=rate, lag_s=lag_s), _truth(0.0))
    due = {name: 0.0 for name, *_ in STREAMS}
    b = {name: np.zeros(3) for name, *_ in STREAMS}
    times = []
    for k in range(int(duration_s * rate)):
        t = k / rate
        arrived = []
        for name, hz, latency, sigma, tau in STREAMS:
            while due[name] + latency <= t:
                white = sigma * (np.sqrt(0.5) if tau else 1.0)
                if tau:
                    phi = np.exp(-1.0 / (hz * tau))
                    b[name] = phi * b[name] + rng.normal(0, white * np.sqrt(1 - phi ** 2), 3)
                z = _truth(due[name]) + b[name] + rng.normal(0, white, 3)
                arrived.append((name, due[name], z, sigma, tau))
                due[name] += 1.0 / hz
        t0 = time.perf_counter()
        motion = _truth(t) - _truth(t - 1 / rate) + rng.normal(0, 0.02, 3) if k else None
        g.add_state(k, motion, np.eye(3) * 0.03 ** 2 if k else None)
        for name, ts, z, sigma, tau in arrived:
            cov = np.eye(3) * sigma ** 2
            if bias and tau:
                g.add_biased_position(ts, z, 0.5 * cov, 0.5 * cov, tau, name, gate_cov_mm2=cov)
            else:
                g.add_position(ts, z, cov, name)
        g.update()
        times.append(time.perf_counter() - t0)
    return np.array(times)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench fusion", description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--lag", type=float, default=2.0, help="smoother window, s (default 2)")
    ap.add_argument("--no-bias", action="store_true",
                    help="SLAM and ELM as white streams, without bias states")
    args = ap.parse_args(argv)
    dt = run(args.duration, args.lag, bias=not args.no_bias) * 1e3
    table = Table(title=f"gtsam_fixed_lag: {len(dt)} updates at 50 Hz, lag {args.lag:g} s, "
                  "EM 40 Hz + ELM 50 Hz + SLAM 30 Hz"
                  + ("" if args.no_bias else ", ELM and SLAM bias states"))
    for col in ("mean ms", "p50 ms", "p99 ms", "max ms", "target (2.0 GHz)"):
        table.add_column(col, justify="right")
    table.add_row(f"{dt.mean():.3f}", f"{np.percentile(dt, 50):.3f}",
                  f"{np.percentile(dt, 99):.3f}", f"{dt.max():.2f}", "mean ≤ 2, p99 ≤ 10")
    Console().print(table)
    return 0
