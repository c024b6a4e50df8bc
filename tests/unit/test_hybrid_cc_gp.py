"""Hybrid CC + GP controller (§6.5): the online GP, its window, N_c, limits, the §6.6.4 spline,
and the §6.6.3 scenarios' compensator as Eq. 6.42-6.43 print it (dp_e in mm)."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from sklearn.gaussian_process import GaussianProcessRegressor
from sklearn.gaussian_process.kernels import RBF, ConstantKernel, WhiteKernel

from controllers.cc_model import cc_step
from controllers.hybrid_cc_gp import (
    HybridNode,
    HybridParams,
    OnlineGP,
    SplineChamberModel,
    fit_length_splines,
    tip_to_elongations,
)
from controllers.lgpr import neg_log_marginal_likelihood
from hil import kinematics
from hil.cc_models import ChamberCCModel
from hil.messages import ActuatorCommand, Target, TipPose
from hil.scenario.loader import load


def _batch_mean(gp: OnlineGP, x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    """Posterior mean of a GP fitted in one batch on (x, y), written out: the reference."""
    h = gp.hyper
    amp, ell, noise = h.signal_std ** 2, h.lengths, h.noise_std ** 2
    xs, qs = x / gp.input_scale, xq / gp.input_scale

    def rbf(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        d = (a[:, None, :] - b[None, :, :]) / ell
        return amp * np.exp(-0.5 * np.sum(d * d, axis=2))

    mu, sd = y.mean(axis=0), y.std(axis=0)
    k = rbf(xs, xs) + (noise + 1e-10) * np.eye(len(xs))
    alpha = np.linalg.solve(k, (y - mu) / sd)
    return mu + sd * (rbf(qs, xs) @ alpha)


def _data(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(0, 1500, (n, 3)), rng.normal(0, 1.0, (n, 3))])
    y = np.column_stack([np.sin(x[:, 0] / 400) + 0.3 * x[:, 3], np.cos(x[:, 1] / 500),
                         0.5 * x[:, 4] * x[:, 5]]) + rng.normal(0, 0.02, (n, 3))
    return x, y


def test_online_gp_equals_a_batch_gp_on_its_window_and_drops_the_oldest() -> None:
    x, y = _data(260)
    gp = OnlineGP(6, n_max=120, refit_every=50, max_iter=20,
                  input_scale=np.array([1500.0] * 3 + [1.0] * 3))
    for xi, yi in zip(x, y, strict=True):
        gp.add(xi, yi)
    assert len(gp) == 120
    np.testing.assert_allclose(np.array(gp.x) * gp.input_scale, x[-120:])  # newest 120 kept
    assert gp.n_fits == 1 + 260 // 50  # first fit, then every refit_every samples: bounded
    xq, _ = _data(15, seed=1)
    want = _batch_mean(gp, x[-120:], y[-120:], xq)
    got = np.array([gp.predict(q) for q in xq])
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-8)
    # a GP that also kept the dropped samples predicts differently: the window matters
    assert not np.allclose(_batch_mean(gp, x, y, xq), want, atol=1e-3)


def test_hyperparameters_raise_the_marginal_likelihood_that_sklearn_computes() -> None:
    """The fit maximises the log marginal likelihood of the 3 standardised outputs under one
    kernel: the same function as scikit-learn's GaussianProcessRegressor (C x RBF(ARD) +
    White, normalize_y), which serves as the reference here."""
    x, y = _data(100)
    gp = OnlineGP(6, n_max=200, refit_every=100, max_iter=30,
                  input_scale=np.array([1500.0] * 3 + [1.0] * 3))
    initial = gp.theta.copy()
    for xi, yi in zip(x, y, strict=True):
        gp.add(xi, yi)
    assert gp.n_fits == 2  # at the first two samples, then at the 100th
    kern = ConstantKernel(1.0, (1e-3, 1e3)) * RBF(np.ones(6), (1e-2, 1e2)) + \
        WhiteKernel(0.1, (1e-5, 1e1))
    ref = GaussianProcessRegressor(kern, optimizer=None, normalize_y=True)
    ref.fit(np.array(gp.x), np.array(gp.y))

    def sk_theta(theta: np.ndarray) -> np.ndarray:  # log std -> sklearn's log variance
        return np.concatenate([[2 * theta[0]], theta[1:-1], [2 * theta[-1]]])

    ys = (np.array(gp.y) - np.array(gp.y).mean(0)) / np.array(gp.y).std(0)
    for theta in (initial, gp.theta):
        ours, grad = neg_log_marginal_likelihood(theta, np.array(gp.x), ys)
        sk, sk_grad = ref.log_marginal_likelihood(sk_theta(theta), eval_gradient=True)
        assert -ours == pytest.approx(sk, rel=1e-9)
        chain = np.concatenate([[2.0], np.ones(6), [2.0]])  # d/dlog std = 2 d/dlog var
        np.testing.assert_allclose(-grad, sk_grad * chain, rtol=1e-6, atol=1e-6)
    assert ref.log_marginal_likelihood(sk_theta(gp.theta)) > \
        ref.log_marginal_likelihood(sk_theta(initial)) + 10


class _Ctx:
    """The node's run-time view for a unit test: state, latest inputs, emitted commands."""

    def __init__(self, node: HybridNode) -> None:
        self.state = node.initial_state(np.random.default_rng(0))
        self.inputs: dict[str, Any] = {}
        self.commands: list[np.ndarray] = []
        self.time_s = 0.0

    def latest(self, port: str) -> Any:
        return self.inputs.get(port)

    def emit(self, port: str, msg: Any) -> None:
        assert port == "command" and isinstance(msg, ActuatorCommand)
        self.commands.append(np.asarray(msg.position))


def _close_loop(params: HybridParams, steps: int, upper: float = 1500.0) -> _Ctx:
    """Drive the node on a plant whose stepper map is 1.6x the model's (the model is wrong),
    the target running round a 24 mm circle 95 mm above the base."""
    node = HybridNode("c", params, np.zeros(3), np.zeros(3), np.full(3, upper))
    plant = ChamberCCModel(90.0, 4.0, (62.5, 62.5, 62.5))
    ctx = _Ctx(node)
    u = np.zeros(3)
    for k in range(steps):
        ctx.time_s = 0.05 * k
        tip = plant.tip_position_mm(u)
        ctx.inputs["feedback"] = TipPose(t_sample_s=ctx.time_s, position_mm=tip)
        a = 2 * np.pi * k / 300
        target = np.array([12 * np.cos(a), 12 * np.sin(a), 95.0])
        node._on_target(ctx, Target(t_sample_s=ctx.time_s, position_mm=target, index=k, cycle=0))
        u = ctx.commands[-1]
    return ctx


def test_compensation_is_off_before_n_c_and_on_after() -> None:
    params = HybridParams(kp=0.1, n_c=40, n_max=80, refit_every=40, max_step=(50.0,) * 3)
    hybrid, cc = _close_loop(params, 39), _close_loop(HybridParams(
        kp=0.1, n_c=40, n_max=80, refit_every=40, max_step=(50.0,) * 3, compensate=False), 39)
    # 39 steps give 38 samples < N_c: the hybrid commands are exactly the CC ones
    np.testing.assert_array_equal(np.array(hybrid.commands), np.array(cc.commands))
    assert not hybrid.state["compensating"]
    later = _close_loop(params, 60)
    assert later.state["compensating"] and later.state["gp"].n_added == 59
    assert not np.allclose(later.commands[-1], _close_loop(HybridParams(
        kp=0.1, n_c=40, n_max=80, refit_every=40, max_step=(50.0,) * 3, compensate=False),
        60).commands[-1])


def test_commands_respect_limits_and_rates() -> None:
    params = HybridParams(kp=0.1, n_c=20, n_max=60, refit_every=30, max_step=(20.0, 30.0, 40.0),
                          error_gain=5.0)
    ctx = _close_loop(params, 120, upper=300.0)  # low limits: the circle is out of reach
    cmds = np.array([np.zeros(3), *ctx.commands])
    assert np.all(cmds >= 0.0) and np.all(cmds <= 300.0)
    assert np.any(cmds == 300.0)  # the limit is reached, so the clamp was exercised
    assert np.all(np.abs(np.diff(cmds, axis=0)) <= np.array([20.0, 30.0, 40.0]) + 1e-9)


def test_tip_to_elongations_inverts_the_cc_forward_kinematics() -> None:
    for lengths in ([95.0, 91.0, 90.5], [90.0, 98.0, 93.0], [92.0, 92.0, 92.0]):
        p = kinematics.chamber_lengths_tip_position(np.array(lengths), 4.0)
        np.testing.assert_allclose(tip_to_elongations(p, 90.0, 4.0), np.array(lengths) - 90.0,
                                   atol=1e-9)


def test_spline_recovers_a_nonlinear_stepper_to_length_map() -> None:
    rng = np.random.default_rng(3)
    steps = rng.uniform(0, 1500, (400, 3))
    e_max = np.array([12.0, 14.0, 10.0])
    elong = e_max * np.tanh(steps / 700.0) + rng.normal(0, 0.05, (400, 3))
    splines = fit_length_splines(steps, elong, knots=10)
    model = SplineChamberModel(90.0, 4.0, (100.0, 100.0, 100.0), tuple(splines))
    q = np.array([[200.0, 600.0, 1100.0], [900.0, 300.0, 700.0]])
    for qi in q:
        e, slope = model._elong_and_slope(qi)
        np.testing.assert_allclose(e, e_max * np.tanh(qi / 700.0), atol=0.25)
        np.testing.assert_allclose(slope, e_max / 700.0 / np.cosh(qi / 700.0) ** 2, rtol=0.3)
        # the Jacobian is the chain rule through the spline slopes (finite differences)
        h = 1e-3
        fd = np.column_stack([(model.tip_position_mm(qi + h * np.eye(3)[j])
                               - model.tip_position_mm(qi - h * np.eye(3)[j])) / (2 * h)
                              for j in range(3)])
        np.testing.assert_allclose(model.jacobian(qi), fd, rtol=1e-4, atol=1e-7)
    linear = ChamberCCModel(90.0, 4.0, (100.0, 100.0, 100.0))
    assert np.linalg.norm(model.tip_position_mm(q[0]) - linear.tip_position_mm(q[0])) > 1.0


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="n_c"):
        HybridParams(n_c=300, n_max=200)
    with pytest.raises(ValueError, match="kp"):
        HybridParams(kp=0.0)


def test_compensation_waits_for_compensate_from_s() -> None:
    """§6.6.4: the whole first cycle is CC even after N_c samples; compensation from then on."""
    base = dict(kp=0.1, n_c=20, n_max=80, refit_every=40, max_step=(50.0,) * 3)
    waiting = _close_loop(HybridParams(**base, compensate_from_s=2.5), 50)  # t = 2.45 s at the end
    cc = _close_loop(HybridParams(**base, compensate=False), 50)
    np.testing.assert_array_equal(np.array(waiting.commands), np.array(cc.commands))
    assert not waiting.state["compensating"]
    assert _close_loop(HybridParams(**base, compensate_from_s=2.5), 52).state["compensating"]
    with pytest.raises(ValueError, match="compensate_from_s"):
        HybridParams(compensate_from_s=-1.0)


def _step_ratio(params: HybridParams, short_mm: float, steps: int = 30) -> float:
    """|du| of the last step over the CC step from the same u, for a tip stuck ``short_mm``
    from a held target: every sample says the step fell short by the whole dp* (Eq. 6.42,
    dz = 0)."""
    u0 = np.full(3, 600.0)
    node = HybridNode("h", params, u0, np.zeros(3), np.full(3, 1500.0))
    ctx = _Ctx(node)
    tip = np.array([0.0, 0.0, 95.0])
    target = tip + np.array([short_mm, 0.0, 0.0])
    for k in range(steps):
        ctx.time_s = 0.05 * k
        ctx.inputs["feedback"] = TipPose(t_sample_s=ctx.time_s, position_mm=tip)
        node._on_target(ctx, Target(t_sample_s=ctx.time_s, position_mm=target, index=k, cycle=0))
    assert ctx.state["compensating"]
    u = ctx.commands[-2]
    du_cc = cc_step(ctx.state["model"], u, tip, target, u0, params.kp, params.beta) - u
    return float(np.linalg.norm(ctx.commands[-1] - u) / np.linalg.norm(du_cc))


@pytest.mark.parametrize("name", ["ch6-hybrid-pentagram", "ch6-hybrid-circle"])
def test_compensation_grows_with_the_square_of_the_error(name: str) -> None:
    """Eq. 6.43, dp~* = dp* + dp_e |dp*| with dp_e in mm: a tip 3 mm short (dp_e = dp*) gets
    1 + 3 = 4x the CC step, 1 mm short 2x. Learning dp_e per mm of |dp*| (the scenarios' old
    setting) gives 2x whatever the error, i.e. only a doubled Kp."""
    params = load(name, []).controller.params
    assert isinstance(params, HybridParams)
    quick = dataclasses.replace(params, n_c=20, n_max=40, refit_every=20, max_step=(),
                                beta=0.0)  # no null-space term: du is J+ dp~* alone
    assert _step_ratio(quick, 3.0) == pytest.approx(4.0, rel=0.02)
    assert _step_ratio(quick, 1.0) == pytest.approx(2.0, rel=0.02)
