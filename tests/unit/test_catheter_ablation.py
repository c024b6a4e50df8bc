"""The RF ablation logic of the lesions task (§5.6.3, §5.7.8) and the targeting step's limits."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.catheter_targeting import (
    CatheterTargetingParams,
    limited_tip_step,
    targeting_step,
)
from hil.messages import TissueContact
from hil.tasks.lesions import (
    ABLATING,
    APPROACH,
    RESET,
    LesionTaskParams,
    _Ablation,
    _Progress,
    _step_progress,
    contact_ok,
    step_ablation,
)

RATE_HZ = 20.0


def _contact(rng: np.random.Generator) -> TissueContact:
    touching = bool(rng.random() < 0.7)
    return TissueContact(t_sample_s=0.0, in_contact=touching, force_n=0.0, indentation_mm=0.0,
                         impedance_ohm=float(rng.uniform(120.0, 280.0)) if touching else 250.0)


def test_ablation_never_fires_above_200_ohm_or_outside_the_tolerance() -> None:
    params = LesionTaskParams(targets_mm=((0.0, 0.0, 0.0),) * 6, tolerance_mm=2.0, dwell_s=0.5,
                              timeout_s=8.0, impedance_max_ohm=200.0, reset_timeout_s=1.0)
    rng = np.random.default_rng(7)
    st = _Ablation()
    fired = ablated = 0
    good_since: float | None = None
    regime_ticks = 0
    for tick in range(4000):
        t = tick / RATE_HZ
        if regime_ticks == 0:  # conditions that hold a while (approach, contact, a beat)
            regime_ticks, centre, contact = int(rng.integers(1, 30)), rng.uniform(0, 4), \
                _contact(rng)
        regime_ticks -= 1
        dist = float(abs(centre + rng.normal(0.0, 0.2)))
        good = dist <= 2.0 and contact.in_contact and contact.impedance_ohm < 200.0
        good_since = (t if good_since is None else good_since) if good else None
        before = st.phase
        events = [k for k, _ in step_ablation(st, params, 6, t, dist, 1.0,
                                              contact_ok(contact, params.impedance_max_ohm))]
        if "ablation" in events:  # RF on: both conditions at this very tick
            fired += 1
            assert good and before == APPROACH
            assert st.phase == ABLATING or "missed" in events
        if st.phase == ABLATING:  # kept burning: the conditions still hold
            assert good
        if "ablated" in events:  # a whole dwell of good ticks without a break
            ablated += 1
            assert good_since is not None and t - good_since >= params.dwell_s - 1e-9
        if not good:
            assert "ablation" not in events and "ablated" not in events
    assert fired > ablated > 0  # the sequence exercised firing, interruption and completion


def test_contact_ok_needs_contact_below_the_limit() -> None:
    def c(in_contact: bool, z: float) -> TissueContact:
        return TissueContact(t_sample_s=0.0, in_contact=in_contact, force_n=0.1,
                             indentation_mm=0.1, impedance_ohm=z)

    assert contact_ok(c(True, 199.9), 200.0)
    assert not contact_ok(c(True, 200.0), 200.0)
    assert not contact_ok(c(False, 150.0), 200.0)
    assert not contact_ok(None, 200.0)
    assert contact_ok(None, 0.0)  # no contact condition: targeting only


def test_without_contact_and_reset_it_is_the_plain_dwell_logic() -> None:
    params = LesionTaskParams(targets_mm=((0.0, 0.0, 0.0),) * 4, tolerance_mm=1.0, dwell_s=0.3,
                              timeout_s=2.0)
    rng = np.random.default_rng(3)
    old, new = _Progress(), _Ablation()
    for tick in range(400):
        t, dist = tick / RATE_HZ, float(rng.uniform(0.0, 1.6))
        _step_progress(old, params, 4, t, dist)
        step_ablation(new, params, 4, t, dist, None, True)
        assert (old.index, old.done) == (new.progress.index, new.progress.done)


def test_reset_between_targets_until_home_or_timeout() -> None:
    params = LesionTaskParams(targets_mm=((0.0, 0.0, 0.0),) * 3, tolerance_mm=1.0, dwell_s=0.1,
                              timeout_s=5.0, reset_timeout_s=2.0, reset_tolerance_mm=3.0)
    st = _Ablation()
    step_ablation(st, params, 3, 0.0, 0.5, 30.0, True)  # RF on
    assert [k for k, _ in step_ablation(st, params, 3, 0.1, 0.5, 30.0, True)] == ["ablated"]
    assert st.phase == RESET and st.progress.index == 0
    step_ablation(st, params, 3, 0.2, 0.5, 10.0, True)  # still far from home
    assert st.phase == RESET
    step_ablation(st, params, 3, 0.3, 20.0, 2.5, True)  # home: next target
    assert st.phase == APPROACH and st.progress.index == 1 and st.progress.since_s == 0.3
    for i in range(200):  # missed by timeout (never close), then a reset that times out
        step_ablation(st, params, 3, 0.35 + 0.05 * i, 20.0, 30.0, True)
    assert st.progress.index == 2 and st.ablated == 1


def test_bad_ablation_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="impedance_max_ohm"):
        LesionTaskParams(impedance_max_ohm=-1.0)
    with pytest.raises(ValueError, match="reset_tolerance_mm"):
        LesionTaskParams(reset_tolerance_mm=0.0)


def test_tip_step_is_shortened_to_the_speed_limit() -> None:
    np.testing.assert_allclose(limited_tip_step(np.array([0.1, 0.0, 0.0]), 0.5, 0.25),
                               [0.05, 0.0, 0.0])
    step = limited_tip_step(np.array([30.0, -40.0, 0.0]), 0.5, 0.25)
    assert np.linalg.norm(step) == pytest.approx(0.25)
    np.testing.assert_allclose(step / np.linalg.norm(step), [0.6, -0.8, 0.0])


def test_targeting_step_bounds_every_actuator_and_the_tip_speed() -> None:
    params = CatheterTargetingParams(tip_speed_mm_s=5.0, max_step=(0.025, 0.05, 0.5))
    model = params.model()
    rng = np.random.default_rng(11)
    dt = 1.0 / RATE_HZ
    for _ in range(500):
        u = rng.uniform([-0.6, -6.0, -50.0], [0.6, 6.0, 50.0])
        p = model.tip_position_mm(u)
        target = p + rng.normal(0.0, 30.0, 3)
        du = targeting_step(model, u, p, target, params, dt)
        assert np.all(np.abs(du) <= np.asarray(params.max_step) + 1e-12)
        jac = model.jacobian(u)
        # no actuator combination (even one that does not cancel as the model says) moves the
        # tip faster than the limit
        assert np.linalg.norm(jac, axis=0) @ np.abs(du) <= 5.0 * dt + 1e-9
    # a small error is corrected by kp, in the right direction
    u = np.array([0.2, 0.3, 10.0])
    p = model.tip_position_mm(u)
    du = targeting_step(model, u, p, p + [0.1, 0.0, 0.0], params, dt)
    np.testing.assert_allclose(model.jacobian(u) @ du, [0.05, 0.0, 0.0], atol=1e-4)
