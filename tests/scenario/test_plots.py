"""`hil run --plot` draws every kind of task: 3-D paths and pixel targets (no 3-D reference)."""

from __future__ import annotations

from pathlib import Path

import pytest

from hil.cli import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("scenario", ["ch3-cc-square", "ch4-p2p"])
def test_plot_of_a_short_run(tmp_path: Path, scenario: str) -> None:
    out = tmp_path / f"{scenario}.png"
    argv = ["run", str(ROOT / "scenarios" / f"{scenario}.toml"), "--set", "duration_s=3",
            "--plot", str(out)]
    assert main(argv) == 0
    assert out.stat().st_size > 10_000
