"""``reference.approach_s``: cycle 1 is longer by the approach; later cycles are full laps."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import ParamError
from hil.nodes import ReferenceNode
from hil.paths import builtin_path
from hil.scenario.model import ReferenceSpec


def test_approach_lengthens_cycle_one_and_the_walk_goes_on() -> None:
    spec = ReferenceSpec(path="square", size_mm=10.0, period_s=40.0, cycles=2, approach_s=10.0)
    node = ReferenceNode("ref", builtin_path("square", 400, 10.0, "xz", (0, 0, 0)), True, spec)
    p0, _, c0 = node.target_at(0.0)
    p10, _, c10 = node.target_at(10.0)  # the target walks from t = 0: a quarter of the square
    assert np.allclose(p0, [0, 0, 0]) and np.allclose(p10, [10, 0, 0]) and c0 == c10 == 0
    assert node.target_at(49.9)[2] == 0 and node.target_at(50.0)[2] == 1  # cycle 1 = 50 s
    p50, _, _ = node.target_at(50.0)  # cycle 2 starts a quarter lap in, as cycle 1's lap did
    assert np.allclose(p50, p10)
    end, _, c_end = node.target_at(200.0)  # after 10 + 2 x 40 s it holds where the walk ended
    assert np.allclose(end, p10) and c_end == 1


def test_without_approach_the_walk_is_unchanged() -> None:
    spec = ReferenceSpec(path="square", size_mm=10.0, period_s=40.0, cycles=2)
    node = ReferenceNode("ref", builtin_path("square", 400, 10.0, "xz", (0, 0, 0)), True, spec)
    assert node.target_at(45.0)[2] == 1 and np.allclose(node.target_at(100.0)[0], [0, 0, 0])


def test_approach_must_be_a_time() -> None:
    with pytest.raises(ParamError, match="approach_s"):
        ReferenceSpec(approach_s=-1.0)
