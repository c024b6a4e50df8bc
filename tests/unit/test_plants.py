"""Tests for actuation_map, tendon_planar and pneumatic_3ch plant models."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from devices.physics.actuation_map import ActuationMap
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from devices.physics.tendon_planar import TendonPlanarParams, TendonPlanarRobot
from hil import kinematics as km

Robot = TendonPlanarRobot | Pneumatic3ChamberRobot
MakeRobot = Callable[[], Robot]

MAPS = {
    "linear": ActuationMap(steps_per_mm=(100.0, 120.0, 80.0)),
    "linear_quad": ActuationMap(steps_per_mm=100.0, quadratic_mm_per_step2=(1e-6, 0, 2e-6)),
    "tanh": ActuationMap(steps_per_mm=100.0, law="tanh", max_elongation_mm=(12.0, 10.0, 15.0)),
    "tanh_quad": ActuationMap(
        steps_per_mm=100.0, law="tanh", max_elongation_mm=10.0, quadratic_mm_per_step2=(1e-6, 0, 0)
    ),
}
steps3 = st.lists(st.floats(-900.0, 900.0), min_size=3, max_size=3)


# ------------------------------------------------------------- actuation map


@pytest.mark.parametrize("name", sorted(MAPS))
@given(steps=steps3)
def test_actuation_inverse_round_trip(name: str, steps: list[float]) -> None:
    amap = MAPS[name]
    elongation = amap.elongation_mm(steps)
    np.testing.assert_allclose(amap.steps_for_elongation(elongation), steps, atol=1e-6)


@pytest.mark.parametrize("name", sorted(MAPS))
@given(steps=steps3)
def test_actuation_derivative(name: str, steps: list[float]) -> None:
    amap, s, h = MAPS[name], np.asarray(steps), 1e-3
    numeric = (amap.elongation_mm(s + h) - amap.elongation_mm(s - h)) / (2 * h)
    np.testing.assert_allclose(amap.elongation_derivative_mm_per_step(s), numeric, rtol=1e-6)
    assert np.all(amap.elongation_derivative_mm_per_step(s) > 0)


def test_actuation_linear_law_and_limit() -> None:
    np.testing.assert_allclose(MAPS["linear"].elongation_mm([100, 120, 80]), [1, 1, 1])
    small = np.array([1e-3, -2e-3, 5e-4])
    for amap in MAPS.values():  # every law reduces to Eq. 6.41 for small steps
        linear = small / np.asarray(amap.steps_per_mm)
        np.testing.assert_allclose(amap.elongation_mm(small), linear, rtol=1e-6)
    tanh = MAPS["tanh"].elongation_mm([1e6, 1e6, -1e6])
    np.testing.assert_allclose(tanh, [12.0, 10.0, -15.0])


def test_actuation_bad_parameters_name_the_field() -> None:
    with pytest.raises(ValueError, match="steps_per_mm"):
        ActuationMap(steps_per_mm=(100.0, 0.0, 100.0))
    with pytest.raises(ValueError, match="max_elongation_mm"):
        ActuationMap(law="tanh")
    with pytest.raises(ValueError, match="max_elongation_mm"):
        ActuationMap(law="tanh", max_elongation_mm=(1.0, -1.0, 1.0))
    with pytest.raises(ValueError, match="quadratic_mm_per_step2"):
        ActuationMap(quadratic_mm_per_step2=-1.0)
    with pytest.raises(ValueError, match="law"):
        ActuationMap(law="cubic")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="steps"):
        MAPS["linear"].elongation_mm([1.0, 2.0])
    with pytest.raises(ValueError, match="max_elongation_mm"):
        MAPS["tanh"].steps_for_elongation([12.0, 0.0, 0.0])


def test_actuation_map_is_hashable_and_frozen() -> None:
    assert hash(MAPS["tanh"]) == hash(
        ActuationMap(steps_per_mm=100.0, law="tanh", max_elongation_mm=(12.0, 10.0, 15.0))
    )
    with pytest.raises(AttributeError):
        MAPS["linear"].law = "tanh"  # type: ignore[misc]


# -------------------------------------------------------------------- plants


def make_tendon() -> TendonPlanarRobot:
    return TendonPlanarRobot(TendonPlanarParams())


def make_pneumatic() -> Pneumatic3ChamberRobot:
    return Pneumatic3ChamberRobot(Pneumatic3ChamberParams())


@pytest.mark.parametrize("make", [make_tendon, make_pneumatic])
def test_step_speed_limit_and_clamp(make: MakeRobot) -> None:
    robot = make()
    lower, upper = robot.actuator_limits()
    speed = np.asarray(robot.params.max_actuator_speed)
    state = robot.initial_state()
    assert state.actuator_position.shape == (len(robot.actuator_names),)
    target = upper + 10.0
    nxt = robot.step(state, target, 0.1)
    np.testing.assert_allclose(nxt.actuator_position - state.actuator_position, speed * 0.1)
    assert nxt.time_s == pytest.approx(0.1)
    for _ in range(200):
        nxt = robot.step(nxt, target, 0.1)
    np.testing.assert_allclose(nxt.actuator_position, upper)
    low = robot.step(nxt, lower - 10.0, 1e6)
    np.testing.assert_allclose(low.actuator_position, lower)
    # a reachable close command is hit exactly; dt = 0 does not move
    mid = (lower + upper) / 2
    close = robot.step(RobotState(mid), mid + speed * 0.01, 0.1)
    np.testing.assert_allclose(close.actuator_position, mid + speed * 0.01)
    assert np.array_equal(robot.step(close, upper, 0.0).actuator_position, mid + speed * 0.01)


@pytest.mark.parametrize("make", [make_tendon, make_pneumatic])
def test_state_is_immutable_and_step_is_pure(make: MakeRobot) -> None:
    robot = make()
    state = robot.initial_state()
    with pytest.raises(ValueError):
        state.actuator_position[0] = 1.0
    before = state.actuator_position.copy()
    a = robot.step(state, [5.0, 0.5, 1.0], 0.2)
    b = robot.step(state, [5.0, 0.5, 1.0], 0.2)
    assert np.array_equal(state.actuator_position, before)
    assert np.array_equal(a.actuator_position, b.actuator_position)
    assert not a.actuator_position.flags.writeable
    with pytest.raises(ValueError, match="actuator_command"):
        robot.step(state, [1.0, 2.0], 0.1)
    with pytest.raises(ValueError, match="dt_s"):
        robot.step(state, [1.0, 2.0, 3.0], -0.1)


@pytest.mark.parametrize("make", [make_tendon, make_pneumatic])
def test_geometry_outputs_are_consistent(make: MakeRobot) -> None:
    robot = make()
    _, upper = robot.actuator_limits()
    state = RobotState(upper * np.array([0.3, 0.4, 0.9]))
    tip = robot.tip_position_mm(state)
    backbone = robot.backbone_mm(state, 25)
    assert backbone.shape == (25, 3)
    np.testing.assert_allclose(backbone[-1], tip, atol=1e-9)
    rot = robot.tip_rotation(state)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    tangent = backbone[-1] - backbone[-2]
    assert np.dot(rot[:, 2], tangent / np.linalg.norm(tangent)) > 0.99


def test_tendon_defaults_and_tip() -> None:
    robot = make_tendon()
    assert robot.params.length_mm == 65.0
    np.testing.assert_allclose(robot.tip_position_mm(robot.initial_state()), [0, 0, 65.0])
    state = RobotState([10.0, 0.2, -1.5])
    expected = km.tendon_tip_position([10.0, 0.2, -1.5], 65.0, robot.params.tendon_spacing_mm)
    np.testing.assert_allclose(robot.tip_position_mm(state), expected)
    np.testing.assert_allclose(robot.backbone_mm(state)[0], [0, 0, 10.0])
    with pytest.raises(ValueError, match="tendon_spacing_mm"):
        TendonPlanarParams(tendon_spacing_mm=0.0)


@given(st.lists(st.floats(-5000.0, 5000.0), min_size=3, max_size=3))
def test_pneumatic_chambers_never_shorter_than_initial(command: list[float]) -> None:
    robot = make_pneumatic()
    state = robot.step(robot.initial_state(), command, 10.0)
    lengths = robot.chamber_lengths_mm(state)
    assert np.all(lengths >= robot.params.length_mm)
    np.testing.assert_allclose(
        robot.tip_position_mm(state),
        km.chamber_lengths_tip_position(lengths, robot.params.chamber_offset_mm),
    )


def test_pneumatic_defaults_and_validation() -> None:
    robot = make_pneumatic()
    np.testing.assert_allclose(robot.tip_position_mm(robot.initial_state()), [0, 0, 90.0])
    # inflating chamber 1 alone (at +y, Eq. 3.12) bends the robot towards -y
    state = RobotState([500.0, 0.0, 0.0])
    assert robot.tip_position_mm(state)[1] < 0
    with pytest.raises(ValueError, match="lower_limits"):
        Pneumatic3ChamberParams(lower_limits=(-1.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="actuation_map"):
        Pneumatic3ChamberParams(actuation_map=ActuationMap(steps_per_mm=(1.0, 1.0)))
