"""controllers.image_path: the settled figures score the last control step on each point."""

from __future__ import annotations

import numpy as np

from controllers.image_path import dwell_ends


def test_dwell_ends_marks_the_last_step_on_each_point_and_cycle() -> None:
    index = np.array([0, 0, 0, 1, 1, 2, 0, 0, 1, 1, 1], dtype=float)
    cycle = np.array([0, 0, 0, 0, 0, 0, 1, 1, 1, 1, 1], dtype=float)
    ends = dwell_ends(index, cycle)
    assert ends.tolist() == [False, False, True, False, True, True,
                             False, True, False, False, True]


def test_a_one_point_path_has_one_end_per_cycle() -> None:
    index = np.zeros(6)
    cycle = np.array([0, 0, 0, 1, 1, 1], dtype=float)  # the same point, a new cycle
    assert dwell_ends(index, cycle).tolist() == [False, False, True, False, False, True]
    assert dwell_ends(np.zeros(0), np.zeros(0)).tolist() == []
