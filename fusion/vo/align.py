"""Similarity transform between the SLAM frame and the robot frame (thesis Eq. 6.44).

``p_robot = s · R · p_slam + t`` fitted by Umeyama (1991) least squares on corresponding
positions: the SLAM camera centres during a short initialisation motion against a reference
pose stream (the EM tip estimate). Monocular SLAM has no metric scale, so ``s`` carries it.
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


@dataclass(frozen=True)
class Alignment:
    """A fitted Sim(3) and its residual RMS (target units, per point, 3-D) over ``n`` pairs."""

    transform: Sim3
    residual_rms: float
    n: int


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
    """Umeyama Sim(3) with its residual RMS."""
    sim = umeyama(source, target)
    res = sim.apply(source) - np.asarray(target, float)
    return Alignment(sim, float(np.sqrt(np.mean(np.sum(res * res, axis=1)))), len(res))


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
