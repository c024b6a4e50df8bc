"""Reference paths, polyline distance, the reference node's timing, and schema conversion."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pytest

from hil.errors import HilError, ScenarioError
from hil.nodes import ReferenceNode
from hil.paths import BUILTIN, builtin_path, csv_path, polyline_distance
from hil.scenario.model import ReferenceSpec
from hil.schema import parse_dataclass


@pytest.mark.parametrize("name", sorted(BUILTIN))
def test_builtin_paths_start_at_offset_and_fit_the_size(name: str) -> None:
    pts = builtin_path(name, 500, 30.0, "xy", (1.0, 2.0, 3.0))
    assert pts.shape == (500, 3)
    assert np.allclose(pts[0], [1.0, 2.0, 3.0])
    assert np.allclose(pts[:, 2], 3.0)
    extent = pts.max(axis=0) - pts.min(axis=0)
    assert 0.45 * 30 < max(extent[:2]) <= 30.0 + 1e-9


def test_square_in_xz_plane_matches_fig_3_6() -> None:
    pts = builtin_path("square", 400, 10.0, "xz", (0.0, 0.0, 65.0))
    assert pts[:, 0].min() == pytest.approx(0.0) and pts[:, 0].max() == pytest.approx(10.0)
    assert pts[:, 2].min() == pytest.approx(55.0) and pts[:, 2].max() == pytest.approx(65.0)
    assert np.allclose(pts[:, 1], 0.0)


def test_polyline_distance_against_hand_cases() -> None:
    square = np.array([[0, 0, 0], [10, 0, 0], [10, 10, 0], [0, 10, 0]], dtype=float)
    pts = np.array([[5, -2, 0], [5, 5, 0], [12, 12, 0], [0, 0, 3]], dtype=float)
    d = polyline_distance(pts, square, closed=True)
    assert np.allclose(d, [2.0, 5.0, np.hypot(2, 2), 3.0])
    # open: the closing edge (0,10)-(0,0) is not part of the path
    assert polyline_distance(np.array([[-1.0, 5.0, 0.0]]), square, closed=False)[0] == \
        pytest.approx(np.hypot(1, 5))


def test_csv_path_and_its_errors(tmp_path: Path) -> None:
    p = tmp_path / "p.csv"
    p.write_text("x_mm,y_mm,z_mm\n0,0,0\n1,2,3\n")
    assert np.allclose(csv_path(p, 2.0, (0, 0, 1)), [[0, 0, 1], [2, 4, 7]])
    p.write_text("0,0,0\n1,2\n")
    with pytest.raises(HilError, match=r"p\.csv:2: expected 3 columns"):
        csv_path(p, 1.0, (0, 0, 0))
    with pytest.raises(HilError, match="cannot read"):
        csv_path(tmp_path / "missing.csv", 1.0, (0, 0, 0))


def test_reference_moves_at_constant_speed_and_counts_cycles() -> None:
    spec = ReferenceSpec(path="square", size_mm=10.0, period_s=40.0, cycles=2, points=400)
    path = builtin_path("square", 400, 10.0, "xz", (0, 0, 0))
    node = ReferenceNode("ref", path, True, spec)
    p0, _, c0 = node.target_at(0.0)
    p10, _, _ = node.target_at(10.0)
    _, _, c1 = node.target_at(45.0)
    end, _, c_end = node.target_at(100.0)
    assert np.allclose(p0, [0, 0, 0]) and np.allclose(p10, [10, 0, 0])
    assert (c0, c1, c_end) == (0, 1, 1)
    assert np.allclose(end, [0, 0, 0])


def test_waypoint_mode_holds_each_point() -> None:
    pts = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    node = ReferenceNode("ref", pts, False, ReferenceSpec(mode="waypoints", dwell_s=2.0))
    assert [node.target_at(t)[1] for t in (0.0, 1.9, 2.0, 5.9, 7.0)] == [0, 0, 1, 2, 2]


@dataclass(frozen=True)
class Inner:
    gain: float = 1.0


@dataclass(frozen=True)
class Outer:
    name: str
    mode: Literal["a", "b"] = "a"
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    inner: Inner = Inner()
    tags: list[str] | None = None


def test_schema_converts_and_rejects() -> None:
    got = parse_dataclass(Outer, {"name": "n", "xyz": [1, 2, 3], "inner": {"gain": 2}}, "", "f")
    assert got == Outer("n", "a", (1.0, 2.0, 3.0), Inner(2.0))
    cases = [({"name": 1}, "key 'name': expected a string"),
             ({"name": "n", "inner": {"gian": 1}}, "did you mean 'inner.gain'"),
             ({"name": "n", "xyz": [1, 2]}, "a list of 3 values"),
             ({"name": "n", "mode": "c"}, "one of 'a', 'b'"),
             ({}, "key 'name': expected a string (required)"),
             ({"name": "n", "inner": {"gain": True}}, "inner.gain': expected a number")]
    for data, needle in cases:
        with pytest.raises(ScenarioError) as err:
            parse_dataclass(Outer, data, "", "f.toml")
        assert needle in str(err.value)
        assert str(err.value).startswith("f.toml: ")


def test_reach_times_and_waypoint_metrics() -> None:
    from hil.metrics import compute, reach_times
    from hil.scenario.model import MetricsSpec

    t = np.arange(10) * 0.5
    index = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2], dtype=float)
    err = np.array([3, 2, 0.5, 0.1, 4, 0.9, 0.2, 5, 4, 3], dtype=float)
    reached, total = reach_times(t, index, err, tolerance_mm=1.0)
    assert (reached, total) == ([1.0, 0.5], 3)  # target 2 is never reached
    table = {"t_s": t, "target.index": index, "target.cycle": np.zeros(10)}
    for i in range(3):
        table[f"gt.tip_position_mm[{i}]"] = err if i == 0 else np.zeros(10)
        table[f"target.position_mm[{i}]"] = np.zeros(10)
    m = compute(table, np.array([[0.0, 0, 0], [1, 0, 0]]), False,
                MetricsSpec(reach_tolerance_mm=1.0))
    assert (m["targets_total"], m["targets_reached"], m["reach_time_mean_s"]) == (3, 2, 0.75)
    assert m["tracking_error_max_mm"] == 5.0
    assert m["tracking_error_rmse_mm"] == pytest.approx(np.sqrt(np.mean(err**2)))
