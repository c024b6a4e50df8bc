"""A one-page PNG of a run: path vs tip, tracking error over time, actuators (matplotlib, Agg)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.metrics import Table, xyz


def _plane(points_mm: np.ndarray) -> tuple[int, int]:
    """The two axes along which the points (the reference path, else the tip) spread most."""
    if len(points_mm) == 0:
        return 0, 1
    spread = np.ptp(points_mm, axis=0)
    a, b = sorted(np.argsort(spread)[-2:])
    return int(a), int(b)


def plot_run(out: str | Path, title: str, path_mm: np.ndarray, runs: dict[str, Table]) -> None:
    """Write ``out`` (PNG): one line per run (the main run first, then variants)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes_names = "xyz"
    first = next(iter(runs.values()))
    a, b = _plane(path_mm if len(path_mm) else xyz(first, "gt.tip_position_mm"))
    metric = "target.position_mm[0]" in first  # 3-D targets; else pixel targets (image tasks)
    fig, (ax_path, ax_err, ax_act) = plt.subplots(1, 3, figsize=(15, 4.6))
    if len(path_mm):
        closed = np.vstack([path_mm, path_mm[:1]])
        ax_path.plot(closed[:, a], closed[:, b], "k--", lw=1, label="reference")
    for i, (name, table) in enumerate(runs.items()):
        gt = xyz(table, "gt.tip_position_mm")
        ax_path.plot(gt[:, a], gt[:, b], lw=1.2, label=f"tip ({name})")
        if metric:
            err = np.linalg.norm(gt - xyz(table, "target.position_mm"), axis=1)
            ax_err.plot(table["t_s"], err, lw=1, label=name)
        elif i == 0 and "target.pixel_uv[0]" in table:
            for j, axis in enumerate("uv"):
                ax_err.plot(table["t_s"], table[f"target.pixel_uv[{j}]"], lw=1,
                            label=f"target {axis} (px)")
        if i == 0:
            n = sum(1 for k in table if k.startswith("gt.actuator_position["))
            for j in range(n):
                ax_act.plot(table["t_s"], table[f"gt.actuator_position[{j}]"], lw=1,
                            label=f"actuator {j}")
    ax_path.set(xlabel=f"{axes_names[a]} (mm)", ylabel=f"{axes_names[b]} (mm)",
                title="reference and true tip")
    ax_path.set_aspect("equal", adjustable="datalim")
    if metric:
        ax_err.set(xlabel="t (s)", ylabel="tracking error (mm)", yscale="log",
                   title="distance to the current target")
    else:
        ax_err.set(xlabel="t (s)", ylabel="pixel target (px)",
                   title="image target (its pixel error is in the metrics)")
    ax_act.set(xlabel="t (s)", ylabel="actuator position (plant units)",
               title=f"actuators ({next(iter(runs))})")
    for ax in (ax_path, ax_err, ax_act):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
