"""Thesis benches of the catheter targeting scenarios: ``hil bench thesis.ch5-target`` / ``-pvi``.

Each runs its scenario (main run and variants, same seed) over several seeds and prints the
thesis's figure beside ours: per seed, then the mean with a 95 % confidence interval
(Student t over the seeds).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Sequence

import numpy as np
from scipy import stats

#: (metric key, label, thesis value or None) per scenario, in print order.
THESIS_ROWS: dict[str, list[tuple[str, str, float | None]]] = {
    "ch5-target": [
        ("time_per_target_mean_s", "time per target (s)", 16.9),
        ("targets_reached", "targets reached (of {n})", 5.0),
        ("tip_speed_max_mm_s", "true tip speed max (mm/s)", None),
        ("travel_distance_mm", "travel (mm)", None),
    ],
    "ch5-pvi": [
        ("targets_ablated", "targets ablated (of {n})", 12.0),
        ("time_per_ablation_mean_s", "time per targeting + ablation (s)", 7.76),
        ("time_per_target_mean_s", "time per target, true tip (s)", None),
        ("travel_per_target_mean_mm", "travel per target (mm)", 43.4),
        ("targets_reached", "targets reached, true tip (of {n})", None),
        ("ablation_true_error_mean_mm", "true error while ablating (mm)", None),
        ("ablation_impedance_max_ohm", "impedance max while ablating (Ω)", None),
    ],
}


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (Student t; 0 for one value)."""
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    if x.size == 1:
        return float(x[0]), 0.0
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()), half


def format_rows(name: str, runs: dict[str, list[dict[str, float]]]) -> str:
    """Thesis vs measured: one block per run (main, variants), one line per metric."""
    lines = []
    for run, per_seed in runs.items():
        lines.append(f"{name}{' variant ' + run if run else ''} ({len(per_seed)} seeds)")
        lines.append(f"  {'':36} {'thesis':>8}  {'measured mean ± 95 % CI':>24}  per seed")
        n = int(per_seed[0].get("targets_total", 0))
        for key, label, thesis in THESIS_ROWS[name]:
            label = label.format(n=n)
            vals = [m.get(key, math.nan) for m in per_seed]
            mean, half = mean_ci95(vals)
            ref = f"{thesis:8.2f}" if thesis is not None else f"{'-':>8}"
            seeds = " ".join(f"{v:.2f}" for v in vals)
            lines.append(f"  {label:36} {ref}  {mean:13.2f} ± {half:<8.2f}  {seeds}")
        lines.append("")
    return "\n".join(lines)


def _bench(name: str, argv: list[str]) -> int:
    from hil.run import run_with_variants
    from hil.scenario.loader import load

    ap = argparse.ArgumentParser(prog=f"hil bench thesis.{name}",
                                 description=f"{name}: thesis vs measured over seeds")
    ap.add_argument("--seeds", type=int, default=10, help="seeds 1..N (default 10)")
    ap.add_argument("--quick", action="store_true",
                    help="the scenario's [quick] smoke run (figures not comparable)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="scenario override, as for hil run")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds must be >= 1, got {args.seeds}")
    runs: dict[str, list[dict[str, float]]] = {}
    for seed in range(1, args.seeds + 1):
        sc = load(name, [*args.overrides, f"seed={seed}"], quick=args.quick)
        main, variants = run_with_variants(sc)
        runs.setdefault("", []).append(main.metrics)
        for vname, r in variants.items():
            runs.setdefault(vname, []).append(r.metrics)
        print(f"seed {seed} done", flush=True)
    print()
    print(format_rows(name, runs))
    return 0


def target_main(argv: list[str]) -> int:
    """§5.7.5: mean time per target of the 5-point autonomous targeting (thesis 16.9 s)."""
    return _bench("ch5-target", argv)


def pvi_main(argv: list[str]) -> int:
    """§5.7.8: PVI lesions ablated of 15 (thesis 12) and time per target (thesis 7.76 s)."""
    return _bench("ch5-pvi", argv)
