"""hil.tasks.load: the tip_mass schedule as the plant applies it, and the load metrics."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.physics import disturbances as dist
from hil.scenario.model import Disturbance
from hil.tasks.load import TipLoadSchedule, load_metrics, recovery_s, unloaded_s

# the ch4-load balloon: 6 g, +12.5 g in 1.5 s, +2.5 g in 1.3 s (9.62 %/s of 20 g, the
# thesis's "9.6 %/s"), empty in 0.5 s
BALLOON = [Disturbance("tip_mass", 0.0, math.inf, {"mass_g": 6.0}),
           Disturbance("tip_mass", 89.0, 93.5, {"from_g": 0.0, "mass_g": 12.5, "ramp_s": 1.5}),
           Disturbance("tip_mass", 93.5, 98.0, {"from_g": 12.5, "mass_g": 15.0, "ramp_s": 1.3}),
           Disturbance("tip_mass", 98.0, math.inf, {"from_g": 15.0, "mass_g": 0.0,
                                                     "ramp_s": 0.5})]
# with a jump in and a removal at end_s
JUMPS = [Disturbance("tip_mass", 2.0, 5.0, {"mass_g": 4.0}),
         Disturbance("tip_mass", 3.0, 7.0, {"from_g": 1.0, "mass_g": 3.0, "ramp_s": 2.0})]


@pytest.mark.parametrize("table", [BALLOON, JUMPS])
def test_schedule_equals_the_plants_tip_mass(table: list[Disturbance]) -> None:
    schedule = TipLoadSchedule.from_disturbances({"tip_mass": table})
    events = dist.parse({"tip_mass": table}, ("tip_mass",))
    for t in np.arange(0.0, 110.0, 0.05):
        plant = dist.soft_robot_loads(events, float(t), np.zeros(3)).tip_mass_g
        assert schedule.mass_g(float(t)) == pytest.approx(plant, abs=1e-12), t


def test_rate_is_the_slope_of_the_ramps() -> None:
    s = TipLoadSchedule.from_disturbances({"tip_mass": BALLOON})
    assert s.rate_g_s(50.0) == 0.0 and s.rate_g_s(92.0) == 0.0  # held
    assert s.rate_g_s(89.7) == pytest.approx(12.5 / 1.5)  # 41.7 %/s of 20 g
    assert s.rate_g_s(94.0) == pytest.approx(2.5 / 1.3)  # 9.62 %/s
    assert s.rate_g_s(98.2) == pytest.approx(-30.0)
    for t in (89.7, 94.0, 98.2):  # equals the schedule's finite difference inside a ramp
        assert s.rate_g_s(t) == pytest.approx((s.mass_g(t + 1e-4) - s.mass_g(t - 1e-4)) / 2e-4)
    jumps = TipLoadSchedule.from_disturbances({"tip_mass": JUMPS})
    assert jumps.rate_g_s(2.5) == 0.0  # a jump has no finite rate
    assert jumps.rate_g_s(6.0) == 0.0  # the ramp ended at 5 s (ramp_s 2 from 3 s)


def test_bad_parameter_is_named() -> None:
    bad = [Disturbance("tip_mass", 1.0, 2.0, {"mass_g": "heavy"})]
    with pytest.raises(ValueError, match="tip_mass.*start_s = 1.0.*mass_g"):
        TipLoadSchedule.from_disturbances({"tip_mass": bad})


def _rows(err_of_t, t_end: float = 110.0) -> tuple[np.ndarray, ...]:
    s = TipLoadSchedule.from_disturbances({"tip_mass": BALLOON})
    t = np.arange(0.0, t_end, 0.05)
    load = np.array([s.mass_g(x) for x in t])
    rate = np.array([s.rate_g_s(x) for x in t])
    return t, np.array([err_of_t(x) for x in t]), load, rate


def test_load_metrics_windows_and_recovery() -> None:
    def err(t: float) -> float:  # 30 px in the fast loading, 8 px in the slow one, 20 px
        if 89.0 <= t < 90.5:     # after the deflation until 99.3 s, 3 px otherwise
            return 30.0
        if 93.5 <= t < 94.8:
            return 8.0
        return 20.0 if 98.0 <= t < 99.3 else 3.0

    t, e, load, rate = _rows(err)
    m = load_metrics(t, e, load, rate, 20.0, 9.7, 12.0)
    assert m["load.slow_max_px"] == 8.0
    assert m["load.slow_s"] == pytest.approx(1.3, abs=0.06)
    assert m["load.fast_max_px"] == 30.0
    assert m["load.max_rate_pct_s"] == pytest.approx(150.0)
    assert unloaded_s(t, load) == pytest.approx(98.5)
    assert m["load.recovery_s"] == pytest.approx(0.8, abs=0.06)  # 99.3 - 98.5


def test_a_slow_window_above_the_bound_is_reported() -> None:
    t, e, load, rate = _rows(lambda x: 15.0 if 94.0 <= x < 94.2 else 3.0)
    m = load_metrics(t, e, load, rate, 20.0, 9.7, 12.0)
    assert m["load.slow_max_px"] == 15.0
    m = load_metrics(t, e, load, rate, 20.0, 5.0, 12.0)  # 9.62 %/s is not slow under 5 %/s
    assert math.isnan(m["load.slow_max_px"]) and m["load.slow_s"] == 0.0


def test_recovery_needs_the_error_to_stay_below() -> None:
    t = np.arange(0.0, 10.0, 0.1)
    e = np.where(t < 3.0, 20.0, 5.0)
    e[(t > 3.45) & (t < 3.55)] = 13.0  # a blip above the bound: recovery only after it
    assert recovery_s(t, e, 2.0, 12.0, 1.0) == pytest.approx(1.6)
    assert math.isnan(recovery_s(t, np.full(len(t), 20.0), 2.0, 12.0, 1.0))
    assert math.isnan(recovery_s(t, e, math.nan, 12.0, 1.0))
    assert math.isnan(recovery_s(t, e, 9.5, 12.0, 1.0))  # not 1 s of trace left to hold
