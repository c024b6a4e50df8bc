"""Run a scenario end to end: assemble, run on a clock, score from the trace."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hil import metrics
from hil.runtime import Runtime, make_clock
from hil.scenario.assemble import RECORDER, Assembly, assemble
from hil.scenario.model import Scenario
from hil.trace import rows_to_table


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced. ``wall_s`` is for the terminal only, never the JSON."""

    scenario: Scenario
    seed: int
    table: metrics.Table
    metrics: dict[str, float]
    comparisons: dict[str, dict[str, float]]
    path_mm: np.ndarray
    wall_s: float
    realtime: bool

    def to_json(self) -> str:
        """Deterministic JSON: same scenario + seed => same bytes."""
        doc = {"scenario": self.scenario.name, "seed": self.seed, "metrics": self.metrics,
               "comparisons": self.comparisons}
        return json.dumps(doc, indent=2, sort_keys=True) + "\n"

    def write_json(self, path: str | Path) -> None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(self.to_json())


def run_scenario(sc: Scenario, *, realtime: bool = False,
                 progress: Callable[[float], None] | None = None,
                 assembly: Assembly | None = None) -> RunResult:
    """Assemble (unless given) and run ``sc`` with its seed; return the trace and metrics."""
    assembly = assembly or assemble(sc)
    runtime = Runtime(assembly.graph, make_clock(realtime), sc.seed)
    t0 = time.perf_counter()
    runtime.run(sc.duration_s, progress)
    wall = time.perf_counter() - t0
    table = rows_to_table(runtime.contexts[RECORDER].state)
    scores = metrics.compute(table, assembly.path_mm, assembly.closed, sc.metrics) if table else {}
    return RunResult(sc, sc.seed, table, scores, {}, assembly.path_mm, wall, realtime)
