"""The RBF ELM of §6.4.2: RLS equals (weighted) batch least squares, shapes, learning."""

from __future__ import annotations

import numpy as np
import pytest

from fusion.elm import RbfLayer, RlsElm, weighted_batch_ls

L, N, N0, N1 = 16, 200, 450, 300


def _data(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    x = rng.normal(size=(n, L))
    z = np.column_stack([np.sin(x[:, 0]), x[:, 1] ** 2, x[:, 2] * x[:, 3]])
    return x, z


def test_rbf_layer_shapes_and_values() -> None:
    layer = RbfLayer.random(L, N, np.random.default_rng(0))
    assert layer.centres.shape == (N, L) and layer.widths.shape == (N,)
    assert np.all(layer.widths >= 0.5 * L) and np.all(layer.widths <= 2.0 * L)
    x = np.random.default_rng(1).normal(size=(7, L))
    phi = layer(x)
    assert phi.shape == (7, N) and layer(x[0]).shape == (N,)
    np.testing.assert_allclose(layer(x[0]), phi[0])
    i = 5  # Eq. 6.20 for one node, by hand
    assert phi[2, i] == pytest.approx(
        np.exp(-np.sum((x[2] - layer.centres[i]) ** 2) / layer.widths[i]), rel=1e-12)
    assert np.all((phi > 0) & (phi <= 1))
    assert layer(layer.centres[i])[i] == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"shape \(n, 16\)"):
        layer(np.zeros((3, 4)))


@pytest.mark.parametrize("w", [1.0, 0.995])
def test_recursive_update_equals_weighted_batch_least_squares(w: float) -> None:
    """N0 pairs in batch, then N1 RLS steps == one batch LS with weights w^(age) (Eq. 6.32-6.37).

    With w = 1 the weights are all one: plain batch least squares over all pairs (Eq. 6.28).
    The initial block and its ridge term age with the rest: weight w^N1.
    """
    rng = np.random.default_rng(2)
    x, z = _data(rng, N0 + N1)
    layer = RbfLayer.random(L, N, rng)
    elm = RlsElm(layer, forgetting=w, ridge=1e-3)
    elm.initialise(x[:N0], z[:N0])
    errors = [elm.update(x[k], z[k]) for k in range(N0, N0 + N1)]
    k = np.arange(N0 + N1)
    weights = np.where(k < N0, w ** N1, w ** (N0 + N1 - 1.0 - k))
    beta = weighted_batch_ls(layer(x), z, weights, 1e-3 * w ** N1)
    assert elm.beta is not None and elm.n_updates == N1
    np.testing.assert_allclose(elm.beta, beta, rtol=0, atol=1e-9 * np.abs(beta).max())
    # the returned error is the prior one: z - phi beta before that step
    elm2 = RlsElm(layer, forgetting=w, ridge=1e-3)
    elm2.initialise(x[:N0], z[:N0])
    prior = z[N0] - elm2.predict(x[N0])
    np.testing.assert_allclose(errors[0], prior, rtol=1e-12)
    if w == 1.0:  # and not the same as ignoring the forgetting: the test can fail
        assert not np.allclose(beta, weighted_batch_ls(layer(x), z, 0.99 ** (N0 + N1 - 1.0 - k),
                                                       1e-3), atol=1e-6)


def test_initialisation_is_the_ridge_least_squares_and_p_its_inverse() -> None:
    rng = np.random.default_rng(3)
    x, z = _data(rng, N0)
    layer = RbfLayer.random(L, N, rng)
    elm = RlsElm(layer, ridge=1e-3)
    elm.initialise(x, z)
    phi = layer(x)
    assert elm.p is not None and elm.beta is not None
    np.testing.assert_allclose(elm.p @ (phi.T @ phi + 1e-3 * np.eye(N)), np.eye(N), atol=1e-8)
    np.testing.assert_allclose(elm.beta, weighted_batch_ls(phi, z, np.ones(N0), 1e-3),
                               rtol=1e-9, atol=1e-9)
    assert elm.leverage(phi[0]) > 0


def test_elm_learns_a_smooth_map_on_a_low_dimensional_manifold() -> None:
    """16 'wavelengths' driven by 3 hidden coordinates (as a robot's chambers drive its fiber).

    After N0 = 450 samples the online ELM predicts a smooth 3D map of the hidden coordinates on
    unseen inputs far better than the mean, and keeps improving with the RLS updates.
    """
    rng = np.random.default_rng(4)
    n = 1500
    q = rng.uniform(-1, 1, size=(n, 3))
    mix = rng.normal(size=(3, L))
    lam = np.tanh(q @ mix) + 1e-3 * rng.normal(size=(n, L))
    z = np.column_stack([np.sin(2 * q[:, 0]) + q[:, 1], q[:, 1] * q[:, 2], np.cos(q[:, 2])])
    mu, sd = lam[:N0].mean(axis=0), lam[:N0].std(axis=0)
    x = (lam - mu) / sd
    elm = RlsElm(RbfLayer.random(L, N, rng), forgetting=1.0, ridge=1e-3)
    elm.initialise(x[:N0], z[:N0])
    errors = np.array([elm.update(x[k], z[k]) for k in range(N0, n)])  # prior = out of sample
    rms = np.sqrt((errors ** 2).sum(axis=1))
    baseline = np.sqrt(((z[N0:] - z[:N0].mean(axis=0)) ** 2).sum(axis=1).mean())
    early, late = np.sqrt(np.mean(rms[:200] ** 2)), np.sqrt(np.mean(rms[-200:] ** 2))
    assert early < 0.2 * baseline
    assert late < early


def test_bad_parameters_are_refused() -> None:
    layer = RbfLayer.random(2, 3, np.random.default_rng(0))
    with pytest.raises(ValueError, match="forgetting"):
        RlsElm(layer, forgetting=0.0)
    with pytest.raises(ValueError, match="ridge"):
        RlsElm(layer, ridge=-1.0)
    with pytest.raises(RuntimeError, match="not initialised"):
        RlsElm(layer).predict(np.zeros(2))
