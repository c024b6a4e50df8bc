"""Model-free Jacobian controller (Eq. 6.7-6.11, 5.6-5.9): the maths exactly, and the limits."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from controllers.model_free_jacobian import (
    ModelFreeJacobianNode,
    ModelFreeJacobianParams,
    damped_pinv,
    initial_jacobian,
    jacobian_rank,
    limit_step,
    secant_update,
    weighting,
)
from hil.errors import HilError
from hil.messages import ActuatorCommand, Message, Target, frozen_array


def _weighted_norm(d_jac: np.ndarray, w: np.ndarray | None) -> float:
    return float(np.linalg.norm(d_jac if w is None else d_jac / w[None, :]))


@pytest.mark.parametrize("weighted", [False, True])
@pytest.mark.parametrize("m", [2, 3])
def test_secant_update_is_exact_and_the_least_weighted_frobenius_change(weighted: bool,
                                                                        m: int) -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        jac = rng.normal(size=(m, 3))
        w = np.abs(rng.normal(size=3)) + 0.2 if weighted else None
        du, dz = rng.normal(size=3), rng.normal(size=m)
        new = secant_update(jac, du, dz, w)
        np.testing.assert_allclose(new @ du, dz, atol=1e-12)  # the secant condition
        best = _weighted_norm(new - jac, w)
        # the least-norm solution of the linear constraint on vec(dJ W^-1), solved generally
        wd = np.ones(3) if w is None else w
        a = np.kron(wd * du, np.eye(m))  # (J_hat + dJ_hat) W du = dz, column-major vec
        d_hat = np.linalg.lstsq(a, dz - jac @ du, rcond=None)[0].reshape(3, m).T
        np.testing.assert_allclose(new - jac, d_hat * wd[None, :], atol=1e-10)
        # any other J with the same secant condition changes more: add N with N du = 0
        for _ in range(5):
            n = rng.normal(size=(m, 3))
            n -= np.outer(n @ du, du) / (du @ du)
            other = new + 0.1 * n
            np.testing.assert_allclose(other @ du, dz, atol=1e-12)
            assert _weighted_norm(other - jac, w) > best


def test_secant_update_refuses_a_zero_step() -> None:
    with pytest.raises(ValueError, match="non-zero du"):
        secant_update(np.eye(2, 3), np.zeros(3), np.ones(2))


def test_secant_tolerance_is_the_least_change_within_the_noise() -> None:
    rng = np.random.default_rng(3)
    w = np.array([100.0, 10.0, 0.5])  # columns of very different scales (mm/rad vs mm/mm)
    for _ in range(20):
        jac = rng.normal(size=(3, 3)) * w
        du = rng.normal(size=3) / w
        dz = rng.normal(size=3) * 3.0
        r = np.linalg.norm(dz - jac @ du)
        tol = 0.4 * r
        new = secant_update(jac, du, dz, w, tolerance=tol)
        # the relaxed constraint holds with equality (the least change stops on its boundary)
        assert np.linalg.norm(dz - new @ du) == pytest.approx(tol, rel=1e-9)
        # and the change is the exact update's, shortened by 1 - tol/|r| (same direction)
        exact = secant_update(jac, du, dz, w)
        np.testing.assert_allclose(new - jac, (exact - jac) * (1 - tol / r), atol=1e-10)
        # a residual already within the noise changes nothing
        np.testing.assert_array_equal(secant_update(jac, du, dz, w, tolerance=2 * r), jac)


def test_weighted_inverse_is_independent_of_the_actuator_units() -> None:
    """Eq. 5.9 inverted in the weighted coordinates: re-scaling an actuator's unit (its column
    by c, its W entry by c) leaves the commanded physical motion the same, damped or not."""
    jac = np.array([[150.0, 2.0, 0.3], [10.0, 12.0, -0.2], [5.0, -3.0, 0.9]])
    c = np.array([0.01, 1.0, 40.0])  # new units: u' = u / c, so J' = J c
    dz = np.array([1.0, -2.0, 0.5])
    for damping in (0.0, 0.05):
        params = ModelFreeJacobianParams(init_step=(1.0, 1.0, 1.0), weighted_inverse=True,
                                         damping=damping)
        moves = []
        for scale in (np.ones(3), c):
            j = jac * scale
            node = ModelFreeJacobianNode("c", params, np.zeros(3), np.full(3, -1e9),
                                         np.full(3, 1e9))
            ctx = _Ctx(node.initial_state(np.random.default_rng(0)))
            s = ctx.state
            s.phase, s.jac, s.w, s.t_feedback_s = "servo", j, weighting(j), -1.0
            node._servo(ctx, s, np.zeros(3), dz / params.kp, np.zeros(3))  # type: ignore
            moves.append(ctx.sent[-1] * scale)  # the motion in the first units
        np.testing.assert_allclose(moves[0], moves[1], rtol=1e-9)
    # damping J itself is not: the small column is damped away in one unit system only
    plain = [damped_pinv(jac * sc, 0.05) @ dz * sc for sc in (np.ones(3), c)]
    assert not np.allclose(plain[0], plain[1], rtol=1e-3)


def test_initialisation_recovers_a_known_linear_map() -> None:
    a = np.array([[0.6, -0.3, -0.3], [0.0, 0.52, -0.52]])  # px per step
    init = np.array([10.0, -20.0, 5.0])
    dz = np.stack([a[:, i] * init[i] for i in range(3)])  # actuate each DoF in turn
    jac = initial_jacobian(init, dz)
    np.testing.assert_allclose(jac, a)
    np.testing.assert_allclose(weighting(jac), np.linalg.norm(a, axis=0))
    with pytest.raises(ValueError):
        initial_jacobian(np.array([1.0, 0.0, 1.0]), dz)


def test_damped_pinv_and_step_limit() -> None:
    jac = np.array([[1.0, 0.0, 0.0], [0.0, 2.0, 0.0]])
    np.testing.assert_allclose(damped_pinv(jac, 0.0), np.linalg.pinv(jac))
    damped = damped_pinv(jac, 0.1)  # shrinks the inverse, never grows it
    assert np.linalg.norm(damped, 2) < np.linalg.norm(np.linalg.pinv(jac), 2)
    du = limit_step(np.array([100.0, -25.0, 10.0]), np.array([50.0, 50.0, 50.0]))
    np.testing.assert_allclose(du, [50.0, -12.5, 5.0])  # direction kept
    np.testing.assert_allclose(limit_step(np.array([1.0, 2.0]), np.array([5.0, 5.0])), [1, 2])


# -- the node, driven by hand against a linear plant -------------------------------------------
@dataclass(frozen=True, kw_only=True, eq=False)
class _Motion(Message):
    z_px: np.ndarray


class _Ctx:
    """The part of `hil.node.Context` the controller uses (state, latest, emit, time)."""

    def __init__(self, state: object) -> None:
        self.state, self.time_s, self.inputs = state, 0.0, {}
        self.sent: list[np.ndarray] = []

    def latest(self, port: str) -> Message | None:
        return self.inputs.get(port)

    def emit(self, port: str, msg: Message) -> None:
        assert port == "command" and isinstance(msg, ActuatorCommand)
        self.sent.append(np.asarray(msg.position))


def _run(params: ModelFreeJacobianParams, a: np.ndarray, goal: np.ndarray, steps: int,
         lower: float = 0.0, upper: float = 1500.0) -> tuple[_Ctx, ModelFreeJacobianNode]:
    """Closed loop on z = A (u - u0): a new feedback before each target."""
    u_init = np.zeros(3)
    node = ModelFreeJacobianNode("c", params, u_init, np.full(3, lower), np.full(3, upper))
    ctx = _Ctx(node.initial_state(np.random.default_rng(0)))
    u0 = np.asarray(params.start_position)
    for k in range(steps):
        ctx.time_s = 0.05 * k
        u = ctx.sent[-1] if ctx.sent else u_init
        z = a @ (u - u0)
        ctx.inputs["feedback"] = _Motion(t_sample_s=ctx.time_s, z_px=frozen_array(z))
        target = Target(t_sample_s=ctx.time_s, position_mm=frozen_array(goal), index=0,
                        cycle=0)
        node._on_target(ctx, target)  # type: ignore[arg-type]
    return ctx, node


A = np.array([[0.6, -0.3, -0.3], [0.0, 0.52, -0.52]])


def test_node_initialises_tracks_and_respects_rate_and_actuator_limits() -> None:
    params = ModelFreeJacobianParams(init_step=(10.0, 10.0, 10.0),
                                     start_position=(500.0, 500.0, 500.0), max_step=(40.0,) * 3,
                                     feedback_origin=(200.0, 200.0), damping=0.0)
    goal = np.array([230.0, 185.0])
    ctx, node = _run(params, A, goal, 80)
    sent = np.stack(ctx.sent)
    steps = np.abs(np.diff(np.vstack([np.zeros(3), sent]), axis=0))
    assert np.all(steps <= 40.0 + 1e-9)  # max_step per control step, approach included
    assert ctx.state.phase == "servo"
    np.testing.assert_allclose(ctx.state.jac, A, atol=1e-9)  # a linear map: J stays A
    u = sent[-1]
    np.testing.assert_allclose(A @ (u - 500.0) + 200.0, goal, atol=1e-6)


def test_node_holds_actuator_limits_when_the_goal_is_out_of_reach() -> None:
    params = ModelFreeJacobianParams(init_step=(10.0, 10.0, 10.0),
                                     start_position=(500.0, 500.0, 500.0), max_step=(50.0,) * 3,
                                     feedback_origin=(200.0, 200.0), max_task_step=20.0)
    ctx, _ = _run(params, A, np.array([5000.0, 200.0]), 200, lower=0.0, upper=800.0)
    sent = np.stack(ctx.sent)
    assert sent.min() >= 0.0 and sent.max() <= 800.0
    assert sent[-1, 0] == 800.0  # pushed to the limit, and held there


def test_secant_learning_corrects_a_wrong_initial_jacobian() -> None:
    """A plant whose map changes after the initialisation: the updates follow it (Eq. 6.10)."""
    params = ModelFreeJacobianParams(init_step=(10.0, 10.0, 10.0),
                                     start_position=(500.0, 500.0, 500.0), max_step=(50.0,) * 3,
                                     feedback_origin=(0.0, 0.0), max_task_step=5.0,
                                     min_update_motion=0.1)  # noise-free: learn on every step
    node = ModelFreeJacobianNode("c", params, np.zeros(3), np.zeros(3), np.full(3, 1500.0))
    ctx = _Ctx(node.initial_state(np.random.default_rng(0)))
    rot = np.array([[0.0, -1.0], [1.0, 0.0]]) * 0.8 + np.eye(2) * 0.6  # image rotated by 53°
    z_shift = np.zeros(2)
    u_last = np.full(3, 500.0)
    goals = [np.array([40.0 * np.cos(t), 40.0 * np.sin(t)]) for t in np.linspace(0, 12, 400)]
    errors = []
    for k, goal in enumerate(goals):
        ctx.time_s = 0.05 * k
        u = ctx.sent[-1] if ctx.sent else np.zeros(3)
        a = A if ctx.state.phase != "servo" or k < 30 else rot @ A
        if k == 30:  # the map changes: keep z continuous at the switch
            z_shift = (A - rot @ A) @ (u_last - 500.0)
        z = a @ (u - 500.0) + z_shift
        u_last = u
        ctx.inputs["feedback"] = _Motion(t_sample_s=ctx.time_s, z_px=frozen_array(z))
        target = Target(t_sample_s=ctx.time_s, position_mm=frozen_array(goal), index=0,
                        cycle=0)
        node._on_target(ctx, target)  # type: ignore[arg-type]
        errors.append(float(np.linalg.norm(goal - z)))
    assert ctx.state.updates > 50
    assert np.mean(errors[-100:]) < 2.0  # tracking again
    # the learned J maps like the new plant on the moves made (1.26 without the updates)
    assert np.linalg.norm(ctx.state.jac @ np.linalg.pinv(rot @ A) - np.eye(2)) < 0.3


def _lagging_init(settle: int, accumulate: bool = False) -> tuple[_Ctx, ModelFreeJacobianNode]:
    """Drives that make at most 4 units per step, behind an init step of 10 (> max_step)."""
    from hil.messages import ActuatorState

    params = ModelFreeJacobianParams(init_step=(10.0, 10.0, 10.0),
                                     start_position=(500.0, 500.0, 500.0), max_step=(8.0,) * 3,
                                     feedback_origin=(0.0, 0.0), damping=0.0,
                                     init_settle_steps=settle, accumulate_secant=accumulate,
                                     min_update_motion=5.0)
    node = ModelFreeJacobianNode("c", params, np.full(3, 500.0), np.zeros(3),
                                 np.full(3, 1500.0))
    ctx = _Ctx(node.initial_state(np.random.default_rng(0)))
    u = np.full(3, 500.0)
    for k in range(40):
        ctx.time_s = 0.05 * k
        if ctx.sent:
            u = u + np.clip(ctx.sent[-1] - u, -4.0, 4.0)
        ctx.inputs["actuator_state"] = ActuatorState(t_sample_s=ctx.time_s,
                                                     position=frozen_array(u),
                                                     velocity=frozen_array(np.zeros(3)))
        ctx.inputs["feedback"] = _Motion(t_sample_s=ctx.time_s, z_px=frozen_array(A @ (u - 500)))
        node._on_target(ctx, Target(t_sample_s=ctx.time_s,  # type: ignore[arg-type]
                                    position_mm=frozen_array(A @ (u - 500)), index=0, cycle=0))
        if ctx.state.phase == "servo":
            break
    return ctx, node


def test_settled_initialisation_divides_by_the_reported_increment() -> None:
    ctx, _ = _lagging_init(settle=5)
    assert ctx.state.phase == "servo"
    np.testing.assert_allclose(ctx.state.jac, A, atol=1e-9)  # held until reached: exact
    ctx, _ = _lagging_init(settle=0)  # read at once and divided by 10: 0.4 of A
    np.testing.assert_allclose(ctx.state.jac, 0.4 * A, atol=1e-9)


def test_accumulated_secant_keeps_its_reference_while_skipping() -> None:
    ctx, node = _lagging_init(settle=5, accumulate=True)
    st = ctx.state
    ref = st.u_prev.copy()
    u = ref + np.array([1.0, 0.0, 0.0])  # |W du| = 0.6 < 5: skipped, reference kept
    node._learn(st, A @ (u - 500), u)
    assert st.skipped == 1 and np.array_equal(st.u_prev, ref)
    ctx2, node2 = _lagging_init(settle=5, accumulate=False)
    node2._learn(ctx2.state, A @ (u - 500), u)
    assert np.array_equal(ctx2.state.u_prev, u)  # one-step secants: the reference moves on


def test_an_initialisation_that_sees_too_little_motion_is_a_clear_error() -> None:
    """Feedback that only one actuator moves (a whole-pixel template between frames sees the
    others' small steps as 0): J has rank 1 < 2 task coordinates, and the run says so instead
    of failing later in a singular inverse."""
    assert jacobian_rank(A) == 2 and jacobian_rank(np.zeros((2, 3))) == 0
    assert jacobian_rank(np.array([[0.0, -0.4, 0.0], [0.0, 0.2, 0.0]])) == 1
    assert jacobian_rank(np.full((2, 3), np.nan)) == 0
    params = ModelFreeJacobianParams(init_step=(10.0, 10.0, 10.0),
                                     start_position=(500.0, 500.0, 500.0), max_step=(40.0,) * 3,
                                     feedback_origin=(200.0, 200.0))
    one_column = np.array([[0.0, -0.4, 0.0], [0.0, 0.2, 0.0]])
    with pytest.raises(HilError, match=r"c: the initialisation \(Eq. 6.9\) saw the feedback "
                                       r"move in fewer than 2 independent directions"):
        _run(params, one_column, np.array([230.0, 185.0]), 20)


@pytest.mark.parametrize("origin", [(0.0,), (1.0, 2.0, 3.0), (200.0, float("nan"))])
def test_a_feedback_origin_that_is_not_a_pixel_is_refused(origin: tuple[float, ...]) -> None:
    """The origin is added to the template's z_px (u, v): one value would broadcast silently."""
    with pytest.raises(ValueError, match="feedback_origin must be empty or 2 finite values"):
        ModelFreeJacobianParams(init_step=(10.0, 10.0, 10.0), feedback_origin=origin)
