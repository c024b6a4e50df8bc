"""The FBG ELM (§6.4.2) through the devices: soft robot, helical FBG, EM tracker, em_tip.

A short cut of ``scenarios/ch6-fbg-elm.toml`` (22 s: N0 = 450 EM poses take ~11 s, then ~10 s
of online prediction), scored by the estimator's metrics hook against truth at the sample
times.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from hil.run import run_scenario
from hil.scenario.loader import load

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = (ROOT / "scenarios" / "ch6-fbg-elm.toml").read_text().split("[variants.")[0]


@pytest.fixture(scope="module")
def scores(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    text = SCENARIO.replace("duration_s = 90.0", "duration_s = 22.0")
    text = text.replace("period_s = 30.0", "period_s = 20.0")
    assert "duration_s = 22.0" in text and "period_s = 20.0" in text
    path = tmp_path_factory.mktemp("elm") / "elm.toml"
    path.write_text(text)
    return run_scenario(load(str(path))).estimators


def test_elm_after_init_beats_holding_the_mean(scores: dict[str, Any]) -> None:
    elm, em = scores["fbg_elm"], scores["em_tip"]
    # 450 EM poses at 40 Hz (paired with their scans): initialised after ~11 s, not before
    assert 10.5 < elm["init_t_s"] < 14.0
    n_expected = 50.0 * (22.0 - elm["init_t_s"])  # update_rate_hz = 50
    assert 0.5 * n_expected < elm["estimates"] <= 1.05 * n_expected
    assert elm["position_rmse_mm"] < 3.0
    assert elm["position_rmse_mm"] < 0.3 * elm["baseline_mean_rmse_mm"]
    assert elm["orientation_rmse_deg"] < 5.0
    # trained on EM, it is scored against EM too; EM itself is ~0.5-0.8 mm RMS (datasheet)
    assert elm["rmse_vs_reference_mm"] < 3.0
    assert 0.3 < em["position_rmse_mm"] < 1.5


def test_elm_covariance_is_of_the_right_size(scores: dict[str, Any]) -> None:
    """NEES of the thinned post-init estimates on this fault-free run.

    The strict chi-square test on ~10 s is reported (``nees_consistent``); the test holds the
    mean NEES within a factor 3 of its expectation (3 for a 3-D position), so that a
    covariance off by an order of magnitude (raw residuals, or none of the reference's noise
    removed) fails.
    """
    elm = scores["fbg_elm"]
    assert elm["nees_samples"] >= 5
    assert 1.0 < elm["nees_mean"] < 9.0
