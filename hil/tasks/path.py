"""``path``: a target moving along ``[reference]`` (the tracking tasks of §3.3, §6.6.3)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from hil import paths
from hil.components import AssemblyContext
from hil.errors import ScenarioError
from hil.metrics import Table, compute
from hil.nodes import ReferenceNode
from hil.scenario.model import MetricsSpec, ReferenceSpec
from hil.tasks.base import FloatArray, Task


# -- path following ----------------------------------------------------------------------------
def reference_polyline(ref: ReferenceSpec, scenario_dir: str,
                       file: str = "") -> tuple[FloatArray, bool]:
    """The reference polyline (n, 3) mm of ``[reference]`` and whether it is closed.

    A relative CSV path resolves from the scenario's directory (``--set`` makes it absolute
    from the working directory first).
    """
    if ref.path.endswith(".csv"):
        pts = paths.csv_path(Path(scenario_dir) / ref.path, ref.scale, ref.offset_mm,
                             plane=ref.plane, size_mm=ref.size_mm)
        return pts, bool(np.allclose(pts[0], pts[-1]))
    if ref.path not in paths.BUILTIN:
        raise ScenarioError(file, "reference.path", f"one of {', '.join(paths.BUILTIN)} or a "
                            ".csv file", ref.path)
    return paths.builtin_path(ref.path, ref.points, ref.size_mm * ref.scale, ref.plane,
                              ref.offset_mm), True


class PathTask(Task):
    """Follow ``[reference]``: a target moving along a path, or waypoints (§3.3, §6.6.3).

    Metrics: tracking error to the current target and deviation from the path (§6.6.3), per
    cycle, and reach times with a reach tolerance (`hil.metrics.compute`).
    """

    Params: ClassVar[type] = ReferenceSpec

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        pts, closed = reference_polyline(params, ctx.scenario_dir)
        ctx.builder.add(ReferenceNode(name, pts, closed, params))
        return {"target": f"{name}.target"}

    @classmethod
    def metrics(cls, table: Table, params: Any, spec: MetricsSpec, path_mm: FloatArray,
                closed: bool) -> dict[str, float]:
        return compute(table, path_mm, closed, spec)

    @classmethod
    def path_mm(cls, params: Any, scenario_dir: str, file: str = "") -> tuple[FloatArray, bool]:
        return reference_polyline(params, scenario_dir, file)
