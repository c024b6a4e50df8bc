"""Run a scenario end to end: assemble, run on a clock, score from the trace."""

from __future__ import annotations

import json
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from hil import metrics
from hil.clock import WallClock
from hil.errors import HilError, ScenarioError
from hil.estimates import EstimateRun
from hil.runtime import Runtime, make_clock
from hil.scenario.assemble import ESTIMATE_LOG, RECORDER, STREAMS, Assembly, assemble
from hil.scenario.model import Scenario
from hil.streams import StreamReport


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
    overrides: tuple[str, ...] = ()
    """The ``--set key=value`` overrides of this run, in the order given."""
    estimators: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Each estimator's and fuser's figures against ground truth (``Estimator.metrics``)."""

    def to_json(self) -> str:
        """Deterministic JSON: same scenario + seed + overrides => same bytes."""
        doc = {"scenario": self.scenario.name, "seed": self.seed,
               "overrides": list(self.overrides), "metrics": self.metrics,
               "comparisons": self.comparisons}
        if self.estimators:
            doc["estimators"] = self.estimators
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
    """Assemble (unless given) and run ``sc`` with its seed; return the trace and metrics.

    BLAS runs on one thread: the simulator's matrices are small (GP fits, Kalman and factor
    graph updates), where OpenBLAS threads only contend with the run's own thread (3-7x slower
    LGPR fits on a busy 2-core machine), and the results do not depend on the core count.
    OpenCV too in simulated time (`_opencv_on_one_thread`).
    """
    with threadpool_limits(limits=1, user_api="blas"), _opencv_on_one_thread(not realtime):
        return _run(sc, realtime, progress, assembly)


@contextmanager
def _opencv_on_one_thread(active: bool = True) -> Iterator[None]:
    """OpenCV on one thread while a simulated-time run lasts (``active``), if a component uses
    it (imported by assembly). A real-time run keeps OpenCV's threads: there the wall time of
    a frame is what must fit, and a second core may shorten it.

    The frames are 400x400: OpenCV's worker threads (one per core) cut little wall time there
    but cost CPU, which the run's own thread and the other processes on a 2-core machine need
    (the CPU figure is what `hil bench sim` judges). Measured, OpenCV's default two threads ->
    one: ch6-slam (85 s simulated) 45.3 s wall / 56.4 s CPU -> 42.0 / 42.5 s; ch6-elephant (60
    s, twice) CPU 35.7 / 33.9 -> 32.2 / 30.2 s, wall 31.2 / 29.4 -> 32.2 / 30.2 s (+3 %: its
    renders gain a little from a second thread). The JSON is the same byte for byte (ORB, PnP
    and the warps give the same results on any thread count).
    """
    cv2 = sys.modules.get("cv2")
    if cv2 is None or not active:
        yield
        return
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def _run(sc: Scenario, realtime: bool, progress: Callable[[float], None] | None,
         assembly: Assembly | None) -> RunResult:
    assembly = assembly or assemble(sc)
    clock = make_clock(realtime)
    runtime = Runtime(assembly.graph, clock, sc.seed)
    t0 = time.perf_counter()
    runtime.run(sc.duration_s, progress)
    wall = time.perf_counter() - t0
    table = runtime.contexts[RECORDER].state.table()
    scores = assembly.task.metrics(table, assembly.task_params, sc.metrics, assembly.path_mm,
                                   assembly.closed) if table else {}
    lateness = clock.max_lateness_s if isinstance(clock, WallClock) else 0.0
    watch = runtime.contexts.get(STREAMS)
    streams = tuple(watch.state) if watch is not None else ()
    return RunResult(sc, sc.seed, table, scores, {}, assembly.path_mm, wall, realtime, lateness,
                     streams, estimators=score_estimators(sc, assembly, runtime, table))


def score_estimators(sc: Scenario, assembly: Assembly, runtime: Runtime,
                     table: metrics.Table) -> dict[str, dict[str, Any]]:
    """Each estimator's ``metrics`` on the estimate log (truth at the estimates' sample times)."""
    if not assembly.estimators:
        return {}
    log = runtime.contexts[ESTIMATE_LOG]
    node = assembly.graph.nodes[ESTIMATE_LOG]
    types = {path: node.inputs[port].msg_type for path, port in node.ports.items()}
    scenario_dir = str(Path(sc.file).parent) if sc.file else "."
    run = EstimateRun(log.state.messages, log.state.truth, table,
                      {e.name: e.ports for e in assembly.estimators}, types,
                      start_s=sc.metrics.start_s, scenario_dir=scenario_dir,
                      states={e.name: runtime.contexts[e.name].state for e in assembly.estimators
                              if e.name in runtime.contexts})
    return {e.name: e.cls.metrics(e.name, e.params, run) for e in assembly.estimators}


def relative_change_pct(variant: dict[str, float], main: dict[str, float]) -> dict[str, float]:
    """100 * (variant - main) / |main| per shared metric: how much the variant changes each.

    A variant with twice the main run's error shows +100 %; one with half of it, -50 %.
    Metrics the main run scored 0 (no change can be stated) and the step count are left out.
    """
    return {k: 100.0 * (variant[k] - main[k]) / abs(main[k]) for k in variant
            if k in main and main[k] != 0 and k != "control_steps"}


def with_comparisons(main: RunResult, variants: dict[str, RunResult]) -> RunResult:
    """Attach each variant's metrics and its change relative to the main run."""
    comps = {name: {"metrics": r.metrics,
                    "variant_vs_main_pct": relative_change_pct(r.metrics, main.metrics)}
             | ({"estimators": r.estimators} if r.estimators else {})
             for name, r in variants.items()}
    return replace(main, comparisons=comps)


def validate_generated(data: dict[str, Any], what: str, options: dict[str, str]) -> Assembly:
    """Validate and assemble a scenario that a command wrote from its options, before it runs.

    ``options`` maps scenario keys (``plant.fixture_schedule_deg``; ``devices.fbg`` for a check
    of the whole table) to the option that set them: a value the scenario refuses is reported
    as that option's error (HilError ``--rate-hz: scan rate must be ...``), since the user
    never saw the generated key; other errors keep their key. The component's own check is
    the rule, so a command need not know the device's limits (nor import the device). The
    assembly tells what the graph may know of the plant (``.plant``: its actuator limits)."""
    from hil.scenario.loader import validate

    try:  # assembling runs every component's own checks: devices, estimators, controller
        return assemble(validate(data, what))
    except ScenarioError as exc:
        option = options.get(exc.key)
        if option is None:
            raise
        expected = exc.expected.removeprefix("a valid value (").removeprefix(
            "valid values (").removesuffix(")")
        got = "" if exc.got is None else f", got {exc.got!r}"
        raise HilError(f"{option}: {expected}{got}") from exc


def check_writable(path: str | Path, option: str) -> None:
    """Refuse, before a run, an output path that cannot be written (so no result is lost).

    The path must not be a directory; its nearest existing parent must be a directory in which
    a file can really be created (probed, since permission bits do not tell for root or a
    read-only file system). Missing parent folders are fine: they are created when writing.
    """
    p = Path(path)
    if str(path).endswith(("/", "\\")) or p.is_dir():
        raise HilError(f"{option} {path}: is a directory; expected a file name")
    if p.exists() and not os.access(p, os.W_OK):
        raise HilError(f"{option} {path}: exists and cannot be overwritten")
    parent = p.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise HilError(f"{option} {path}: {parent} is not a directory")
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as exc:
        raise HilError(f"{option} {path}: cannot write in {parent} ({exc.strerror})") from None


ProgressFor = Callable[[str, Scenario], Callable[[float], None] | None]
AttachTap = Callable[[Assembly, Scenario], Assembly]


def run_with_variants(sc: Scenario, *, realtime: bool = False,
                      progress_for: ProgressFor | None = None,
                      overrides: tuple[str, ...] = (),
                      attach: AttachTap | None = None) -> tuple[RunResult, dict[str, RunResult]]:
    """Run the scenario and each of its variants (same seed); every graph is checked first.

    Returns the main result, with ``comparisons`` and the ``--set`` ``overrides`` it was loaded
    with filled in, and the variants' own results. ``attach`` may add a tap to the main run's
    assembly (the rerun dashboard), after every graph has been checked.
    """
    with threadpool_limits(limits=1, user_api="blas"):  # assembly fits models (LGPR) too
        runs = {"": (sc, assemble(sc))} | {n: (v, assemble(v)) for n, v in sc.variants.items()}
    if attach is not None:
        runs[""] = (sc, attach(runs[""][1], sc))
    results = {}
    for name, (scen, assembly) in runs.items():
        progress = progress_for(name, scen) if progress_for else None
        results[name] = run_scenario(scen, realtime=realtime, assembly=assembly,
                                     progress=progress)
    main = replace(results.pop(""), overrides=tuple(overrides))
    return with_comparisons(main, results), results
