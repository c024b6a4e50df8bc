"""ch6-hybrid-*: both files validate with every variant, and a short closed loop on the realistic
plant with EM feedback runs CC and hybrid at the same Kp within the steppers' limits and rates."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from controllers.hybrid_cc_gp import format_table, kp_rows
from hil.run import run_scenario
from hil.scenario.loader import load

QUICK = ["duration_s=8", "reference.period_s=4", "metrics.start_s=4", "controller.n_c=30",
         "controller.refit_every=30", "controller.kp=0.08"]


@pytest.mark.parametrize("name", ["ch6-hybrid-pentagram", "ch6-hybrid-circle"])
def test_every_kp_is_a_cc_and_hybrid_pair(name: str) -> None:
    sc = load(name, ["controller.kp=0.05"])  # --set reaches the main run and variant cc
    kps = {(v.controller.params.kp, v.controller.params.compensate)
           for v in [sc, *sc.variants.values()]}
    assert kps == {(kp, mode) for kp in (0.05, 0.06, 0.08, 0.10) for mode in (True, False)}


def test_short_closed_loop_cc_and_hybrid(stepper_limits: Callable[..., None]) -> None:
    sc = load("ch6-hybrid-pentagram", QUICK)
    runs = {"": sc, "cc": sc.variants["cc"]}
    results = {n: run_scenario(s) for n, s in runs.items()}
    for r in results.values():
        stepper_limits(r.table, 50.0, 1500.0, 1000.0)
        assert np.isfinite(r.metrics["tracking_error_mean_mm"])
    rows = kp_rows({n: (runs[n], r.metrics) for n, r in results.items()})
    assert [kp for kp, _, _ in rows] == [0.08]
    text = format_table("Table 6.1", rows)
    assert "0.08" in text and "%" in text
