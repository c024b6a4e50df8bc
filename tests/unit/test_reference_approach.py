"""``reference.approach_s``: the target holds the first point, then moves; the hold is cycle 1."""

from __future__ import annotations

import numpy as np
import pytest

from hil.errors import ParamError
from hil.nodes import ReferenceNode
from hil.paths import builtin_path
from hil.scenario.model import ReferenceSpec


def test_approach_holds_the_first_point_in_cycle_one() -> None:
    spec = ReferenceSpec(path="square", size_mm=10.0, period_s=40.0, cycles=2, approach_s=10.0)
    node = ReferenceNode("ref", builtin_path("square", 400, 10.0, "xz", (0, 0, 0)), True, spec)
    held = [node.target_at(t) for t in (0.0, 5.0, 10.0)]
    assert all(np.allclose(p, [0, 0, 0]) and i == 0 and c == 0 for p, i, c in held)
    p20, _, c20 = node.target_at(20.0)  # 10 s into the walk: a quarter of the 40 mm square
    assert np.allclose(p20, [10, 0, 0]) and c20 == 0
    assert node.target_at(49.9)[2] == 0 and node.target_at(50.0)[2] == 1  # cycle 1 = 50 s
    end, _, c_end = node.target_at(200.0)
    assert np.allclose(end, [0, 0, 0]) and c_end == 1


def test_approach_must_be_a_time() -> None:
    with pytest.raises(ParamError, match="approach_s"):
        ReferenceSpec(approach_s=-1.0)
