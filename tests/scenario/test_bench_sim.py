"""``hil bench sim`` runs, prints its figures and its time split adds up (no timing asserts)."""

from __future__ import annotations

import pytest

from hil.bench_sim import measure
from hil.cli import main


def test_bench_sim_prints_its_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["bench", "sim", "--only", "square", "--set", "duration_s=3",
                 "--repeat", "1", "--recording-s", "1"]) == 0
    text = capsys.readouterr().out
    assert "ch3-cc-square" in text and "x RT CPU" in text and "metrics vs eager" in text
    assert "where the time goes" in text and "plant" in text
    assert "rerun recording overhead" in text


def test_figures_split_the_run_by_node_and_replay_the_plant() -> None:
    f = measure("ch3-cc-circle-drives", "", 5.0, ["duration_s=3"], repeat=1)
    nodes = f.profile.by_node()
    assert {"plant", "controller", "drives", "drives_emulator", "recorder"} <= set(nodes)
    assert f.profile.calls[("plant", "sample")] > 0  # ground truth is sampled, not pushed
    assert f.plant_alone_s > 0 and f.cpu_s > 0 and f.rtf_cpu > 0
    assert f.fidelity < 1e-6  # lazy and eager stepping agree
