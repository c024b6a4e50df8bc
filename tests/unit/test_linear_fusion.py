"""Eq. 6.38: the FBG share of the thesis's linear camera-FBG fusion."""

from __future__ import annotations

import pytest

from fusion.linear_fusion import LinearFusionParams, fbg_weight


def test_weight_runs_continuously_from_slam_only_to_fbg_only() -> None:
    p = LinearFusionParams(lower_px=1.0, upper_px=3.0)
    assert fbg_weight(0.5, p) == 0.0 and fbg_weight(1.0, p) == 0.0
    assert fbg_weight(2.0, p) == pytest.approx(0.5)
    assert fbg_weight(3.0, p) == 1.0 and fbg_weight(float("inf"), p) == 1.0
    assert fbg_weight(1.0 + 1e-9, p) == pytest.approx(0.0, abs=1e-8)  # no jump at E_L
    assert fbg_weight(3.0 - 1e-9, p) == pytest.approx(1.0, abs=1e-8)  # nor at E_U


def test_an_explicit_gain_saturates_early() -> None:
    p = LinearFusionParams(lower_px=1.0, upper_px=3.0, gain_per_px=1.0)
    assert fbg_weight(1.5, p) == pytest.approx(0.5) and fbg_weight(2.5, p) == 1.0


def test_bounds_must_be_ordered() -> None:
    with pytest.raises(ValueError, match="E_L < E_U"):
        LinearFusionParams(lower_px=3.0, upper_px=1.0)
