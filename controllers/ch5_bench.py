"""``hil bench thesis.ch5-infinity`` and ``thesis.ch5-teleop``: the catheter rows of chapter 5.

* ch5-infinity (§5.7.6): one run of ``ch5-infinity`` with its variants (same seed): the path
  deviation of the learned PCC model (main run) and of the CC model (variant ``cc_model``), mean
  and max, beside the thesis (0.62 / 2.34 mm vs 1.23 / 4.02 mm), and the issue's criterion
  (learned mean <= 0.62 mm and <= 0.6x CC's).
* ch5-teleop (§5.4.4, Table 5.1): ``ch5-teleop`` for N seeds (each seed is another scripted
  operator, and the same seed drives both controllers): missed proportion and distance to the
  target during ablation, model-free (main run) vs model-based (variant ``cc_model``), as the
  mean over seeds with its 95 % confidence interval (Student t), and the paired difference.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence

import numpy as np

from hil.argtypes import non_negative_int

THESIS_INFINITY = {"learned_pcc": (0.62, 2.34), "cc_model": (1.23, 4.02)}
THESIS_TELEOP = {"missed_fraction": (0.519, 0.333), "ablation_distance_mean_mm": (6.94, 5.61)}
CC_VARIANT = "cc_model"


def mean_ci95(values: Sequence[float]) -> tuple[float, float]:
    """(mean, half-width of its 95 % confidence interval, Student t); NaN half-width for n < 2."""
    from scipy import stats

    x = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if x.size == 0:
        return math.nan, math.nan
    if x.size < 2:
        return float(x.mean()), math.nan
    half = float(stats.t.ppf(0.975, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return float(x.mean()), half


def _progress() -> tuple[object, Callable[[str, float], Callable[[float], None]]]:
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    bar = Progress(TextColumn("[bold]{task.description}[/]"), BarColumn(),
                   TextColumn("{task.completed:.0f}/{task.total:.0f} s sim"), TimeElapsedColumn())

    def task(label: str, total: float) -> Callable[[float], None]:
        tid = bar.add_task(label, total=total)
        return lambda t: bar.update(tid, completed=t)

    return bar, task


def _run(name: str, overrides: list[str], label: str,
         task: Callable[[str, float], Callable[[float], None]]) -> dict[str, dict[str, float]]:
    """Metrics of the main run ('') and of each variant of one scenario run."""
    from hil.errors import HilError
    from hil.run import run_with_variants
    from hil.scenario.loader import load

    sc = load(name, overrides)
    if CC_VARIANT not in sc.variants:
        raise HilError(f"{name}: no [variants.{CC_VARIANT}] to compare with")
    main, variants = run_with_variants(
        sc, progress_for=lambda v, s: task(f"{label}{' ' + v if v else ''}", s.duration_s))
    return {"": main.metrics} | {n: r.metrics for n, r in variants.items()}


def infinity_main(argv: list[str]) -> int:
    """Learned PCC vs CC on the catheter's "∞" (§5.7.6), one run with variants."""
    ap = argparse.ArgumentParser(prog="hil bench thesis.ch5-infinity",
                                 description=infinity_main.__doc__)
    ap.add_argument("--seed", type=non_negative_int, default=None,
                    help="override the scenario's seed")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: one loop (figures not comparable)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    over = (["duration_s=70", "reference.cycles=1"] if args.quick else []) + args.overrides \
        + ([f"seed={args.seed}"] if args.seed is not None else [])
    bar, task = _progress()
    with bar:  # type: ignore[attr-defined]
        runs = _run("ch5-infinity", over, "ch5-infinity", task)
    pcc, cc = runs[""], runs[CC_VARIANT]
    print("ch5-infinity (thesis §5.7.6): path deviation of the true tip from the ∞ (mm), "
          "EM feedback, commands through the CiA 402 drives")
    print(f"{'model':<36}{'mean':>8}{'max':>8}   thesis mean / max")
    for label, m, key in (("learned PCC (main)", pcc, "learned_pcc"),
                          (f"CC model ({CC_VARIANT})", cc, "cc_model")):
        th = THESIS_INFINITY[key]
        print(f"{label:<36}{m['path_deviation_mean_mm']:8.3f}{m['path_deviation_max_mm']:8.3f}"
              f"   {th[0]:.2f} / {th[1]:.2f}")
    for name, m in runs.items():
        if name not in ("", CC_VARIANT):
            print(f"{'variant ' + name:<36}{m['path_deviation_mean_mm']:8.3f}"
                  f"{m['path_deviation_max_mm']:8.3f}")
    ratio = pcc["path_deviation_mean_mm"] / cc["path_deviation_mean_mm"]
    ok = pcc["path_deviation_mean_mm"] <= 0.62 and ratio <= 0.6
    print(f"learned / CC mean = {ratio:.2f} (thesis {0.62 / 1.23:.2f}); criterion mean <= 0.62 mm "
          f"and <= 0.6x CC: {'holds' if ok else 'does NOT hold'}")
    return 0


def teleop_main(argv: list[str]) -> int:
    """Model-free vs model-based teleoperation over N operator seeds (Table 5.1)."""
    ap = argparse.ArgumentParser(prog="hil bench thesis.ch5-teleop",
                                 description=teleop_main.__doc__)
    ap.add_argument("--seeds", type=int, default=10, help="operators (seeds), default 10")
    ap.add_argument("--first-seed", type=non_negative_int, default=1)
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: 2 seeds, 30 s each (figures not comparable)")
    ap.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds must be >= 1")
    n = 2 if args.quick else args.seeds
    over = (["duration_s=30"] if args.quick else []) + args.overrides
    keys = tuple(THESIS_TELEOP)
    per: dict[str, dict[str, list[float]]] = {"": {k: [] for k in keys},
                                              CC_VARIANT: {k: [] for k in keys}}
    bar, task = _progress()
    with bar:  # type: ignore[attr-defined]
        for seed in range(args.first_seed, args.first_seed + n):
            runs = _run("ch5-teleop", [*over, f"seed={seed}"], f"ch5-teleop seed {seed}", task)
            for who in per:
                for k in keys:
                    per[who][k].append(float(runs[who].get(k, math.nan)))
    seeds = f"seeds {args.first_seed}..{args.first_seed + n - 1}"
    print(f"ch5-teleop (thesis §5.4.4, Table 5.1), {n} scripted operators ({seeds}), the same "
          f"seeds for both controllers; mean ± 95 % CI over operators")
    print(f"{'index':<34}{'model-based (CC)':>22}{'model-free':>22}{'paired diff':>20}"
          f"   thesis model-based -> model-free")
    for k in keys:
        scale, unit = (100.0, "%") if k == "missed_fraction" else (1.0, "mm")
        cc_m, cc_h = mean_ci95(per[CC_VARIANT][k])
        mf_m, mf_h = mean_ci95(per[""][k])
        diff = np.asarray(per[""][k]) - np.asarray(per[CC_VARIANT][k])
        d_m, d_h = mean_ci95(list(diff))
        th = THESIS_TELEOP[k]
        print(f"{k + ' (' + unit + ')':<34}{scale * cc_m:13.2f} ± {scale * cc_h:5.2f}"
              f"{scale * mf_m:15.2f} ± {scale * mf_h:5.2f}{scale * d_m:13.2f} ± {scale * d_h:5.2f}"
              f"   {scale * th[0]:.2f} -> {scale * th[1]:.2f}")
    better = [np.nanmean(per[""][k]) < np.nanmean(per[CC_VARIANT][k]) for k in keys]
    print(f"model-free below model-based on the mean of both indices: "
          f"{'holds' if all(better) else 'does NOT hold'} "
          "(" + ", ".join(f"{k}: {'yes' if b else 'no'}"
                          for k, b in zip(keys, better, strict=True)) + ")")
    print("ablation distance = mean true distance while within the 2 mm tolerance (the thesis's "
          "subjects ablated at any distance, by foot pedal)")
    return 0
