"""Localized Gaussian process regression (LGPR), thesis §4.2.3, Algorithms 1-2, Eq. 4.8-4.12.

The inverse mapping of Eq. 4.5, ``du = Phi(u, dz*)``, is learned from samples with input
``x = [u^T, dz^T]^T`` (actuator input, image motion in px) and output ``y = du`` (actuator
increment). Pieces, in the thesis's words:

* kernel (Eq. 3.28): ``k(xi, xj) = sigma_s^2 exp(-0.5 (xi - xj)^T Lambda (xi - xj))`` with an
  ARD ``Lambda = diag(1 / l_d^2)``; each output dimension s is an independent GP (§4.2.3.1)
  with its own hyperparameters (sigma_s, l, sigma_n), fitted by maximising the log marginal
  likelihood (`fit_hyperparameters`, scipy L-BFGS-B with the analytic gradient);
* prediction (Eq. 3.30): ``g(x) = k(X, x)^T beta``, ``beta = (K + sigma_n^2 I)^-1 y``;
* clustering (Algorithm 1): k-means on the actuator inputs u, each sample assigned to the centre
  of maximal Gaussian-kernel similarity ``w(u, c) = exp(-|u - c|^2 / (2 width^2))``; one local
  model per cluster, at most ``max_points`` (N_max) samples each;
* weighted prediction (Eq. 4.8): ``du = sum_j w_j y_j / sum_j w_j``, w_j = w(u, c_j);
* incremental learning (Algorithm 2): a new sample goes to the most similar model if that
  similarity exceeds the threshold (else it starts a new model); the model's Cholesky factor of
  ``K + sigma_n^2 I`` grows by one row (Eq. 4.9-4.10) and, beyond N_max, loses its oldest
  sample (Eq. 4.11); the centre becomes the mean of the model's inputs;
* the non-redundant data filter (Eq. 4.12): keep samples with ``u1 u2 u3 = 0``.

Two places where the printed equations are completed, not changed:

* Eq. 4.10 prints ``l* = sqrt(k(x, x) - |l|^2)``; the factor is of ``K + sigma_n^2 I``, so the
  new diagonal element is ``sqrt(k(x, x) + sigma_n^2 - |l|^2)`` (otherwise it is not the factor).
* Eq. 4.11 moves the oldest sample to the last row with the permutation
  ``R = I - (d1 - dN)(d1 - dN)^T`` and drops it. ``R L`` is no longer triangular, so dropping a
  row of it does not give the factor of the remaining samples. We keep the samples in insertion
  order (oldest first, as the thesis's "D_r = {x_i}, i = 2..N_r") and drop sample 1 exactly:
  with ``L = [[l11, 0], [l21, L22]]`` the remaining matrix is ``L22 L22^T + l21 l21^T``, whose
  factor is the rank-one update of L22 by l21 (O(N^2), like the insert). `delete_oldest` is
  tested against a fresh factorisation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray
from scipy.linalg import cho_solve, solve_triangular
from scipy.linalg.lapack import dpotri
from scipy.optimize import minimize

FloatArray = NDArray[np.float64]


# -- kernel and hyperparameters ----------------------------------------------------------------
@dataclass(frozen=True)
class Hyper:
    """Hyperparameters of one GP output (Eq. 3.28): signal std, ARD lengths, noise std."""

    signal_std: float
    lengths: FloatArray
    noise_std: float

    def theta(self) -> FloatArray:
        return np.log(np.concatenate([[self.signal_std], self.lengths, [self.noise_std]]))

    @staticmethod
    def from_theta(theta: FloatArray) -> Hyper:
        e = np.exp(np.asarray(theta, dtype=float))
        return Hyper(float(e[0]), e[1:-1].copy(), float(e[-1]))


def kernel(a: FloatArray, b: FloatArray, h: Hyper) -> FloatArray:
    """Squared-exponential ARD kernel of Eq. 3.28 between rows of a (n, d) and b (k, d)."""
    sa, sb = np.atleast_2d(a) / h.lengths, np.atleast_2d(b) / h.lengths
    d2 = (np.sum(sa ** 2, 1)[:, None] + np.sum(sb ** 2, 1)[None, :] - 2.0 * sa @ sb.T)
    return h.signal_std ** 2 * np.exp(-0.5 * np.maximum(d2, 0.0))


def pair_sq_diffs(x: FloatArray) -> FloatArray:
    """Squared differences of every pair of rows of x (n, d), as (n*n, d): the part of the
    kernel that does not depend on theta, computed once per fit."""
    x = np.asarray(x, dtype=float)
    return ((x[:, None, :] - x[None, :, :]) ** 2).reshape(-1, x.shape[1])


def neg_log_marginal_likelihood(theta: FloatArray, x: FloatArray, y: FloatArray,
                                sq_diffs: FloatArray | None = None) -> tuple[float, FloatArray]:
    """-log p(y | X, theta) and its gradient in theta = log(sigma_s, l_1..l_d, sigma_n).

    ``y`` (n,) or (n, m): m outputs with the one kernel (their NLLs and gradients add up).

    ``sq_diffs`` is `pair_sq_diffs(x)`, passed in by the optimiser so each evaluation costs one
    matrix-vector product for the kernel, a Cholesky factor and its inverse (LAPACK potri).
    """
    h = Hyper.from_theta(theta)
    n = len(y)
    d2 = pair_sq_diffs(x) if sq_diffs is None else sq_diffs
    inv_l2 = 1.0 / h.lengths ** 2
    kf = h.signal_std ** 2 * np.exp(-0.5 * (d2 @ inv_l2)).reshape(n, n)
    k = kf + (h.noise_std ** 2 + 1e-10) * np.eye(n)
    try:
        chol = np.linalg.cholesky(k)
    except np.linalg.LinAlgError:
        return 1e25, np.zeros_like(theta)
    alpha = cho_solve((chol, True), y)
    m = 1 if y.ndim == 1 else y.shape[1]  # outputs sharing the kernel: their NLLs add up
    data_fit = 0.5 * y @ alpha if y.ndim == 1 else 0.5 * float(np.sum(y * alpha))
    nll = data_fit + m * np.log(np.diag(chol)).sum() + 0.5 * n * m * math.log(2 * math.pi)
    k_inv, info = dpotri(chol, lower=1)
    if info != 0:
        return 1e25, np.zeros_like(theta)
    k_inv = np.tril(k_inv) + np.tril(k_inv, -1).T  # potri fills the lower triangle only
    w = np.outer(alpha, alpha) - k_inv if y.ndim == 1 else alpha @ alpha.T - m * k_inv
    wk = w * kf
    grad = np.empty_like(theta)
    grad[0] = -np.sum(wk)
    grad[1:-1] = -0.5 * (wk.reshape(-1) @ d2) * inv_l2
    grad[-1] = -np.trace(w) * h.noise_std ** 2
    return float(nll), grad


def fit_hyperparameters(x: FloatArray, y: FloatArray, min_noise_std: float = 1e-3,
                        max_iterations: int = 100,
                        sq_diffs: FloatArray | None = None,
                        spread_floor: FloatArray | None = None) -> Hyper:
    """Maximise the log marginal likelihood (L-BFGS-B, analytic gradient) from a data-scaled start.

    Lengths start at, and are bounded to [1e-2, 1e2] x, the input's spread, the noise std to at
    least ``min_noise_std`` (output units) so the factor stays well conditioned. ``sq_diffs``
    (`pair_sq_diffs(x)`) may be shared by the fits of several outputs on the same inputs.

    ``spread_floor`` (d,): the smallest spread per input, e.g. that of all the training data. A
    local cluster can hold an input that never varies (the chamber at zero of Eq. 4.12): the
    likelihood is flat in its length, and a length scaled from a zero spread (~1e-8) would make
    every later sample with that input a hair off zero uncorrelated with the whole model, which
    then predicts du = 0 there and stalls the robot. With the floor such a length stays at the
    data's scale.
    """
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    d2 = pair_sq_diffs(x) if sq_diffs is None else sq_diffs
    spread = np.maximum(np.std(x, axis=0), 1e-6)
    if spread_floor is not None:
        spread = np.maximum(spread, np.asarray(spread_floor, dtype=float))
    y_std = max(float(np.std(y)), float(np.sqrt(np.mean(y ** 2))), 1e-6)
    start = Hyper(y_std, spread.copy(), 0.1 * y_std)
    noise_lo = math.log(max(min_noise_std, 1e-6))
    bounds = ([(math.log(1e-3 * y_std), math.log(1e2 * y_std))]
              + [(math.log(1e-2 * s), math.log(1e2 * s)) for s in spread]
              + [(noise_lo, max(math.log(10 * y_std), noise_lo + 1.0))])
    theta0 = np.clip(start.theta(), [b[0] for b in bounds], [b[1] for b in bounds])
    res = minimize(neg_log_marginal_likelihood, theta0, args=(x, y, d2), jac=True,
                   method="L-BFGS-B", bounds=bounds, options={"maxiter": max_iterations})
    return Hyper.from_theta(res.x if np.all(np.isfinite(res.x)) else theta0)


# -- the incremental Cholesky factor (Eq. 4.9-4.11) ---------------------------------------------
def cholesky_insert(chol: FloatArray, k_new: FloatArray, k_self: float) -> FloatArray:
    """Eq. 4.9-4.10: factor of [[A, k], [k^T, k_self]] from the factor L of A (noise in k_self)."""
    n = chol.shape[0]
    l_row = solve_triangular(chol, k_new, lower=True) if n else np.zeros(0)
    d = k_self - float(l_row @ l_row)
    if not d > 0:
        raise np.linalg.LinAlgError(f"Cholesky insert: the new point is not positive ({d:.3g})")
    out = np.zeros((n + 1, n + 1))
    out[:n, :n] = chol
    out[n, :n] = l_row
    out[n, n] = math.sqrt(d)
    return out


def rank_one_update(chol: FloatArray, v: FloatArray) -> FloatArray:
    """Factor of ``L L^T + v v^T`` from the lower factor L (n, n), O(n^2) Givens-style sweep."""
    lo, v = chol.copy(), np.asarray(v, dtype=float).copy()
    for k in range(lo.shape[0]):
        r = math.hypot(lo[k, k], v[k])
        c, s = r / lo[k, k], v[k] / lo[k, k]
        lo[k, k] = r
        lo[k + 1:, k] = (lo[k + 1:, k] + s * v[k + 1:]) / c
        v[k + 1:] = c * v[k + 1:] - s * lo[k + 1:, k]
    return lo


def cholesky_delete_first(chol: FloatArray) -> FloatArray:
    """Eq. 4.11 (exact form): factor of A without its first (oldest) row and column."""
    return rank_one_update(chol[1:, 1:], chol[1:, 0])


# -- similarity and k-means (Algorithm 1) --------------------------------------------------------
def similarity(u: FloatArray, centres: FloatArray, width: float) -> FloatArray:
    """Gaussian-kernel similarity exp(-|u - c|^2 / (2 width^2)) of u (m,) to each centre (M, m)."""
    d2 = np.sum((np.atleast_2d(centres) - np.asarray(u)) ** 2, axis=1)
    return np.exp(-0.5 * d2 / width ** 2)


def kmeans_similarity(points: FloatArray, k: int, width: float, rng: np.random.Generator,
                      iterations: int = 100) -> tuple[FloatArray, NDArray[np.int64]]:
    """k-means where each point joins the centre of maximal Gaussian-kernel similarity.

    Seeded k-means++ style (centres drawn far from those chosen); centres are cluster means.
    Returns centres (k', m) and labels (n,); empty clusters are dropped (k' <= k).
    """
    pts = np.asarray(points, dtype=float)
    k = max(1, min(k, len(pts)))
    centres = [pts[rng.integers(len(pts))]]
    for _ in range(1, k):
        far = 1.0 - np.max([similarity(c, pts, width) for c in centres], axis=0)
        d2 = np.min([np.sum((pts - c) ** 2, 1) for c in centres], axis=0)
        w = far * d2
        centres.append(pts[rng.choice(len(pts), p=w / w.sum())] if w.sum() > 0 else pts[0])
    c = np.array(centres)
    labels = np.zeros(len(pts), dtype=np.int64)
    for _ in range(iterations):
        sim = np.stack([similarity(ci, pts, width) for ci in c], axis=1)  # (n, k)
        # argmax of similarity; ties (all underflow to 0) broken by distance
        d2 = np.stack([np.sum((pts - ci) ** 2, 1) for ci in c], axis=1)
        new = np.where(sim.max(1) > 0, sim.argmax(1), d2.argmin(1))
        if _ and np.array_equal(new, labels):
            break
        labels = new
        c = np.array([pts[labels == j].mean(0) if np.any(labels == j) else c[j]
                      for j in range(len(c))])
    used = np.unique(labels)
    remap = {int(j): i for i, j in enumerate(used)}
    return c[used], np.array([remap[int(j)] for j in labels], dtype=np.int64)


# -- Eq. 4.12 -----------------------------------------------------------------------------------
def nonredundant_mask(u: FloatArray, zero_tol: float = 0.5) -> NDArray[np.bool_]:
    """Eq. 4.12: rows of u (n, m) with at least one actuator at zero (|u_i| <= zero_tol)."""
    return np.min(np.abs(np.atleast_2d(u)), axis=1) <= zero_tol


def project_nonredundant(u: FloatArray) -> FloatArray:
    """Shift u (m,) by its smallest element so one actuator is at zero (Eq. 4.12 on commands)."""
    u = np.asarray(u, dtype=float)
    return u - np.min(u)


# -- local model and the set of them ------------------------------------------------------------
@dataclass
class LocalGP:
    """One local model Phi_j: inputs X (N, n), outputs Y (N, m), one GP per output dimension."""

    x: FloatArray
    y: FloatArray
    hypers: list[Hyper]
    n_u: int
    chols: list[FloatArray] = field(default_factory=list)
    betas: list[FloatArray] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.x, self.y = np.atleast_2d(self.x).astype(float), np.atleast_2d(self.y).astype(float)
        if not self.chols:
            self.refactor()

    @property
    def centre(self) -> FloatArray:
        """c_j = mean of the model's actuator inputs (Algorithm 2, line 11)."""
        return self.x[:, :self.n_u].mean(0)

    def __len__(self) -> int:
        return len(self.x)

    def gram(self, s: int) -> FloatArray:
        """K(X, X) + sigma_n^2 I of output s."""
        h = self.hypers[s]
        return kernel(self.x, self.x, h) + h.noise_std ** 2 * np.eye(len(self.x))

    def refactor(self) -> None:
        """Fresh factorisation (initialisation, Algorithm 1 line 3 / Algorithm 2 line 15)."""
        self.chols = [np.linalg.cholesky(self.gram(s)) for s in range(self.y.shape[1])]
        self._solve()

    def _solve(self) -> None:
        self.betas = [cho_solve((lo, True), self.y[:, s]) for s, lo in enumerate(self.chols)]

    def insert(self, x: FloatArray, y: FloatArray) -> None:
        """Append a sample: each output's factor grows by one row (Eq. 4.9-4.10)."""
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        for s, h in enumerate(self.hypers):
            k_new = kernel(self.x, x, h)[:, 0]
            self.chols[s] = cholesky_insert(self.chols[s], k_new, h.signal_std ** 2
                                            + h.noise_std ** 2)
        self.x, self.y = np.vstack([self.x, x]), np.vstack([self.y, y])
        self._solve()

    def delete_oldest(self) -> None:
        """Drop sample 1, the oldest (Eq. 4.11, exact form; see the module docstring)."""
        self.chols = [cholesky_delete_first(lo) for lo in self.chols]
        self.x, self.y = self.x[1:], self.y[1:]
        self._solve()

    def predict(self, x: FloatArray) -> FloatArray:
        """Eq. 3.30 per output: k(X, x)^T beta, shape (m,)."""
        return np.array([kernel(self.x, x, h)[:, 0] @ b for h, b in zip(self.hypers, self.betas,
                                                                        strict=True)])


@dataclass(frozen=True)
class LgprConfig:
    """LGPR settings: clusters M, similarity width (actuator units), threshold, N_max."""

    n_u: int = 3
    clusters: int = 6
    similarity_width: float = 30.0
    """Width of the similarity kernel on u (actuator units); 0 = from the data (`fit`)."""
    similarity_threshold: float = 0.1
    max_points: int = 300
    min_fit_points: int = 20
    min_noise_std: float = 0.5
    fit_points: int = 100
    """Hyperparameters are fitted on at most this many samples of a cluster (the newest)."""


class Lgpr:
    """The set of local GPs: Algorithm 1 (`fit`), Eq. 4.8 (`predict`), Algorithm 2 (`update`)."""

    def __init__(self, models: list[LocalGP], config: LgprConfig) -> None:
        self.models, self.config = models, config

    @classmethod
    def fit(cls, x: FloatArray, y: FloatArray, config: LgprConfig,
            rng: np.random.Generator) -> Lgpr:
        """Algorithm 1: k-means on u, one local GP per cluster, hyperparameters per output.

        With ``similarity_width`` 0 the width is taken from the data: the RMS distance of the
        samples to their cluster's centre, so the similarity (Eq. 4.8 weights, Algorithm 2's
        threshold) is scaled to how far apart the clusters are. A width far below that
        leaves the space between clusters with no model: Algorithm 2 then starts new models
        there from single samples, which predict ever smaller steps as they learn only their
        own small steps (the controller stalls).

        A cluster smaller than ``min_fit_points`` borrows the hyperparameters fitted on all the
        data (a marginal likelihood on a handful of points is not worth trusting). A cluster
        above N_max keeps its newest N_max samples.
        """
        x, y = np.atleast_2d(x).astype(float), np.atleast_2d(y).astype(float)
        if len(x) < 2:
            raise ValueError(f"LGPR needs at least 2 training samples, got {len(x)}")
        u = x[:, :config.n_u]
        auto = not config.similarity_width > 0
        width = float(np.sqrt(np.sum(np.var(u, axis=0)))) if auto else config.similarity_width
        centres, labels = kmeans_similarity(u, config.clusters, max(width, 1e-9), rng)
        if auto:  # a member at the clusters' RMS distance from its centre has similarity e^-1/2
            width = max(float(np.sqrt(np.mean(np.sum((u - centres[labels]) ** 2, 1)))), 1e-6)
            config = replace(config, similarity_width=width)
        overall: list[Hyper] | None = None
        floor = np.std(x, axis=0)  # a cluster's constant input keeps the data's length scale
        models = []
        for j in range(labels.max() + 1):
            xj, yj = x[labels == j][-config.max_points:], y[labels == j][-config.max_points:]
            if len(xj) >= config.min_fit_points:
                xf, yf = xj[-config.fit_points:], yj[-config.fit_points:]
                d2 = pair_sq_diffs(xf)
                hypers = [fit_hyperparameters(xf, yf[:, s], config.min_noise_std, sq_diffs=d2,
                                              spread_floor=floor) for s in range(y.shape[1])]
            else:
                if overall is None:
                    sub = rng.permutation(len(x))[:config.fit_points]
                    d2 = pair_sq_diffs(x[sub])
                    overall = [fit_hyperparameters(x[sub], y[sub, s], config.min_noise_std,
                                                   sq_diffs=d2, spread_floor=floor)
                               for s in range(y.shape[1])]
                hypers = overall
            models.append(LocalGP(xj, yj, hypers, config.n_u))
        return cls(models, config)

    def weights(self, u: FloatArray) -> FloatArray:
        """w_j: Gaussian-kernel similarity of u to each model centre."""
        return similarity(u, np.array([m.centre for m in self.models]),
                          self.config.similarity_width)

    def predict(self, x: FloatArray) -> FloatArray:
        """Eq. 4.8: similarity-weighted mean of the local predictions (m,)."""
        x = np.asarray(x, dtype=float)
        w = self.weights(x[:self.config.n_u])
        if not w.sum() > 1e-12:  # far from every model: the nearest one alone
            w = (w == w.max()).astype(float) if w.max() > 0 else np.eye(len(w))[
                int(np.argmin([np.sum((m.centre - x[:self.config.n_u]) ** 2)
                               for m in self.models]))]
        keep = w > 1e-6 * w.max()
        preds = [m.predict(x) for m, k in zip(self.models, keep, strict=True) if k]
        return np.asarray(np.average(preds, axis=0, weights=w[keep]))

    def update(self, x: FloatArray, y: FloatArray) -> int:
        """Algorithm 2: add one sample; returns the index of the model that took it.

        Below the similarity threshold a new model starts with this one sample and the
        hyperparameters of the most similar model.
        """
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        w = self.weights(x[:self.config.n_u])
        r = int(np.argmax(w))
        if w[r] > self.config.similarity_threshold:
            model = self.models[r]
            if len(model) >= self.config.max_points:
                model.delete_oldest()
            model.insert(x, y)
            return r
        self.models.append(LocalGP(x[None], y[None], list(self.models[r].hypers),
                                   self.config.n_u))
        return len(self.models) - 1
