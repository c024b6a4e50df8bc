"""Local bundle adjustment over the recent keyframes with GTSAM (on keyframes only).

Camera poses ``T_wc`` (gtsam.Pose3, camera looking along +z) and the points seen by at least
two of the window's keyframes are refined together from their pixel observations with
``GenericProjectionFactorCal3_S2``, a Huber kernel (outlier matches weigh linearly, not
quadratically) and Levenberg-Marquardt. Two keyframes of the window are held by tight priors:
a monocular map has a 7-DoF gauge (pose and scale). They are the oldest one and the one
farthest from it: two nearby fixed cameras would leave the scale about them free (the points'
depths are then unconstrained), and the window's scale would drift.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from numpy.typing import NDArray

from fusion.vo.map import LocalMap

F64 = NDArray[np.float64]


@dataclass(frozen=True)
class BundleResult:
    """What one adjustment did: keyframes, points, factors, error before/after (gtsam units)."""

    keyframes: int
    points: int
    factors: int
    error_before: float
    error_after: float


def local_bundle_adjustment(local_map: LocalMap, K: F64, *, window: int = 5,  # noqa: N803
                            pixel_sigma: float = 1.0, huber_k: float = 1.345,
                            max_iterations: int = 8, max_points: int = 400,
                            free_keyframes: int = 2, plane_sigma: float = 0.003,
                            ) -> BundleResult | None:
    """Adjust the newest ``free_keyframes`` of the last ``window`` keyframes and their shared
    points in place; None if there is nothing to adjust (fewer than three keyframes or 20
    shared points). ``plane_sigma`` (map units) holds each point near the map's plane."""
    kfs = local_map.keyframes[-window:]
    if len(kfs) < 3:
        return None
    obs_kf, obs_row, obs_uv = [], [], []
    for i, kf in enumerate(kfs):
        rows, found = local_map.rows(kf.point_ids)
        obs_kf.append(np.full(len(rows), i))
        obs_row.append(rows)
        obs_uv.append(kf.uv_px[found])
    kf_idx, row, uv = np.concatenate(obs_kf), np.concatenate(obs_row), np.vstack(obs_uv)
    counts = np.bincount(row, minlength=len(local_map))
    shared = np.flatnonzero(counts >= 2)
    if len(shared) < 20:
        return None
    if len(shared) > max_points:  # the most observed points first
        shared = shared[np.argsort(-counts[shared], kind="stable")[:max_points]]
    use = np.isin(row, shared)
    kf_idx, row, uv = kf_idx[use], row[use], uv[use]

    cal = gtsam.Cal3_S2(K[0, 0], K[1, 1], K[0, 1], K[0, 2], K[1, 2])
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k),
                                           gtsam.noiseModel.Isotropic.Sigma(2, pixel_sigma))
    prior = gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    fixed = set(range(max(len(kfs) - free_keyframes, 2)))
    for i, kf in enumerate(kfs):
        pose = gtsam.Pose3(gtsam.Rot3(kf.rotation.T), kf.centre)
        values.insert(gtsam.symbol("x", i), pose)
        if i in fixed:
            graph.add(gtsam.PriorFactorPose3(gtsam.symbol("x", i), pose, prior))
    n, _ = local_map.plane()
    along = np.outer(n, n)
    plane_noise = gtsam.noiseModel.Gaussian.Covariance(
        along * plane_sigma ** 2 + (np.eye(3) - along) * 1e2)
    for r in shared:
        key = gtsam.symbol("l", int(r))
        values.insert(key, local_map.xyz[r])
        graph.add(gtsam.PriorFactorPoint3(key, local_map.xyz[r], plane_noise))
    for i, r, p in zip(kf_idx.tolist(), row.tolist(), uv, strict=True):
        graph.add(gtsam.GenericProjectionFactorCal3_S2(
            p, noise, gtsam.symbol("x", i), gtsam.symbol("l", r), cal))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(max_iterations)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, values, params)
    before = graph.error(values)
    result = optimizer.optimize()
    after = graph.error(result)
    if not np.isfinite(after) or after > before:
        return BundleResult(len(kfs), len(shared), graph.size(), before, before)
    for i, kf in enumerate(kfs):
        if i in fixed:
            continue
        pose = result.atPose3(gtsam.symbol("x", i))
        kf.rotation = pose.rotation().matrix().T
        kf.translation = -kf.rotation @ pose.translation()
    for r in shared:
        local_map.xyz[r] = result.atPoint3(gtsam.symbol("l", int(r)))
    return BundleResult(len(kfs), len(shared), graph.size(), before, after)
