"""Similarity transform between the SLAM frame and the robot frame (thesis Eq. 6.44).

``p_robot = s · R · p_slam + t`` fitted by Umeyama (1991) least squares on corresponding
positions: the SLAM camera centres during a short initialisation motion against a reference
pose stream (the EM tip estimate). Monocular SLAM has no metric scale, so ``s`` carries it.

The fit is uncertain, and its error grows away from where it was fitted: a rotation or scale
error ``δ`` moves a point ``d`` from the fitted points' centroid by ``|δ| d``. `fit_alignment`
keeps the linearised covariance of the seven parameters (translation at the centroid,
rotation, log scale) from the residuals, with the residuals' time correlation counted: a map
error steady over many frames is fewer independent samples (``n_eff`` from their lag-1
autocorrelation, as an AR(1) process). `Alignment.position_cov` maps it to a point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class Sim3:
    """``x -> scale · rotation · x + translation`` (translation in the target frame's units)."""

    scale: float
    rotation: F64
    translation: F64

    def apply(self, points: ArrayLike) -> F64:
        """Map points (N, 3) or (3,) from the source frame to the target frame."""
        p = np.asarray(points, float)
        return self.scale * p @ self.rotation.T + self.translation


def _jacobian(offsets: F64) -> F64:
    """(N, 3, 7): d(point) / d(translation, rotation vector, log scale) at ``offsets`` from
    the centroid (target frame): ``[I, -[d]x, d]``."""
    n = len(offsets)
    j = np.zeros((n, 3, 7))
    j[:, :, :3] = np.eye(3)
    x, y, z = offsets[:, 0], offsets[:, 1], offsets[:, 2]
    j[:, 0, 4], j[:, 0, 5] = z, -y
    j[:, 1, 3], j[:, 1, 5] = -z, x
    j[:, 2, 3], j[:, 2, 4] = y, -x
    j[:, :, 6] = offsets
    return j


@dataclass(frozen=True)
class Alignment:
    """A fitted Sim(3), its residual RMS (target units, per point, 3-D) over ``n`` pairs, and
    the covariance of its parameters about the fitted points' ``centroid``."""

    transform: Sim3
    residual_rms: float
    n: int
    centroid: F64 | None = None
    param_cov: F64 | None = None
    """(7, 7): translation (target units), rotation vector (rad), log scale."""
    n_eff: float = 0.0
    """Independent samples the correlated residuals are worth."""

    def position_cov(self, position: ArrayLike) -> F64:
        """(3, 3) covariance (target units²) a mapped point gets from the fit's rotation and
        scale errors: zero at the centroid, growing with the distance from it. The translation
        part is left out: with a time-correlated residual it is the map's own error over the
        fitted stretch, which the caller counts already (`smooth_variance`). About the
        centroid the two blocks are uncorrelated (the offsets sum to zero)."""
        if self.param_cov is None or self.centroid is None:
            return np.zeros((3, 3))
        j = _jacobian((np.asarray(position, float) - self.centroid).reshape(1, 3))[0, :, 3:]
        return j @ self.param_cov[3:, 3:] @ j.T


def umeyama(source: ArrayLike, target: ArrayLike, with_scale: bool = True) -> Sim3:
    """Least-squares similarity (or rigid, ``with_scale=False``) transform source -> target.

    Both (N, 3), N >= 3 and not collinear; ValueError otherwise.
    """
    x = np.asarray(source, float)
    y = np.asarray(target, float)
    if x.shape != y.shape or x.ndim != 2 or x.shape[1] != 3 or len(x) < 3:
        raise ValueError(f"umeyama: need two (N, 3) arrays with N >= 3, got {x.shape}, {y.shape}")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var_x = float(np.mean(np.sum(xc * xc, axis=1)))
    cov = yc.T @ xc / len(x)
    u, d, vt = np.linalg.svd(cov)
    if d[1] <= 1e-12 * max(d[0], 1e-300):
        raise ValueError("umeyama: the points are collinear (or all equal); rotation undefined")
    sign = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2] = -1.0
    rot = u @ np.diag(sign) @ vt
    scale = float(np.sum(d * sign) / var_x) if with_scale else 1.0
    return Sim3(scale, rot, my - scale * rot @ mx)


def fit_alignment(source: ArrayLike, target: ArrayLike) -> Alignment:
    """Umeyama Sim(3) with its residual RMS and parameter covariance (pairs in time order)."""
    sim = umeyama(source, target)
    mapped = sim.apply(source)
    res = mapped - np.asarray(target, float)
    n = len(res)
    centroid = mapped.mean(axis=0)
    sigma2 = float(np.mean(res * res))
    rho = float(np.sum(res[1:] * res[:-1]) / max(float(np.sum(res * res)), 1e-300))
    rho = min(max(rho, 0.0), 0.999)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), 1.0)
    j = _jacobian(mapped - centroid)
    info = np.einsum("nki,nkj->ij", j, j)
    try:
        param_cov = sigma2 * (n / n_eff) * np.linalg.inv(info)
    except np.linalg.LinAlgError:
        param_cov = None
    return Alignment(sim, float(np.sqrt(np.mean(np.sum(res * res, axis=1)))), n, centroid,
                     param_cov, n_eff)


def smooth_variance(residuals: ArrayLike) -> float:
    """Per-axis variance of the smooth part of time-ordered residuals (N, 3).

    An alignment residual is the map's error (smooth in time) plus white noise (the
    reference's and the per-frame PnP's). Differences of consecutive residuals keep only the
    white part, with twice its variance; what is left of the total is the smooth part's.
    """
    r = np.asarray(residuals, float)
    if len(r) < 2:
        return 0.0
    white = float(np.mean(np.diff(r, axis=0) ** 2)) / 2.0
    return max(float(np.mean(r ** 2)) - white, 0.0)
