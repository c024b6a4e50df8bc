"""Metrics computed from the trace table only, so that anyone can recompute them from the CSV.

Tracking error (§6.6.3): distance from the true tip to the current target at each control step.
Path deviation (§6.6.3): distance from the true tip to the closest point of the reference
polyline. Both are summarised as mean, RMSE and max, overall and per path cycle; with a reach
tolerance, the time to bring the tip within it of each new target is reported too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.paths import polyline_distance
from hil.scenario.model import MetricsSpec

Table = dict[str, NDArray[np.float64]]


def xyz(table: Table, prefix: str) -> NDArray[np.float64]:
    """Stack ``prefix[0..2]`` columns into (n, 3)."""
    return np.column_stack([table[f"{prefix}[{i}]"] for i in range(3)])


def summary(name: str, values: NDArray[np.float64]) -> dict[str, float]:
    """Mean, RMSE and max of a non-empty error series (mm)."""
    if len(values) == 0:
        return {}
    return {f"{name}_mean_mm": float(np.mean(values)),
            f"{name}_rmse_mm": float(np.sqrt(np.mean(values**2))),
            f"{name}_max_mm": float(np.max(values))}


def reach_times(t: NDArray[np.float64], index: NDArray[np.float64], err: NDArray[np.float64],
                tolerance_mm: float) -> tuple[list[float], int]:
    """Seconds from each target's appearance until the error first drops to ``tolerance_mm``.

    Returns the times of the targets that were reached and the number of targets seen.
    """
    starts = np.flatnonzero(np.concatenate([[True], np.diff(index) != 0]))
    ends = np.concatenate([starts[1:], [len(t)]])
    reached = []
    for s, e in zip(starts, ends, strict=True):
        inside = np.flatnonzero(err[s:e] <= tolerance_mm)
        if len(inside):
            reached.append(float(t[s + inside[0]] - t[s]))
    return reached, len(starts)


def compute(table: Table, path_mm: NDArray[np.float64], closed: bool,
            spec: MetricsSpec) -> dict[str, float]:
    """All metrics of one run, from its trace table."""
    t = table["t_s"]
    keep = t >= spec.start_s
    if not np.any(keep):
        return {"control_steps": 0.0}
    gt = xyz(table, "gt.tip_position_mm")[keep]
    target = xyz(table, "target.position_mm")[keep]
    err = np.linalg.norm(gt - target, axis=1)
    dev = polyline_distance(gt, path_mm, closed)
    out: dict[str, float] = {"control_steps": float(np.count_nonzero(keep))}
    if spec.tracking_error:
        out |= summary("tracking_error", err)
    if spec.path_deviation:
        out |= summary("path_deviation", dev)
    if spec.per_cycle:
        cycles = table["target.cycle"][keep]
        for c in np.unique(cycles):
            sel = cycles == c
            tag = f"cycle{int(c) + 1}."
            if spec.tracking_error:
                out |= {tag + k: v for k, v in summary("tracking_error", err[sel]).items()}
            if spec.path_deviation:
                out |= {tag + k: v for k, v in summary("path_deviation", dev[sel]).items()}
    if spec.reach_tolerance_mm > 0:
        reached, total = reach_times(t[keep], table["target.index"][keep], err,
                                     spec.reach_tolerance_mm)
        out["targets_total"] = float(total)
        out["targets_reached"] = float(len(reached))
        if reached:
            out["reach_time_mean_s"] = float(np.mean(reached))
    return out
