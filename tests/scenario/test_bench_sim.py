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


def test_an_only_that_matches_nothing_is_refused(capsys: pytest.CaptureFixture[str]) -> None:
    """No run at all (not even the recording's), and the names it could have matched."""
    assert main(["bench", "sim", "--only", "nosuch"]) == 2
    captured = capsys.readouterr()
    assert "matches no scenario" in captured.err and "ch3-cc-square" in captured.err
    assert "rerun recording overhead" not in captured.out


def test_figures_split_the_run_by_node_and_replay_the_plant() -> None:
    f = measure("ch3-cc-circle-drives", "", 5.0, ["duration_s=3"], repeat=1)
    nodes = f.profile.by_node()
    assert {"plant", "controller", "drives", "drives_emulator", "recorder"} <= set(nodes)
    assert f.profile.calls[("plant", "sample")] > 0  # ground truth is sampled, not pushed
    assert f.plant_alone_s > 0 and f.cpu_s > 0 and f.rtf_cpu > 0
    assert f.fidelity < 1e-6  # lazy and eager stepping agree
    assert f.physics_mm == 0.0  # the CC body replayed lazily and eagerly: the same floats


def test_plant_replay_follows_the_drive_track() -> None:
    """The replay feeds the plant the drives' logged tracks: the plant alone moves as in the
    run, not still (its inputs would be lost without them)."""
    from hil.bench_sim import LoggingProfiler, _scenario, replay_plant
    from hil.clock import SimClock
    from hil.runtime import Runtime
    from hil.scenario.assemble import assemble

    sc = _scenario("ch3-cc-circle-drives", "", ["duration_s=3"])
    clock = SimClock()
    prof = LoggingProfiler(clock, "plant")
    rt = Runtime(assemble(sc).graph, clock, sc.seed, profiler=prof)
    rt.run(sc.duration_s)
    assert any(kind == "track" for _, kind, _, _ in prof.log.events)
    _, tips = replay_plant(sc, prof.log)
    _, eager = replay_plant(sc, prof.log, eager=True)
    truth = rt.contexts["plant"].state.published[1].tip_position_mm
    assert tips.shape[0] > 10 and float(abs(tips[-1] - truth).max()) == 0.0
    assert float(abs(tips - tips[0]).max()) > 1.0  # it moved (mm)
    assert (tips == eager).all()
