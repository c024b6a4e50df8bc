"""Sampling a plant at the physics rate: outputs kept while they cannot change, commands
validated once per read-only command, ground truth built without copies."""

from __future__ import annotations

import numpy as np
import pytest

from devices.physics.catheter_plant import CatheterPlantParams, CatheterRobot
from devices.physics.nodes import _plant_state
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import AdvanceCheck, read_only, reuse_or_new, value_key
from devices.physics.tendon_planar import TendonPlanarParams, TendonPlanarRobot

DT = 1e-3


def command(values: list[float]) -> np.ndarray:
    return read_only(values)  # what an ActuatorCommand holds


def outputs(model: object, state: object) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return (model.tip_position_mm(state), model.tip_rotation(state),  # type: ignore[attr-defined]
            model.backbone_mm(state, 20))  # type: ignore[attr-defined]


def test_rod_outputs_are_shared_within_a_body_tick() -> None:
    model = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(body="rod", actuator="native"))
    state = model.initial_state()
    cmd = command([600.0, 200.0, 900.0])
    seen = []
    for _ in range(30):  # 3 body ticks at 100 Hz
        state = model.advance(state, cmd, 1, DT)
        out = outputs(model, state)
        assert all(not a.flags.writeable for a in out)
        seen.append((state.body_time_s, out))
    for (t_a, a), (t_b, b) in zip(seen, seen[1:], strict=False):
        same_tick = t_a == t_b
        assert all((x is y) == same_tick for x, y in zip(a, b, strict=True))
    assert model.rod_solves == len({t for t, _ in seen}) == 4  # the ticks at 0, 10, 20, 30 ms
    # the same values as a fresh model asked once, at the end
    fresh = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(body="rod", actuator="native"))
    s2 = fresh.initial_state()
    for _ in range(30):
        s2 = fresh.advance(s2, cmd, 1, DT)
        fresh.tip_position_mm(s2)  # the same solve sequence (warm starts)
    for x, y in zip(outputs(model, state), outputs(fresh, s2), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("actuator", ["ideal", "native"])
def test_cc_outputs_kept_while_elongations_hold(actuator: str) -> None:
    model = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(actuator=actuator))
    state = model.initial_state()
    cmd = command([30.0, 10.0, 20.0])  # reached in 30 ms
    prev = None
    for k in range(200):
        state = model.advance(state, cmd, 1, DT)
        out = outputs(model, state)
        assert all(not a.flags.writeable for a in out)
        fresh = Pneumatic3ChamberRobot(model.params)
        for x, y in zip(out, outputs(fresh, state), strict=True):
            np.testing.assert_array_equal(x, y)  # bit-exact: a cache, not an approximation
        if prev is not None and actuator == "ideal" and k > 40:  # steppers at the command
            assert all(x is y for x, y in zip(out, prev, strict=True))
        prev = out
    np.testing.assert_array_equal(state.actuator_position, [30.0, 10.0, 20.0])


def test_tendon_and_catheter_outputs_follow_their_inputs() -> None:
    for model, cmd in ((TendonPlanarRobot(TendonPlanarParams()), command([5.0, 0.3, 1.0])),
                       (CatheterRobot(CatheterPlantParams()), command([0.2, 0.1, 2.0]))):
        state = model.initial_state()
        moved, held = [], []
        last = outputs(model, state)
        for _ in range(1500):
            state = model.advance(state, cmd, 1, DT)
            out = outputs(model, state)
            (held if out[0] is last[0] else moved).append(out)
            if out[0] is not last[0]:  # recomputed: something changed
                assert not all(np.array_equal(x, y) for x, y in zip(out, last, strict=True))
            last = out
        assert moved and held  # moved while slewing, shared once at the command
        ref = type(model)(model.params)
        for x, y in zip(last, outputs(ref, state), strict=True):
            np.testing.assert_array_equal(x, y)


def test_advance_check_validates_each_new_command() -> None:
    check = AdvanceCheck(3)
    ro = command([1.0, 2.0, 3.0])
    assert check(ro, 1, DT) == (1.0, 2.0, 3.0)
    assert check(ro, 1, DT) == (1.0, 2.0, 3.0)
    writable = np.array([1.0, 2.0, 3.0])
    assert check(writable, 1, DT) == (1.0, 2.0, 3.0)
    writable[1] = 7.0  # a writable array may change between calls: checked again
    assert check(writable, 1, DT) == (1.0, 7.0, 3.0)
    writable[1] = np.nan
    with pytest.raises(ValueError, match="actuator_command must be finite"):
        check(writable, 1, DT)
    with pytest.raises(ValueError, match="n_steps"):
        check(ro, -1, DT)
    with pytest.raises(ValueError, match="dt_s"):
        check(ro, 1, -1.0)
    with pytest.raises(ValueError, match="shape"):
        check(command([1.0, 2.0]), 1, DT)


def test_held_values_reuse_the_array_but_tell_signed_zeros_apart() -> None:
    prev = read_only([0.0, 1.0, 2.0])
    assert reuse_or_new(prev, prev.tolist(), [0.0, 1.0, 2.0]) is prev
    other = reuse_or_new(prev, prev.tolist(), [-0.0, 1.0, 2.0])
    assert other is not prev and np.signbit(other[0])
    assert value_key([0.0]) != value_key([-0.0])
    assert value_key([1.5, 2.0]) == (1.5, 2.0)


def test_plant_state_shares_read_only_arrays() -> None:
    fields = {"actuator_position": read_only([1.0, 2.0, 3.0]),
              "tip_position_mm": read_only([0.0, 0.0, 90.0]),
              "tip_rotation": read_only(list(np.eye(3).ravel())).reshape(3, 3),
              "backbone_mm": read_only(list(np.zeros(6))).reshape(2, 3)}
    first = _plant_state(0.001, fields, None)
    second = _plant_state(0.002, fields, first)
    assert second.t_sample_s == second.t_arrival_s == 0.002
    for name, arr in fields.items():
        assert getattr(second, name) is arr
    writable = dict(fields, tip_position_mm=np.array([1.0, 2.0, 3.0]))
    third = _plant_state(0.003, writable, second)
    assert third.tip_position_mm is not writable["tip_position_mm"]
    assert not third.tip_position_mm.flags.writeable
    writable["tip_position_mm"][0] = 9.0
    assert third.tip_position_mm[0] == 1.0
