"""Extreme learning machine with an RBF hidden layer and recursive least squares (§6.4.2).

The maths of Eq. 6.19-6.37, free of any graph or device code:

* hidden layer (Eq. 6.20): ``phi_i(x) = exp(-||x - a_i||^2 / b_i)`` with N centres ``a_i`` and
  widths ``b_i`` assigned at random, "without having to consider the input data" (the thesis).
  The input ``x`` is the normalised wavelength vector, so the random centres are drawn in the
  normalised space: ``a_i ~ N(0, centre_spread^2 I)`` and ``b_i = l * width_scale * U(0.5, 2)``
  for ``l`` inputs (a squared distance between two normalised vectors grows with ``l``).
* initialisation (Eq. 6.25/6.27): the batch least-squares output weights over the first N0
  pairs, ``beta = K^-1 Phi^T Z`` with ``K = Phi^T Phi + ridge I``. A small ridge (Tikhonov
  term) stands in for the Moore-Penrose inverse of Eq. 6.25: Phi of 450 samples on a
  low-dimensional manifold is rank-deficient in floating point, and the ridge is the
  regularised limit of the pseudo-inverse.
* update (Eq. 6.30-6.37): recursive least squares with forgetting weight ``w``. Eq. 6.35-6.37
  print the weight on the wrong factor and name the inverse ``M``; what they mean (and what
  ref. [199] derives) is the exponentially weighted RLS ``K_k = w K_{k-1} + phi phi^T`` and its
  Sherman-Morrison inverse ``P_k = (P_{k-1} - n n^T / (w + phi^T n)) / w`` with
  ``n = P_{k-1} phi`` (the thesis's ``N^(k)``), then
  ``beta_k = beta_{k-1} + P_k phi (z_k - phi^T beta_{k-1})`` (Eq. 6.30). With ``w = 1`` this is
  exactly Eq. 6.30-6.31, and ``beta_k`` equals the batch solution over all pairs so far;
  with ``w < 1`` it equals the batch solution with weights ``w^(k-j)`` on pair ``j`` (and on
  the initial block and the ridge), which ``weighted_batch_ls`` computes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RbfLayer:
    """N radial basis functions on l inputs: centres ``(N, l)`` and widths ``(N,)``."""

    centres: FloatArray
    widths: FloatArray

    @staticmethod
    def random(n_inputs: int, n_hidden: int, rng: np.random.Generator,
               centre_spread: float = 1.0, width_scale: float = 1.0) -> RbfLayer:
        """Random centres ``N(0, spread^2)`` and widths ``l * scale * U(0.5, 2)`` (normalised x)."""
        if n_inputs < 1 or n_hidden < 1:
            raise ValueError(f"need n_inputs >= 1 and n_hidden >= 1, got {n_inputs}, {n_hidden}")
        if not (centre_spread > 0 and width_scale > 0):
            raise ValueError("centre_spread and width_scale must be > 0")
        centres = rng.normal(0.0, centre_spread, size=(n_hidden, n_inputs))
        widths = n_inputs * width_scale * rng.uniform(0.5, 2.0, size=n_hidden)
        return RbfLayer(centres, widths)

    @property
    def n_hidden(self) -> int:
        return int(self.centres.shape[0])

    @property
    def n_inputs(self) -> int:
        return int(self.centres.shape[1])

    def __call__(self, x: FloatArray) -> FloatArray:
        """Hidden outputs Phi (Eq. 6.20, 6.22): (n, N) for x (n, l), (N,) for x (l,)."""
        x = np.asarray(x, dtype=float)
        single = x.ndim == 1
        xs = x[None, :] if single else x
        if xs.ndim != 2 or xs.shape[1] != self.n_inputs:
            raise ValueError(f"expected inputs of shape (n, {self.n_inputs}), got {x.shape}")
        if single:
            d2 = ((xs[:, None, :] - self.centres[None, :, :]) ** 2).sum(axis=2)
        else:  # |x|² + |a|² - 2 x·a: no (n, N, l) temporary for a batch
            d2 = ((xs * xs).sum(axis=1)[:, None] + (self.centres ** 2).sum(axis=1)[None, :]
                  - 2.0 * xs @ self.centres.T)
            np.maximum(d2, 0.0, out=d2)
        phi = np.exp(-d2 / self.widths)
        return phi[0] if single else phi


def weighted_batch_ls(phi: FloatArray, z: FloatArray, weights: FloatArray,
                      ridge: float) -> FloatArray:
    """Output weights minimising ``sum_j w_j ||z_j - phi_j beta||^2 + ridge ||beta||^2``.

    The reference the recursive update must reproduce: ``beta = (Phi^T W Phi + ridge I)^-1
    Phi^T W Z``. ``phi`` (n, N), ``z`` (n, m), ``weights`` (n,).
    """
    wphi = phi * weights[:, None]
    k = phi.T @ wphi + ridge * np.eye(phi.shape[1])
    return np.linalg.solve(k, wphi.T @ z)


class RlsElm:
    """An RBF ELM whose output weights are fitted in batch, then updated by RLS (Eq. 6.25-6.37).

    State: ``beta`` (N, m) output weights, ``p`` (N, N) the inverse of the weighted information
    ``K``. ``forgetting`` is the thesis's weight ``w`` in (0, 1].
    """

    def __init__(self, layer: RbfLayer, forgetting: float = 1.0, ridge: float = 1e-6) -> None:
        if not (0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting weight w must be in (0, 1], got {forgetting}")
        if not (math.isfinite(ridge) and ridge > 0):
            raise ValueError(f"ridge must be finite and > 0, got {ridge}")
        self.layer, self.w, self.ridge = layer, forgetting, ridge
        self.beta: FloatArray | None = None
        self.p: FloatArray | None = None
        self.n_updates = 0
        self._outer: FloatArray | None = None  # (N, N) scratch for the rank-1 update

    @property
    def initialised(self) -> bool:
        return self.beta is not None

    def initialise(self, x: FloatArray, z: FloatArray) -> None:
        """Batch least squares on the first N0 pairs (Eq. 6.25, 6.27): x (N0, l), z (N0, m)."""
        phi = self.layer(x)
        z = np.asarray(z, dtype=float)
        if z.ndim != 2 or z.shape[0] != phi.shape[0]:
            raise ValueError(f"targets must be (N0, m) with N0 = {phi.shape[0]}, got {z.shape}")
        k = phi.T @ phi + self.ridge * np.eye(self.layer.n_hidden)
        self.p = np.linalg.inv(k)
        self.p = 0.5 * (self.p + self.p.T)
        self.beta = self.p @ (phi.T @ z)
        self.n_updates = 0

    def predict_phi(self, phi: FloatArray) -> FloatArray:
        """Outputs ``phi beta`` (Eq. 6.26) for precomputed hidden outputs."""
        if self.beta is None:
            raise RuntimeError("ELM not initialised")
        return phi @ self.beta

    def predict(self, x: FloatArray) -> FloatArray:
        """Outputs for inputs x: ``(m,)`` for ``(l,)``, ``(n, m)`` for ``(n, l)``."""
        return self.predict_phi(self.layer(x))

    def leverage(self, phi: FloatArray) -> float:
        """``phi^T P phi``: the parameter uncertainty at this input, in units of the noise."""
        if self.p is None:
            raise RuntimeError("ELM not initialised")
        return float(phi @ self.p @ phi)

    def update_phi(self, phi: FloatArray, z: FloatArray) -> FloatArray:
        """One RLS step (Eq. 6.30, 6.37) on hidden outputs ``phi`` (N,) and target ``z`` (m,).

        Returns the prediction error before the update (``z - phi^T beta_{k-1}``).
        """
        if self.beta is None or self.p is None:
            raise RuntimeError("ELM not initialised")
        n = self.p @ phi                                   # N^(k) = P_{k-1} phi
        denom = self.w + float(phi @ n)
        gain = n / denom                                    # P_k phi (the RLS gain)
        if self._outer is None or self._outer.shape != self.p.shape:
            self._outer = np.empty_like(self.p)
        # np.outer(n, gain) (the same products) into the scratch: no (N, N) allocation a step
        np.multiply(n[:, None], gain[None, :], out=self._outer)
        self.p -= self._outer                               # Eq. 6.37 (Sherman-Morrison)
        if self.w != 1.0:
            self.p /= self.w
        err = np.asarray(z, dtype=float) - phi @ self.beta
        self.beta = self.beta + np.outer(gain, err)         # Eq. 6.30 with P_k phi = gain
        self.n_updates += 1
        return err

    def update(self, x: FloatArray, z: FloatArray) -> FloatArray:
        """One RLS step on input x (l,) and target z (m,); returns the prior error."""
        return self.update_phi(self.layer(x), z)
