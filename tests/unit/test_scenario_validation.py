"""Schema rules that hold for every table (finite floats, unit ranges), the loader's checks and
warnings, the path CSV, and the relative change of a comparison. No run, no graph: fast."""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from hil.errors import HilError, ScenarioError
from hil.paths import csv_path
from hil.run import relative_change_pct
from hil.scenario import load
from hil.scenario.loader import warnings
from hil.schema import MAX_RATE_HZ, field_docs, parse_dataclass, unit_of

ROOT = Path(__file__).resolve().parents[2]
CIRCLE = str(ROOT / "scenarios" / "ch3-cc-circle.toml")


@dataclass(frozen=True)
class _Params:
    gain: float = 1.0
    limits_mm: tuple[float, ...] = (1.0, 2.0)
    end_s: float = math.inf
    rate_hz: float = 10.0
    latency_s: float = 0.0
    reply_jitter_s: float = 0.0
    drop_probability: float = 0.0
    bound: float | None = None


@pytest.mark.parametrize(("data", "key", "expected"), [
    ({"gain": math.nan}, "t.gain", "a finite number"),
    ({"gain": math.inf}, "t.gain", "a finite number"),
    ({"limits_mm": [0.0, -math.inf]}, "t.limits_mm[1]", "a finite number"),
    ({"end_s": math.nan}, "t.end_s", "a number (inf allowed)"),
    ({"bound": math.nan}, "t.bound", "a finite number"),
    ({"rate_hz": 0.0}, "t.rate_hz", "a rate in Hz"),
    ({"rate_hz": 2 * MAX_RATE_HZ}, "t.rate_hz", "a rate in Hz"),
    ({"latency_s": -1e-3}, "t.latency_s", "a latency in s, >= 0"),
    ({"reply_jitter_s": -1.0}, "t.reply_jitter_s", "a jitter in s, >= 0"),
    ({"drop_probability": 1.5}, "t.drop_probability", "a probability"),
])
def test_every_float_field_is_finite_and_in_its_units_range(data: dict[str, float], key: str,
                                                            expected: str) -> None:
    with pytest.raises(ScenarioError) as info:
        parse_dataclass(_Params, data, "t", "f.toml")
    assert info.value.key == key and info.value.file == "f.toml"
    assert expected in info.value.expected


def test_inf_is_kept_where_the_default_is_inf() -> None:
    assert parse_dataclass(_Params, {"end_s": math.inf}, "t").end_s == math.inf
    assert parse_dataclass(_Params, {"rate_hz": MAX_RATE_HZ}, "t").rate_hz == MAX_RATE_HZ


@pytest.mark.parametrize(("override", "key", "expected"), [
    ("seed=-1", "seed", "an integer >= 0"),
    ("duration_s=inf", "duration_s", "a finite number"),
    ("plant.length_mm=inf", "plant.length_mm", "a finite number"),
    ("reference.offset_mm=[nan,0,0]", "reference.offset_mm[0]", "a finite number"),
    ("controller.beta=nan", "controller.beta", "a finite number"),
    ("controller.max_step=[50.0, inf, 50.0]", "controller.max_step[1]", "a finite number"),
    ("physics_rate_hz=1e12", "physics_rate_hz", "<= 1e+06"),
    ("plant.length_mm=-1", "plant.length_mm", "length_mm must be > 0"),
    ("reference.size_mm=0", "reference.size_mm", "> 0"),
    ("metrics.start_s=-1", "metrics.start_s", ">= 0"),
    ('disturbances=[{kind="payload", start_s=nan}]', "disturbances[0].start_s", "finite"),
    ('disturbances=[{kind="payload", mass_g=inf}]', "disturbances[0].mass_g", "finite"),
    ('disturbances=[{kind="payload", start_s=-1.0}]', "disturbances[0].start_s", ">= 0"),
])
def test_scenario_values_run_would_reject_name_their_key(override: str, key: str,
                                                         expected: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load(CIRCLE, [override])
    assert info.value.key == key
    assert expected in str(info.value)
    assert info.value.file == CIRCLE


@pytest.mark.parametrize("field", ["latency_s", "jitter_s"])
@pytest.mark.parametrize("value", ["nan", "-1e-3", "inf"])
def test_device_latency_and_jitter_finite_and_not_negative(field: str, value: str) -> None:
    for device in ("fbg_interrogator", "ndi_aurora", "tip_camera"):
        with pytest.raises(ScenarioError) as info:
            load(CIRCLE, [f'devices.d.type="{device}"', f"devices.d.{field}={value}"])
        assert info.value.key == f"devices.d.{field}"


def test_a_bad_value_in_a_variant_names_the_variant(tmp_path: Path) -> None:
    scen = tmp_path / "s.toml"
    text = Path(CIRCLE).read_text().replace(
        "[variants.realistic_plant]\n", '[variants.realistic_plant]\n"controller.beta" = nan\n')
    scen.write_text(text)
    with pytest.raises(ScenarioError) as info:
        load(str(scen))
    assert info.value.key == "variants.realistic_plant -> controller.beta"
    assert "a finite number" in str(info.value)


def test_an_empty_variant_says_why_and_how_to_drop_variants() -> None:
    with pytest.raises(ScenarioError) as info:
        load(CIRCLE, ["variants.realistic_plant={}"])
    assert info.value.key == "variants.realistic_plant"
    assert "main run again" in str(info.value) and "variants={}" in str(info.value)
    assert load(CIRCLE, ["variants={}"]).variants == {}


def test_a_typo_in_a_table_name_gets_a_did_you_mean() -> None:
    with pytest.raises(ScenarioError) as info:
        load(CIRCLE, ["controler.kp=1.0"])
    assert info.value.key == "controler"
    assert "did you mean [controller]" in str(info.value)
    with pytest.raises(ScenarioError, match="did you mean 'seed'"):
        load(CIRCLE, ["seeed=1"])
    with pytest.raises(ScenarioError, match=r"did you mean \[reference\]"):
        load(CIRCLE, ["refrence.path=\"circle\""])


def test_an_empty_metrics_window_is_a_warning_for_main_and_variants() -> None:
    assert warnings(load(CIRCLE)) == []
    found = warnings(load(CIRCLE, ["duration_s=5"]))
    assert len(found) == 2  # main and the realistic_plant variant
    assert "metrics window is empty" in found[0] and "variants.realistic_plant" in found[1]


def test_relative_change_is_variant_minus_main_over_main() -> None:
    # a variant 1.86x worse than the main run is +86 %, one half as large -50 %
    change = relative_change_pct({"err": 1.86, "dev": 0.5, "zero": 1.0, "control_steps": 9.0},
                                 {"err": 1.0, "dev": 1.0, "zero": 0.0, "control_steps": 3.0})
    assert change == pytest.approx({"err": 86.0, "dev": -50.0})
    assert relative_change_pct({"err": -2.0}, {"err": -1.0}) == pytest.approx({"err": -100.0})


# -- path CSV ----------------------------------------------------------------------------------

def _csv(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "p.csv"
    p.write_text(text)
    return p


def test_csv_three_columns_with_a_header_in_any_order(tmp_path: Path) -> None:
    p = _csv(tmp_path, "z_mm,x_mm,y_mm\n3,1,2\n6,4,5\n")
    assert np.allclose(csv_path(p, 1.0, (0, 0, 0)), [[1, 2, 3], [4, 5, 6]])
    p = _csv(tmp_path, "y,z,x\n2,3,1\n")
    with pytest.raises(HilError, match="at least 2 points"):
        csv_path(p, 1.0, (0, 0, 0))
    p = _csv(tmp_path, "# a comment\n1,2,3\n4,5,6\n")  # no header: x, y, z
    assert np.allclose(csv_path(p, 2.0, (0, 0, 1)), [[2, 4, 7], [8, 10, 13]])


@pytest.mark.parametrize(("plane", "header", "expected"), [
    ("xz", "", [[1, 0, 2], [3, 0, 4]]),
    ("xy", "", [[1, 2, 0], [3, 4, 0]]),
    ("yz", "u,v\n", [[0, 1, 2], [0, 3, 4]]),
    ("xz", "z_mm,x_mm\n", [[2, 0, 1], [4, 0, 3]]),  # named by the plane's own axes
    ("xz", "y,x\n", [[2, 0, 1], [4, 0, 3]]),  # x, y read as the plane's (u, v)
])
def test_csv_two_columns_lie_in_the_reference_plane(tmp_path: Path, plane: str, header: str,
                                                    expected: list[list[float]]) -> None:
    p = _csv(tmp_path, header + "1,2\n3,4\n")
    assert np.allclose(csv_path(p, 1.0, (0, 0, 0), plane=plane), expected)


def test_csv_size_mm_rescales_the_largest_extent_then_scale_multiplies(tmp_path: Path) -> None:
    p = _csv(tmp_path, "x,y,z\n0,0,0\n4,2,0\n2,-1,1\n")  # extents 4, 3, 1
    pts = csv_path(p, 1.0, (0, 0, 0), size_mm=20.0)
    assert np.max(pts.max(axis=0) - pts.min(axis=0)) == pytest.approx(20.0)
    assert np.allclose(pts[1], [20, 10, 0])
    pts = csv_path(p, 0.5, (1, 0, 0), size_mm=20.0)
    assert np.allclose(pts[1], [11, 5, 0])


@pytest.mark.parametrize(("text", "match"), [
    ("0,0,0\nnan,1,2\n", r"p\.csv:2: expected finite numbers"),
    ("0,0,0\n1,inf,2\n", r"p\.csv:2: expected finite numbers"),
    ("0,0,0\n1,2\n", r"p\.csv:2: expected 3 columns"),
    ("0,0,0\n1,a,2\n", r"p\.csv:2: expected numbers"),
    ("a,b,c\n1,2,3\n4,5,6\n", r"p\.csv:1: header .* does not name the columns"),
    ("1,2,3,4\n", r"p\.csv:1: expected 3 columns .* or 2"),
    ("1,1\n1,1\n", "all points are the same"),
])
def test_csv_errors_name_the_file_and_line(tmp_path: Path, text: str, match: str) -> None:
    with pytest.raises(HilError, match=match):
        csv_path(_csv(tmp_path, text), 1.0, (0, 0, 0), size_mm=5.0)


def test_csv_from_set_resolves_from_the_cwd_and_from_the_file_from_its_folder(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from hil.scenario.assemble import reference_path

    (tmp_path / "here").mkdir()
    (tmp_path / "here" / "p.csv").write_text("0,0\n10,0\n10,10\n")
    (tmp_path / "scen").mkdir()
    scen = tmp_path / "scen" / "s.toml"
    scen.write_text((ROOT / "scenarios" / "ch3-cc-circle.toml").read_text()
                    .replace('path = "circle"', 'path = "q.csv"').replace("size_mm = 30.0", ""))
    (tmp_path / "scen" / "q.csv").write_text("0,0,0\n1,2,3\n")
    monkeypatch.chdir(tmp_path / "here")
    sc = load(str(scen), ["reference.path=p.csv", "reference.offset_mm=[0,0,0]"])
    assert Path(sc.reference.path) == tmp_path / "here" / "p.csv"
    pts, closed = reference_path(sc)
    assert np.allclose(pts[2], [10, 10, 0]) and not closed  # 2 columns in plane "xy"
    sc = load(str(scen), ["reference.offset_mm=[0,0,0]"])  # the file's own: from its folder
    pts, _ = reference_path(sc)
    assert np.allclose(pts, [[0, 0, 0], [1, 2, 3]])
    with pytest.raises(HilError, match=r"p\.csv:2: expected finite"):
        (tmp_path / "here" / "p.csv").write_text("0,0\nnan,0\n")
        reference_path(load(str(scen), ["reference.path=p.csv"]))


def test_builtin_size_defaults_to_10_mm_and_csv_keeps_its_own() -> None:
    assert load(CIRCLE, ["reference.size_mm=12"]).reference.size_mm == 12.0
    assert load(CIRCLE, ["reference.path=\"square\""]).reference.size_mm == 30.0
    sq = load(str(ROOT / "scenarios" / "ch3-cc-square.toml"))
    assert sq.reference.size_mm == 10.0


# -- hil list --params documentation ------------------------------------------------------------

def test_every_scenario_table_key_has_a_description_and_unit_where_it_has_one() -> None:
    from hil.scenario import model

    for cls in (model.ScenarioHeader, model.ReferenceSpec, model.MetricsSpec,
                model.OutputsSpec, model.Disturbance):
        for name, _hint, _default, unit, desc in field_docs(cls):
            assert desc, f"{cls.__name__}.{name} has no docstring"
            if name.endswith(("_s", "_mm", "_hz")):
                assert unit and f"({unit})" in desc or unit in desc, (cls.__name__, name, desc)
    assert unit_of("latency_s") == "s" and unit_of("rate_hz") == "Hz"
    assert unit_of("profile_velocity_steps_s") == "steps/s" and unit_of("kp") == ""
