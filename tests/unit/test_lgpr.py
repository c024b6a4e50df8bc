"""LGPR maths (thesis §4.2.3, Eq. 4.8-4.12) and the lgpr controller's limits."""

from __future__ import annotations

import numpy as np
import pytest

from controllers.lgpr import (
    Hyper,
    Lgpr,
    LgprConfig,
    LocalGP,
    cholesky_delete_first,
    cholesky_insert,
    fit_hyperparameters,
    kmeans_similarity,
    neg_log_marginal_likelihood,
    nonredundant_mask,
    project_nonredundant,
    similarity,
)
from controllers.lgpr_controller import LgprNode, LgprParams


def _hyper(d: int) -> Hyper:
    return Hyper(2.0, np.linspace(0.7, 1.5, d), 0.05)


def test_insert_and_delete_equal_a_fresh_factorisation() -> None:
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(80, 5)), rng.normal(size=(80, 2))
    model = LocalGP(x[:20], y[:20], [_hyper(5), Hyper(1.0, np.ones(5), 0.2)], n_u=3)
    for i in range(20, 80):
        if len(model) >= 30:
            model.delete_oldest()  # Eq. 4.11
        model.insert(x[i], y[i])  # Eq. 4.9-4.10
        if i % 7 == 0 or i == 79:
            fresh = LocalGP(model.x, model.y, model.hypers, n_u=3)
            for s in range(2):
                np.testing.assert_allclose(model.chols[s], fresh.chols[s], rtol=0, atol=1e-10)
                np.testing.assert_allclose(model.betas[s], fresh.betas[s], rtol=1e-8, atol=1e-8)
    np.testing.assert_array_equal(model.x, x[50:80])  # the oldest went first, order is kept
    q = rng.normal(size=5)
    np.testing.assert_allclose(model.predict(q), fresh.predict(q), atol=1e-9)


def test_cholesky_primitives() -> None:
    rng = np.random.default_rng(0)
    a = rng.normal(size=(12, 12))
    spd = a @ a.T + 12 * np.eye(12)
    lo = np.linalg.cholesky(spd[:11, :11])
    np.testing.assert_allclose(cholesky_insert(lo, spd[:11, 11], spd[11, 11]),
                               np.linalg.cholesky(spd), atol=1e-12)
    np.testing.assert_allclose(cholesky_delete_first(np.linalg.cholesky(spd)),
                               np.linalg.cholesky(spd[1:, 1:]), atol=1e-12)
    with pytest.raises(np.linalg.LinAlgError):
        cholesky_insert(lo, spd[:11, 0], spd[0, 0])  # a duplicate row: not positive definite


def test_marginal_likelihood_gradient_and_fit() -> None:
    rng = np.random.default_rng(1)
    x = rng.uniform(-3, 3, size=(60, 2))
    y = np.sin(x[:, 0]) + 0.05 * rng.normal(size=60)  # x[:, 1] is irrelevant
    theta = np.log([1.0, 1.0, 1.0, 0.1])
    _, grad = neg_log_marginal_likelihood(theta, x, y)
    eps = 1e-6
    numeric = [(neg_log_marginal_likelihood(theta + eps * e, x, y)[0]
                - neg_log_marginal_likelihood(theta - eps * e, x, y)[0]) / (2 * eps)
               for e in np.eye(4)]
    np.testing.assert_allclose(grad, numeric, rtol=1e-4, atol=1e-4)
    h = fit_hyperparameters(x, y, min_noise_std=1e-3)
    assert h.lengths[1] > 5 * h.lengths[0]  # ARD finds the irrelevant input
    assert 0.01 < h.noise_std < 0.2
    assert (neg_log_marginal_likelihood(h.theta(), x, y)[0]
            < neg_log_marginal_likelihood(theta, x, y)[0])


def test_kmeans_by_similarity_separates_clusters() -> None:
    rng = np.random.default_rng(2)
    centres = np.array([[0.0, 0, 200], [200, 0, 0], [0, 200, 0]])
    pts = np.vstack([c + rng.normal(scale=10, size=(40, 3)) for c in centres])
    found, labels = kmeans_similarity(pts, 3, width=30.0, rng=rng)
    assert len(found) == 3
    for k in range(3):  # each true cluster ends in one label, each label near a true centre
        assert len(set(labels[k * 40:(k + 1) * 40])) == 1
    assert np.min(np.linalg.norm(found[:, None] - centres[None], axis=2), axis=0).max() < 5
    sim = similarity(np.array([0.0, 0, 200]), found, 30.0)
    assert sim.max() > 0.9 and np.sort(sim)[-2] < 1e-6


def _linear_lgpr(rng: np.random.Generator, config: LgprConfig) -> tuple[Lgpr, np.ndarray]:
    jac = np.array([[0.5, -0.25, -0.25], [0.0, 0.43, -0.43]])  # px per step
    u = np.zeros((200, 3))
    u[:, :2] = rng.uniform(0, 100, size=(200, 2))
    du = rng.uniform(-20, 20, size=(200, 3))
    du[:, 2] = 0.0
    dz = du @ jac.T
    return Lgpr.fit(np.hstack([u, dz]), du, config, rng), jac


def test_lgpr_predicts_and_creates_new_models() -> None:
    rng = np.random.default_rng(4)
    lgpr, jac = _linear_lgpr(rng, LgprConfig(clusters=3, similarity_width=40.0,
                                             similarity_threshold=0.1, max_points=80))
    assert len(lgpr.models) == 3
    du = np.array([6.0, -4.0, 0.0])
    pred = lgpr.predict(np.concatenate([[50.0, 50.0, 0.0], jac @ du]))
    np.testing.assert_allclose(pred, du, atol=0.5)  # Eq. 4.8 on the learned inverse map
    # a sample near a model joins it, the model stays within N_max
    r = lgpr.update(np.array([50.0, 50.0, 0.0, 1.0, 1.0]), np.array([1.0, 1.0, 0.0]))
    assert r < 3 and len(lgpr.models) == 3
    for _ in range(100):
        lgpr.update(np.array([50.0, 50.0, 0.0, 1.0, 1.0]), np.array([1.0, 1.0, 0.0]))
    assert max(len(m) for m in lgpr.models) <= 80
    # far from every centre (similarity below the threshold): a new local model of one sample
    far = np.array([0.0, 0.0, 400.0, 2.0, 0.0])
    assert lgpr.update(far, np.array([0.0, 0.0, 3.0])) == 3
    assert len(lgpr.models) == 4 and len(lgpr.models[3]) == 1
    np.testing.assert_allclose(lgpr.models[3].centre, [0.0, 0.0, 400.0])


def test_a_constant_input_keeps_the_data_length_scale() -> None:
    """A cluster whose chamber 3 never leaves zero (Eq. 4.12) must not get a ~0 length there:
    a later sample with u3 a hair above zero would be uncorrelated with the whole model."""
    rng = np.random.default_rng(6)
    x = np.hstack([rng.uniform(0, 100, (60, 2)), np.zeros((60, 1)), rng.uniform(-20, 20, (60, 1))])
    y = 0.3 * x[:, 0] - 2.0 * x[:, 3] + rng.normal(scale=0.5, size=60)
    floor = np.array([50.0, 50.0, 80.0, 10.0])
    h = fit_hyperparameters(x, y, min_noise_std=0.1, spread_floor=floor)
    assert h.lengths[2] >= 0.01 * floor[2]  # bounded from the floor, not from a zero spread
    model = LocalGP(x, y[:, None], [h], n_u=3)
    near = x[0] + np.array([0.0, 0.0, 1.0, 0.0])  # chamber 3 just off zero
    assert model.predict(near)[0] == pytest.approx(model.predict(x[0])[0], abs=0.5)
    assert fit_hyperparameters(x, y, min_noise_std=0.1).lengths[2] < 1e-3  # the old failure


def test_similarity_width_from_the_data() -> None:
    """Width 0: the RMS distance of the samples to their cluster's centre."""
    rng = np.random.default_rng(7)
    lgpr, _ = _linear_lgpr(rng, LgprConfig(clusters=3, similarity_width=0.0))
    width = lgpr.config.similarity_width
    u = np.vstack([m.x[:, :3] for m in lgpr.models])
    dist = np.concatenate([np.linalg.norm(m.x[:, :3] - m.centre, axis=1) for m in lgpr.models])
    assert width == pytest.approx(np.sqrt(np.mean(dist ** 2)), rel=1e-9)
    assert 5.0 < width < np.ptp(u, axis=0).max()


def test_eq_4_12_filter_and_projection() -> None:
    u = np.array([[0.0, 10, 20], [5, 10, 20], [3, 0.4, 9], [1, 1, 1]])
    np.testing.assert_array_equal(nonredundant_mask(u, zero_tol=0.5), [True, False, True, False])
    np.testing.assert_array_equal(project_nonredundant(np.array([30.0, 12, 50])), [18, 0, 38])


def test_controller_respects_rate_and_actuator_limits() -> None:
    node = LgprNode("controller", LgprParams(max_step=(50.0, 50.0, 50.0)), None,
                    np.zeros(3), np.zeros(3), np.full(3, 1500.0))
    rng = np.random.default_rng(5)
    u, on_face = np.zeros(3), 0
    for _ in range(500):
        u_next = node.limit(u, rng.normal(scale=400 if _ % 2 else 30, size=3))
        assert np.all(np.abs(u_next - u) <= 50.0 + 1e-9)  # the rate limit is hard
        assert np.all(u_next >= 0.0) and np.all(u_next <= 1500.0)
        on_face += bool(nonredundant_mask(u_next)[0])
        u = u_next
    assert on_face >= 350  # Eq. 4.12 holds except while crossing to another zero chamber (83 %)
    u = np.array([120.0, 170.0, 300.0])  # off the constraint: back on it at <= max_step a step
    for _ in range(3):
        u_next = node.limit(u, np.zeros(3))
        assert np.all(np.abs(u_next - u) <= 50.0 + 1e-9)
        u = u_next
    np.testing.assert_allclose(u, [0.0, 50.0, 180.0])
    assert u.max() > 100  # it does move
    # a small step on a face keeps the face exactly
    np.testing.assert_allclose(node.limit(np.array([0.0, 80, 40]), np.array([5.0, 3, -2])),
                               [0.0, 78, 33])


def test_waypoint_exploration_covers_the_configuration_space() -> None:
    """§4.3.2's "uniformly distributed actuation input set": the waypoint walk spreads over the
    whole [0, explore_upper] range on the Eq. 4.12 faces; the plain step walk stays near 0."""
    from controllers.lgpr_controller import LgprState

    reach = {}
    for walk in ("waypoints", "steps"):
        params = LgprParams(mode="explore", explore_walk=walk, explore_upper=450.0,
                            explore_step=40.0, max_step=(50.0, 50.0, 50.0))
        node = LgprNode("controller", params, None, np.zeros(3), np.zeros(3),
                        np.full(3, 1500.0))
        s = LgprState(u=np.zeros(3), lgpr=None, rng=np.random.default_rng(8))
        us = []
        for _ in range(1000):
            du = node._explore_step(s)
            u_next = node.limit(s.u, np.clip(s.u + du, 0.0, 450.0) - s.u)
            assert np.all(np.abs(u_next - s.u) <= 50.0 + 1e-9)
            s.u = u_next
            us.append(s.u.copy())
        us_arr = np.array(us)
        assert np.all(us_arr >= 0.0) and np.all(us_arr <= 450.0)
        reach[walk] = np.percentile(us_arr.max(axis=1), 90)
    assert reach["waypoints"] > 300.0  # most of the range, often
    assert reach["steps"] < reach["waypoints"]


def test_explore_samples_learn_the_chained_motion_not_the_anchor_correction() -> None:
    """An anchored estimate's z_px jumps by the drift it corrects; the samples take dz from
    z_chain_px (the matches' own motion), the feature position from z_px."""
    from types import SimpleNamespace

    from controllers.lgpr_controller import LgprState

    params = LgprParams(mode="explore", explore_samples=10, max_step=(50.0, 50.0, 50.0))
    node = LgprNode("controller", params, None, np.zeros(3), np.zeros(3), np.full(3, 1500.0))
    s = LgprState(u=np.zeros(3), lgpr=None, rng=np.random.default_rng(2))
    steps = [(np.array([0.0, 0.0]), np.array([0.0, 0.0])),
             (np.array([3.0, 1.0]), np.array([13.0, 1.0])),  # z_px: a 10 px correction
             (np.array([5.0, 4.0]), np.array([15.0, 4.0]))]
    ctx = SimpleNamespace(time_s=0.0)
    for chain, z in steps:
        node._step(ctx, s, np.array([200.0, 200.0]) + z, np.zeros(2), chain)  # type: ignore[arg-type]
    learned = np.array(s.samples_x)[:, 3:]
    np.testing.assert_allclose(learned, [[3.0, 1.0], [2.0, 3.0]])
    np.testing.assert_allclose(s.z, [215.0, 204.0])
