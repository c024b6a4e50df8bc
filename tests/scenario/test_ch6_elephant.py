"""ch6-elephant, --quick: the wiring of §6.6.4 (camera -> SLAM, FBG -> ELM, EM, GTSAM feedback,
hybrid controller with the spline map), not its figures (those are in the scenario header)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hil.clock import SimClock
from hil.run import score_estimators
from hil.runtime import Runtime
from hil.scenario.assemble import RECORDER, assemble
from hil.scenario.loader import load


def test_quick_run_fuses_every_estimator_and_switches_to_hybrid(
        stepper_limits: Callable[..., None]) -> None:
    sc = load("ch6-elephant", quick=True)
    assert sc.feedback == "gtsam.pose" and sc.reference.approach_s > 0
    assembly = assemble(sc)
    rt = Runtime(assembly.graph, SimClock(), sc.seed)
    rt.run(sc.duration_s)
    table = rt.contexts[RECORDER].state.table()
    scores = score_estimators(sc, assembly, rt, table)
    for name in ("em_tip", "slam", "fbg_elm", "gtsam"):
        assert scores[name]["estimates"] > 10, f"{name} produced no estimates"
        assert np.isfinite(scores[name]["position_rmse_mm"]), name
    ctl = rt.contexts["controller"].state
    assert ctl["compensating"] and ctl["spline_fitted"]  # CC first, hybrid from cycle 2
    stepper_limits(table, 50.0, 1500.0, 1000.0)
    metrics = assembly.task.metrics(table, assembly.task_params, sc.metrics, assembly.path_mm,
                                    assembly.closed)
    for key in ("cycle1.tracking_error_mean_mm", "cycle3.tracking_error_mean_mm",
                "cycle3.path_deviation_mean_mm"):
        assert np.isfinite(metrics[key]), key
    assert len(assembly.path_mm) == 1501 and assembly.closed  # 1500 points, the first repeated
