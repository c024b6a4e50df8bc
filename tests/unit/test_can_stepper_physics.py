"""devices.physics.stepper: trapezoidal profile limits, loaded rotor, syringe."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.physics.stepper import (
    ProfileState,
    SyringeParams,
    brake_step,
    displaced_volume_mm3,
    load_fraction,
    profile_step,
    quantize_steps,
    rotor_step,
)


@settings(max_examples=60, deadline=None)
@given(st.integers(-20000, 20000), st.integers(50, 5000), st.integers(100, 20000),
       st.integers(100, 20000))
def test_profile_reaches_target_within_limits(target: int, v_max: int, accel: int,
                                              decel: int) -> None:
    p = ProfileState()
    dt = 1e-3
    t_max = 2 * (abs(target) / v_max + v_max / accel + v_max / decel) + 1.0
    for _ in range(int(t_max / dt)):
        prev = p
        p = profile_step(p, target, v_max, accel, decel, dt)
        assert abs(p.velocity_steps_s) <= v_max + 1e-6
        if p.position_steps == target and p.velocity_steps_s == 0:
            # the last step snaps from braking speed (within half a step) to standstill
            assert abs(prev.velocity_steps_s) <= math.sqrt(decel) + 2 * decel * dt + 1e-6
            break
        assert abs(p.velocity_steps_s - prev.velocity_steps_s) <= max(accel, decel) * dt + 1e-6
    assert p == ProfileState(float(target), 0.0)


def test_trapezoid_timing() -> None:
    p, t = ProfileState(), 0.0
    while p.position_steps != 1000:
        p = profile_step(p, 1000, 500, 500, 500, 1e-3)
        t += 1e-3
    # 1 s up, 1 s at 500 steps/s, 1 s down (the last half step is snapped: ~45 ms early)
    assert t == pytest.approx(3.0, abs=0.05)


def test_brake_and_rotor() -> None:
    p = brake_step(ProfileState(0.0, 100.0), 1000.0, 0.05)
    assert p.velocity_steps_s == pytest.approx(50.0)
    assert brake_step(p, 1000.0, 0.1).velocity_steps_s == 0.0
    assert rotor_step(0.0, 100.0, 1.2, 0.01) == 0.0  # stalled
    lag_free = rotor_step(0.0, 100.0, 0.0, 0.01)
    lag_loaded = rotor_step(0.0, 100.0, 0.8, 0.01)
    assert 100.0 > lag_free > lag_loaded > 0.0
    assert quantize_steps(2.5) == 3 and quantize_steps(-2.4) == -2


def test_syringe() -> None:
    p = SyringeParams()
    one_rev = displaced_volume_mm3(p.steps_per_rev, p)
    assert one_rev == pytest.approx(math.pi * (14.5 / 2) ** 2 * 2.0)
    assert load_fraction(0.0, p) == 0.0
    assert 0 < load_fraction(50.0, p) < load_fraction(100.0, p)
