"""`hil run --plot` draws every kind of task: 3-D paths and pixel targets (no 3-D reference)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from hil.cli import main
from hil.plots import plot_run

ROOT = Path(__file__).resolve().parents[2]


def test_plot_of_a_short_path_run(tmp_path: Path) -> None:
    out = tmp_path / "square.png"
    argv = ["run", str(ROOT / "scenarios" / "ch3-cc-square.toml"), "--set", "duration_s=3",
            "--plot", str(out)]
    assert main(argv) == 0
    assert out.stat().st_size > 10_000


def test_plot_of_pixel_targets_without_a_3d_reference(tmp_path: Path) -> None:
    t = np.linspace(0.0, 2.0, 41)
    table = {"t_s": t, "target.pixel_uv[0]": 200 + 10 * t, "target.pixel_uv[1]": 200 - 5 * t}
    for i, col in enumerate((np.sin(t), np.cos(t), 90 + 0 * t)):
        table[f"gt.tip_position_mm[{i}]"] = col
        table[f"gt.actuator_position[{i}]"] = 100 * t * (i + 1)
    out = tmp_path / "pixels.png"
    plot_run(out, "pixel targets", np.empty((0, 3)), {"this run": table})
    assert out.stat().st_size > 10_000
