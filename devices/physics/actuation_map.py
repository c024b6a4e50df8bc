"""Stepper position (steps) -> chamber elongation (mm) maps.

Thesis Eq. 6.41 assumes a linear law u_hat = alpha (u - u0), i.e. elongation = steps/alpha,
and notes (Sec. 6.5.1, 6.6) that real chambers are nonlinear. ``ActuationMap`` offers that
linear law plus a saturating ``"tanh"`` law with the same slope 1/alpha at zero steps, and
an optional odd quadratic term c * s * |s| (monotone for c >= 0) for either law.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import brentq

FloatArray = NDArray[np.float64]
Law = Literal["linear", "tanh"]


def _as_tuple(name: str, value: ArrayLike | None, n: int) -> tuple[float, ...] | None:
    if value is None:
        return None
    arr = np.atleast_1d(np.asarray(value, dtype=float))
    if arr.size == 1:
        arr = np.full(n, float(arr[0]))
    if arr.shape != (n,):
        raise ValueError(f"{name} must be a scalar or have shape ({n},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return tuple(float(v) for v in arr)


@dataclass(frozen=True)
class ActuationMap:
    """Per-chamber map from stepper position s (steps) to elongation dl (mm).

    linear: dl = s/alpha (Eq. 6.41); tanh: dl = dl_max tanh(s/(alpha dl_max));
    both plus c * s * |s| when ``quadratic_mm_per_step2`` is given.
    """

    steps_per_mm: tuple[float, ...] = (100.0, 100.0, 100.0)
    """alpha of Eq. 6.41 per chamber (steps/mm), > 0; small-signal slope is 1/alpha.

    Any field may be given as a scalar; scalars broadcast to the longest field's length.
    """
    law: Law = "linear"
    """``"linear"`` (Eq. 6.41) or ``"tanh"`` (saturating)."""
    max_elongation_mm: tuple[float, ...] | None = None
    """Saturation elongation dl_max per chamber (mm), > 0; required for ``"tanh"``."""
    quadratic_mm_per_step2: tuple[float, ...] | None = None
    """Coefficient c (mm/steps^2) of the odd term c*s*|s|, >= 0; None means 0."""

    def __post_init__(self) -> None:
        given = (self.steps_per_mm, self.max_elongation_mm, self.quadratic_mm_per_step2)
        n = max(np.size(v) for v in given if v is not None)  # scalars broadcast to n
        alpha = _as_tuple("steps_per_mm", self.steps_per_mm, n)
        if alpha is None or n == 0 or min(alpha) <= 0:
            raise ValueError(f"steps_per_mm must be non-empty and > 0, got {self.steps_per_mm}")
        object.__setattr__(self, "steps_per_mm", alpha)
        if self.law not in ("linear", "tanh"):
            raise ValueError(f"law must be 'linear' or 'tanh', got {self.law!r}")
        dl_max = _as_tuple("max_elongation_mm", self.max_elongation_mm, n)
        if self.law == "tanh" and dl_max is None:
            raise ValueError("max_elongation_mm is required when law='tanh'")
        if dl_max is not None and min(dl_max) <= 0:
            raise ValueError(f"max_elongation_mm must be > 0, got {list(dl_max)}")
        object.__setattr__(self, "max_elongation_mm", dl_max)
        quad = _as_tuple("quadratic_mm_per_step2", self.quadratic_mm_per_step2, n)
        if quad is not None and min(quad) < 0:
            raise ValueError(f"quadratic_mm_per_step2 must be >= 0, got {list(quad)}")
        object.__setattr__(self, "quadratic_mm_per_step2", quad)

    @property
    def n_chambers(self) -> int:
        """Number of chambers n."""
        return len(self.steps_per_mm)

    def _steps(self, steps: ArrayLike, name: str) -> FloatArray:
        arr = np.asarray(steps, dtype=float)
        if arr.shape != (self.n_chambers,):
            raise ValueError(f"{name} must have shape ({self.n_chambers},), got {arr.shape}")
        return arr

    def _params(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        alpha = np.asarray(self.steps_per_mm)
        dl_max = np.asarray(self.max_elongation_mm or np.full(self.n_chambers, np.inf))
        quad = np.asarray(self.quadratic_mm_per_step2 or np.zeros(self.n_chambers))
        return alpha, dl_max, quad

    def elongation_mm(self, steps: ArrayLike) -> FloatArray:
        """Chamber elongation (n,) mm for stepper positions (n,) steps."""
        s = self._steps(steps, "steps")
        alpha, dl_max, quad = self._params()
        linear = self.law == "linear"
        base = s / alpha if linear else dl_max * np.tanh(s / (alpha * dl_max))
        return base + quad * s * np.abs(s)

    def elongation_t(self, steps: list[float]) -> list[float]:
        """``elongation_mm`` for n plain floats (no arrays: the plants' hot path)."""
        if len(steps) != self.n_chambers:
            raise ValueError(f"steps must have {self.n_chambers} values, got {len(steps)}")
        alpha = self.steps_per_mm
        if self.law == "linear":
            out = [s / a for s, a in zip(steps, alpha, strict=True)]
        else:
            dl_max = self.max_elongation_mm
            assert dl_max is not None
            out = [m * math.tanh(s / (a * m)) for s, a, m in zip(steps, alpha, dl_max,
                                                                strict=True)]
        quad = self.quadratic_mm_per_step2
        if quad is not None:
            out = [e + c * s * abs(s) for e, c, s in zip(out, quad, steps, strict=True)]
        return out

    def elongation_derivative_mm_per_step(self, steps: ArrayLike) -> FloatArray:
        """d(elongation)/d(steps) (n,) mm/step, the diagonal of the map's Jacobian."""
        s = self._steps(steps, "steps")
        alpha, dl_max, quad = self._params()
        if self.law == "linear":
            base = 1.0 / alpha
        else:
            base = 1.0 / (alpha * np.cosh(s / (alpha * dl_max)) ** 2)
        return base + 2.0 * quad * np.abs(s)

    def steps_for_elongation(self, elongation_mm: ArrayLike) -> FloatArray:
        """Inverse map: stepper positions (n,) steps giving elongation (n,) mm.

        Closed form except tanh + quadratic (monotone Brent solve). Raises ValueError if an
        elongation is unreachable (|dl| >= dl_max for pure tanh).
        """
        dl = self._steps(elongation_mm, "elongation_mm")
        alpha, dl_max, quad = self._params()
        if self.law == "linear":
            # c s|s| + s/alpha = dl, solved in the cancellation-free form.
            root = np.sqrt(alpha**-2 + 4.0 * quad * np.abs(dl))
            return np.sign(dl) * 2.0 * np.abs(dl) / (1.0 / alpha + root)
        pure = quad == 0
        if np.any(pure & (np.abs(dl) >= dl_max)):
            raise ValueError(
                f"elongation_mm {dl.tolist()} outside (-max_elongation_mm, "
                f"max_elongation_mm) = {list(dl_max)}"
            )
        out = alpha * dl_max * np.arctanh(np.where(pure, dl / dl_max, 0.0))
        for i in np.flatnonzero(~pure):
            out[i] = self._solve_one(int(i), float(dl[i]))
        return out

    def _solve_one(self, i: int, target: float) -> float:
        """Monotone scalar solve of elongation_i(s) = target (tanh + quadratic law)."""
        alpha, dl_max, quad = self._params()

        def residual(s: float) -> float:
            value = dl_max[i] * np.tanh(s / (alpha[i] * dl_max[i])) + quad[i] * s * abs(s)
            return float(value - target)

        if target == 0.0:
            return 0.0
        bound = max(1.0, abs(target) * alpha[i])
        while residual(np.sign(target) * bound) * np.sign(target) < 0:
            bound *= 2.0
        lo, hi = sorted((0.0, float(np.sign(target) * bound)))
        return float(brentq(residual, lo, hi, xtol=1e-12, rtol=1e-14))
