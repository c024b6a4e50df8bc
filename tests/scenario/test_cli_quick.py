"""`hil run --quick`: a scenario's [quick] overrides for a smoke run, and their validation."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hil.cli import main
from hil.errors import HilError, ScenarioError
from hil.scenario import load

ROOT = Path(__file__).resolve().parents[2]
# ch3-cc-square without its own [quick] table (each test writes its own)
SQUARE = (ROOT / "scenarios" / "ch3-cc-square.toml").read_text().split("\n[quick]")[0]


def _write(tmp_path: Path, quick: str) -> str:
    path = tmp_path / "s.toml"
    path.write_text(SQUARE + "\n" + quick)
    return str(path)


def test_quick_applies_its_overrides_and_set_wins(tmp_path: Path) -> None:
    path = _write(tmp_path, '[quick]\nduration_s = 2.0\n"controller.kp" = 0.5\n'
                            '"reference.period_s" = 4.0\n')
    full = load(path)
    assert full.duration_s != 2.0
    quick = load(path, quick=True)
    assert quick.duration_s == 2.0
    assert quick.controller.params.kp == 0.5
    assert quick.reference.period_s == 4.0
    assert load(path, ["duration_s=3.0"], quick=True).duration_s == 3.0


def test_quick_duration_caps_a_variant_s_own(tmp_path: Path) -> None:
    """A variant that sets a longer duration_s (ch6-liver's 230 s estimation half) is as short
    as the smoke run; a shorter one keeps its own; without --quick nothing changes."""
    path = _write(tmp_path, '[variants.long]\n"duration_s" = 30.0\n[variants.short]\n'
                            '"duration_s" = 1.0\n[variants.other]\n"controller.kp" = 0.5\n'
                            '[quick]\nduration_s = 2.0\n')
    quick = load(path, quick=True)
    assert {k: v.duration_s for k, v in quick.variants.items()} == {
        "long": 2.0, "short": 1.0, "other": 2.0}
    assert load(path).variants["long"].duration_s == 30.0


def test_quick_run_is_marked_in_the_json(tmp_path: Path) -> None:
    path = _write(tmp_path, '[quick]\nduration_s = 1.0\n"metrics.start_s" = 0.0\n')
    out = tmp_path / "m.json"
    assert main(["run", path, "--quick", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["overrides"] == ["--quick"]
    assert doc["metrics"]["control_steps"] <= 21  # 1 s at 20 Hz
    assert main(["validate", path, "--quick"]) == 0


@pytest.mark.parametrize(("quick", "key"), [
    ('[quick]\n"controller.kp" = -1.0\n', "quick -> controller"),
    ('[quick]\n"controler.kp" = 1.0\n', "quick -> controler"),
    ('quick = 3\n', "'quick'"),
    ('[quick]\n"variants.x.seed" = 2\n', "quick.variants.x.seed"),
])
def test_a_bad_quick_table_is_refused_without_quick_too(tmp_path: Path, quick: str,
                                                        key: str) -> None:
    if quick.startswith("quick ="):  # a top-level key must come before the tables
        path = tmp_path / "s.toml"
        path.write_text(quick + SQUARE)
        path_s = str(path)
    else:
        path_s = _write(tmp_path, quick)
    with pytest.raises(ScenarioError, match=key) as err:
        load(path_s)
    assert str(tmp_path) in str(err.value)
    assert main(["validate", path_s]) == 2


def test_quick_without_a_quick_table_is_a_clear_error(tmp_path: Path) -> None:
    path = _write(tmp_path, "")
    with pytest.raises(HilError, match=r"--quick needs a \[quick\] table"):
        load(path, quick=True)
    assert main(["run", path, "--quick"]) == 2


SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_every_shipped_scenario_has_a_quick_run_that_validates(path: Path) -> None:
    """`hil run --quick NAME` works for every scenario (the thesis bench's smoke run)."""
    quick = load(str(path), quick=True)
    full = load(str(path))
    assert quick.duration_s <= min(full.duration_s, 60.0)


def test_every_shipped_smoke_run_has_a_metrics_window() -> None:
    """Each scenario's --quick run, main and variants, ends after its metrics start: a smoke
    run with an empty window warns and gives no figures to look at."""
    for path in sorted((ROOT / "scenarios").glob("*.toml")):
        sc = load(str(path), quick=True)
        for name, run in [("main", sc), *sc.variants.items()]:
            assert run.duration_s > run.metrics.start_s, (path.name, name)
