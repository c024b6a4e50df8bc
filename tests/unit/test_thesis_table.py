"""`hil bench thesis.scenarios`: claims file checks, expressions over a run's JSON, verdicts."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from hil.errors import HilError
from hil.thesis import (
    DEFAULT_CLAIMS,
    MARKER_END,
    MARKER_START,
    evaluate,
    load_claims,
    lookup,
    replace_between_markers,
    run_missing_calibrations,
    table_markdown,
    verdict,
)

ROOT = Path(__file__).resolve().parents[2]
DOC = {"metrics": {"target1.final_pixel_error_px": 4.0, "pixel_error_rmse_px_cycle1": 20.0,
                   "pixel_error_rmse_px_cycle3": 5.0, "none": None},
       "comparisons": {"cc": {"metrics": {"tracking_error_mean_mm": 2.0}}},
       "estimators": {"gtsam": {"position_rmse_mm": 0.5}}}


def test_lookup_takes_the_longest_name_at_each_level() -> None:
    assert lookup(DOC, "metrics.target1.final_pixel_error_px") == 4.0
    assert lookup(DOC, "comparisons.cc.metrics.tracking_error_mean_mm") == 2.0
    assert math.isnan(lookup(DOC, "metrics.absent"))
    assert math.isnan(lookup(DOC, "metrics.none"))  # null in the JSON: not computed
    assert math.isnan(lookup(DOC, "metrics"))  # a table is not a number


def test_expressions_ratios_percentages_and_functions() -> None:
    ratio = "{metrics.pixel_error_rmse_px_cycle3} / {metrics.pixel_error_rmse_px_cycle1}"
    assert evaluate(ratio, DOC) == pytest.approx(0.25)
    pct = "100 * (1 - {estimators.gtsam.position_rmse_mm} / " \
          "{comparisons.cc.metrics.tracking_error_mean_mm})"
    assert evaluate(pct, DOC) == pytest.approx(75.0)
    assert evaluate("max({metrics.target1.final_pixel_error_px}, 7, -2)", DOC) == 7.0
    assert math.isnan(evaluate("{metrics.absent} / 2", DOC))
    assert math.isnan(evaluate("1 / ({metrics.target1.final_pixel_error_px} - 4)", DOC))


def test_verdicts() -> None:
    assert verdict(5.0, "<= 5.4") == "yes" and verdict(5.5, "<= 5.4") == "NO"
    assert verdict(70.0, ">= 68.9") == "yes" and verdict(0.3, "< 0.25") == "NO"
    assert verdict(math.nan, "<= 1") == "n/a" and verdict(1.0, "") == "-"


def test_the_shipped_claims_file_is_valid_and_names_real_scenarios() -> None:
    claims = load_claims(ROOT / DEFAULT_CLAIMS)
    assert len(claims.claims) >= 20
    shipped = {p.stem for p in (ROOT / "scenarios").glob("*.toml")}
    assert {c.scenario for c in claims.claims} <= shipped


def test_the_shipped_calibrations_are_registered_and_named_by_their_scenarios() -> None:
    from hil import registry

    claims = load_claims(ROOT / DEFAULT_CLAIMS)
    assert [c.name for c in claims.calibrations] == ["fbg-shape", "catheter-pcc"]  # in order
    for cal in claims.calibrations:
        assert cal.name in registry.names("calibrations")
        # one of its scenarios loads that very file (ch5-infinity needs fbg-shape through
        # catheter-pcc, which trains on its shapes)
        assert any(Path(cal.file).name in (ROOT / "scenarios" / f"{name}.toml").read_text()
                   for name in cal.scenarios)


def test_a_calibration_runs_only_when_needed_and_a_failure_is_said(tmp_path: Path) -> None:
    text = ('[[calibration]]\nname = "no-such-calibration"\nfile = "{f}"\n'
            'scenarios = ["s1"]\n')
    said: list[str] = []
    made = tmp_path / "made.json"
    made.write_text("{}")
    for file, names, calls in ((made, ["s1"], 0), (tmp_path / "gone.json", ["s2"], 0),
                               (tmp_path / "gone.json", ["s1"], 2)):
        claims_file = tmp_path / "c.toml"
        claims_file.write_text(text.format(f=file))
        said.clear()
        run_missing_calibrations(load_claims(claims_file).calibrations, names, said.append)
        assert len(said) == calls  # "missing: running ..." then "failed ...", never raised
    assert "no-such-calibration failed" in said[1]
    bad = tmp_path / "bad.toml"
    bad.write_text('[[calibration]]\nname = "x"\nfile = "f"\n')
    with pytest.raises(HilError, match="calibration 1: expected a table with name, file"):
        load_claims(bad)


@pytest.mark.parametrize(("text", "message"), [
    ('[[claim]]\nscenario = "a"\nexperiment = "e"\nthesis = "t"\nours = "import os"\n',
     "not an arithmetic expression"),
    ('[[claim]]\nscenario = "a"\nexperiment = "e"\nthesis = "t"\nours = "__import__(1)"\n',
     "the only functions are"),
    ('[[claim]]\nscenario = "a"\nexperiment = "e"\nthesis = "t"\nours = "{x}"\nholds = "~ 1"\n',
     "holds = '~ 1'"),
    ('[[claim]]\nscenario = "a"\nexperiment = "e"\nthesis = "t"\nours = "{x}"\nunits = "mm"\n',
     "unknown key(s) ['units']"),
    ('[[claim]]\nscenario = "a"\nexperiment = "e"\nours = "{x}"\n', "'thesis' must be"),
    ('[claims]\n', "unknown table(s)"),
    ('[[claim]\n', "not valid TOML"),
])
def test_bad_claims_files_name_the_file_row_and_key(tmp_path: Path, text: str,
                                                    message: str) -> None:
    f = tmp_path / "claims.toml"
    f.write_text(text)
    with pytest.raises(HilError) as err:
        load_claims(f)
    assert str(f) in str(err.value) and message in str(err.value)


def test_table_and_readme_markers(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[[claim]]\nscenario = "s"\nexperiment = "cycle 3"\nthesis = "5.4 px"\n'
                 'ours = "{metrics.pixel_error_rmse_px_cycle3}"\nunit = "px"\nholds = "<= 5.4"\n'
                 '[[claim]]\nscenario = "t"\nexperiment = "other"\nthesis = "1"\nours = "{a}"\n')
    md = table_markdown(load_claims(f), {"s": DOC, "t": "calibration missing"}, quick=False)
    assert "| cycle 3 | `s` | 5.4 px | 5.000 px | <= 5.4 | yes |" in md
    assert "not run: calibration missing" in md
    readme = f"intro\n{MARKER_START}\nold table\n{MARKER_END}\nrest\n"
    new = replace_between_markers(readme, md, "README.md")
    assert "old table" not in new and md in new and new.endswith(f"{MARKER_END}\nrest\n")
    with pytest.raises(HilError, match="expected the markers"):
        replace_between_markers("no markers", md, "README.md")


def test_jobs_give_the_same_documents_and_table(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                                ) -> None:
    from hil.thesis import main

    monkeypatch.chdir(ROOT)  # scenario names resolve against the checkout
    f = tmp_path / "c.toml"
    f.write_text('[[claim]]\nscenario = "ch3-cc-square"\nexperiment = "square"\nthesis = "-"\n'
                 'ours = "{metrics.tracking_error_mean_mm}"\nunit = "mm"\n'
                 '[[claim]]\nscenario = "ch3-cc-circle"\nexperiment = "circle"\nthesis = "-"\n'
                 'ours = "{metrics.tracking_error_mean_mm}"\nunit = "mm"\n')
    for jobs in ("1", "2"):
        assert main(["--claims", str(f), "--quick", "--out", str(tmp_path / jobs),
                     "--jobs", jobs]) == 0
    for name in ("ch3-cc-square.json", "ch3-cc-circle.json", "thesis.md"):
        assert (tmp_path / "1" / name).read_bytes() == (tmp_path / "2" / name).read_bytes()
    with pytest.raises(HilError, match="--jobs 0"):
        main(["--claims", str(f), "--quick", "--jobs", "0"])
