"""The task protocol: a component with a target output, metrics from the trace, and its
error series for plots."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from hil.components import Component
from hil.messages import Message, Target
from hil.metrics import Table, xyz
from hil.scenario.model import MetricsSpec

FloatArray = NDArray[np.float64]


class Task(Component):
    """Base of a task factory: ``add`` returns ``{"target": path[, "feedback": input]}``;
    ``metrics`` scores a run's trace against ground truth."""

    #: The target message type the task publishes (the controller's ``target`` input).
    target_type: ClassVar[type[Message]] = Target

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        raise NotImplementedError

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        """Points to draw and to measure path deviation against, and whether they close."""
        return np.zeros((0, 3)), False

    @classmethod
    def series(cls, table: Table, params: Any) -> TaskSeries | None:
        """The task's error at every trace row, on ground truth (for plots); None without a
        3-D target. Image tasks override it with the pixel error of the true projection."""
        if "target.position_mm[0]" not in table:
            return None
        actual, goal = xyz(table, "gt.tip_position_mm"), xyz(table, "target.position_mm")
        return TaskSeries("tracking error", "mm", np.linalg.norm(actual - goal, axis=1),
                          actual, goal)


@dataclass(frozen=True)
class TaskSeries:
    """A task's error over a run (one value per trace row), and what it compares."""

    what: str
    """What the error is ("tracking error", "pixel error")."""
    unit: str
    """Its unit ("mm", "px")."""
    error: FloatArray
    """(n,) distance of ``actual`` to ``goal``; NaN where undefined."""
    actual: FloatArray
    """(n, 2 | 3) where the task's point truly was (tip mm, or the feature's pixel)."""
    goal: FloatArray
    """(n, 2 | 3) where it should have been (the current target)."""


def pixel_series(table: Table, project: Any) -> TaskSeries:
    """Pixel error of the true projection of the tracked feature (``project(tip, R)``)."""
    tip = xyz(table, "gt.tip_position_mm")
    rot = np.stack([table[f"gt.tip_rotation[{i}]"] for i in range(9)], axis=1)
    seen = project(tip, rot.reshape(-1, 3, 3))
    goal = np.column_stack([table["target.pixel_uv[0]"], table["target.pixel_uv[1]"]])
    return TaskSeries("pixel error", "px", np.linalg.norm(seen - goal, axis=1), seen, goal)
