"""ch4-load, short: the tip load reaches the rod plant and the load metrics are reported."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]
# the balloon's schedule moved into a 9 s run: 6 g; +12.5 g in 0.5 s at 5 s (fast, 125 %/s);
# +1 g over 1 s at 6.5 s (slow, 5 %/s); emptied at 8 s; the path walked from 3 s.
SCHEDULE = ('disturbances=[{kind="tip_mass", start_s=0.0, mass_g=6.0}, '
            '{kind="tip_mass", start_s=5.0, end_s=6.5, from_g=0.0, mass_g=12.5, ramp_s=0.5}, '
            '{kind="tip_mass", start_s=6.5, end_s=8.0, from_g=12.5, mass_g=13.5, ramp_s=1.0}, '
            '{kind="tip_mass", start_s=8.0, from_g=13.5, mass_g=0.0, ramp_s=0.2}]')


def test_ch4_load_the_water_sags_the_tip_and_the_load_metrics_exist() -> None:
    sc = load(str(ROOT / "scenarios" / "ch4-load.toml"),
              ["duration_s=9", "task.start_s=3", "metrics.start_s=3", SCHEDULE])
    assert sc.plant.params.body == "rod" and sc.plant.params.gravity_m_s2 == (9.81, 0.0, 0.0)
    result = run_scenario(sc)
    t = np.asarray(result.table["t_s"])
    tip = np.column_stack([result.table[f"gt.tip_position_mm[{i}]"] for i in range(3)])
    axis_z = np.asarray(result.table["gt.tip_rotation[8]"])  # cos of the tip axis tilt
    before, after = (t >= 4.5) & (t < 5.0), (t >= 5.5) & (t < 6.0)
    # gravity is +x: the water pulls the tip down along x and tilts it further from the axis
    assert tip[after, 0].mean() > tip[before, 0].mean() + 1.0, (tip[before, 0].mean(),
                                                                tip[after, 0].mean())
    assert axis_z[after].mean() < axis_z[before].mean() - 0.02
    m = result.metrics
    assert math.isclose(m["load.max_rate_pct_s"], 13.5 / 0.2 / 20 * 100)  # the emptying
    assert math.isclose(m["load.slow_s"], 1.0, abs_tol=0.11)  # the 5 %/s window
    for key in ("load.slow_max_px", "load.fast_max_px", "load.recovery_s",
                "pixel_error_rmse_px_cycle1"):
        assert key in m, sorted(m)
    assert m["load.fast_max_px"] > m["load.slow_max_px"] > 0.0, m  # the fast water moves it
