"""Run a scenario end to end: assemble, run on a clock, score from the trace."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from hil import metrics
from hil.clock import WallClock
from hil.runtime import Runtime, make_clock
from hil.scenario.assemble import RECORDER, STREAMS, Assembly, assemble
from hil.scenario.model import Scenario
from hil.streams import StreamReport
from hil.trace import rows_to_table


@dataclass(frozen=True)
class RunResult:
    """Everything a run produced. ``wall_s`` is for the terminal only, never the JSON."""

    scenario: Scenario
    seed: int
    table: metrics.Table
    metrics: dict[str, float]
    comparisons: dict[str, Any]
    path_mm: np.ndarray
    wall_s: float
    realtime: bool
    max_lateness_s: float = 0.0
    """Real time only: the latest any event ran after its due time (terminal only)."""
    streams: tuple[StreamReport, ...] = ()
    """What each required device stream delivered, with its gaps (reported at the end)."""

    def to_json(self) -> str:
        """Deterministic JSON: same scenario + seed => same bytes."""
        doc = {"scenario": self.scenario.name, "seed": self.seed, "metrics": self.metrics,
               "comparisons": self.comparisons}
        return json.dumps(_finite(doc), indent=2, sort_keys=True, allow_nan=False) + "\n"

    def write_json(self, path: str | Path) -> None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(self.to_json())


def _finite(value: Any) -> Any:
    """NaN / inf -> null, so the JSON stays standard (a metric that could not be computed)."""
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def run_scenario(sc: Scenario, *, realtime: bool = False,
                 progress: Callable[[float], None] | None = None,
                 assembly: Assembly | None = None) -> RunResult:
    """Assemble (unless given) and run ``sc`` with its seed; return the trace and metrics."""
    assembly = assembly or assemble(sc)
    clock = make_clock(realtime)
    runtime = Runtime(assembly.graph, clock, sc.seed)
    t0 = time.perf_counter()
    runtime.run(sc.duration_s, progress)
    wall = time.perf_counter() - t0
    table = rows_to_table(runtime.contexts[RECORDER].state)
    scores = metrics.compute(table, assembly.path_mm, assembly.closed, sc.metrics) if table else {}
    lateness = clock.max_lateness_s if isinstance(clock, WallClock) else 0.0
    watch = runtime.contexts.get(STREAMS)
    streams = tuple(watch.state) if watch is not None else ()
    return RunResult(sc, sc.seed, table, scores, {}, assembly.path_mm, wall, realtime, lateness,
                     streams)


def relative_change_pct(main: dict[str, float], other: dict[str, float]) -> dict[str, float]:
    """100 * (main - other) / |other| per shared metric: negative = main has the smaller value."""
    return {k: 100.0 * (main[k] - other[k]) / abs(other[k]) for k in main
            if k in other and other[k] != 0 and k != "control_steps"}


def with_comparisons(main: RunResult, variants: dict[str, RunResult]) -> RunResult:
    """Attach each variant's metrics and the main run's change relative to it."""
    comps = {name: {"metrics": r.metrics,
                    "main_vs_variant_pct": relative_change_pct(main.metrics, r.metrics)}
             for name, r in variants.items()}
    return replace(main, comparisons=comps)


ProgressFor = Callable[[str, Scenario], Callable[[float], None] | None]


def run_with_variants(sc: Scenario, *, realtime: bool = False,
                      progress_for: ProgressFor | None = None) -> tuple[RunResult,
                                                                       dict[str, RunResult]]:
    """Run the scenario and each of its variants (same seed); every graph is checked first.

    Returns the main result, with ``comparisons`` filled in, and the variants' own results.
    """
    runs = {"": (sc, assemble(sc))} | {n: (v, assemble(v)) for n, v in sc.variants.items()}
    results = {}
    for name, (scen, assembly) in runs.items():
        progress = progress_for(name, scen) if progress_for else None
        results[name] = run_scenario(scen, realtime=realtime, assembly=assembly,
                                     progress=progress)
    main = results.pop("")
    return with_comparisons(main, results), results
