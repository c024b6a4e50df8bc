"""Two-view start of the map: homography or essential matrix, chosen by score (ORB-SLAM).

On a plane (both thesis scenes are textured planes) an essential matrix is degenerate: every
plane correspondence fits a family of E. So both models are fitted with USAC and scored by
their inlier counts at the same pixel threshold; the homography wins when it explains at least
``h_ratio`` of the combined count (ORB-SLAM's R_H > 0.45 rule on counts instead of chi-square
scores). The homography is decomposed (``cv2.decomposeHomographyMat``); of the solutions
that keep the points in front of both cameras, the one whose plane normal is closest to the
first camera's optical axis is taken (the camera looks at the scene roughly head-on). The
points are the rays of the first view cut with that plane, so the first camera sits at the
origin and the plane at distance 1 along its normal: the map's unit is the first view's
distance to the scene. The essential-matrix branch recovers R, t (|t| = 1) and triangulates.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

F64 = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class TwoView:
    """A started map: second camera pose (x2 = R x1 + t), points (M, 3) in the first camera
    frame, and which correspondences (indices into the inputs) they came from."""

    rotation: F64
    translation: F64
    points: F64
    index: NDArray[np.intp]
    model: str


def _rays(uv: NDArray[np.floating], k_inv: F64) -> F64:
    return np.column_stack([uv, np.ones(len(uv))]) @ k_inv.T


def two_view(uv1: NDArray[np.floating], uv2: NDArray[np.floating], K: F64, *,  # noqa: N803
             threshold_px: float = 2.0, min_inliers: int = 60, min_baseline: float = 0.02,
             h_ratio: float = 0.45) -> TwoView | None:
    """Start from matched pixels (N, 2) of two views; None if the views do not allow it yet
    (too few inliers, too small a baseline relative to the scene distance)."""
    if len(uv1) < min_inliers:
        return None
    p1, p2 = np.asarray(uv1, np.float64), np.asarray(uv2, np.float64)
    H, h_mask = cv2.findHomography(p1, p2, cv2.USAC_ACCURATE, threshold_px)
    E, e_mask = cv2.findEssentialMat(p1, p2, K, cv2.USAC_ACCURATE, 0.999, threshold_px)
    n_h = 0 if H is None else int(h_mask.sum())
    n_e = 0 if E is None or E.shape != (3, 3) else int(e_mask.sum())
    if max(n_h, n_e) < min_inliers:
        return None
    k_inv = np.linalg.inv(K)
    if n_h >= h_ratio * (n_h + n_e):
        inl = np.flatnonzero(h_mask.ravel())
        return _from_homography(H, K, k_inv, p1, p2, inl, min_baseline)
    inl = np.flatnonzero(e_mask.ravel())
    return _from_essential(E, K, p1, p2, inl, min_baseline)


def _from_homography(H: F64, K: F64, k_inv: F64, p1: F64, p2: F64,  # noqa: N803
                     inl: NDArray[np.intp], min_baseline: float) -> TwoView | None:
    _, rotations, translations, normals = cv2.decomposeHomographyMat(H, K)
    m1 = _rays(p1[inl], k_inv)
    best: tuple[float, int] | None = None
    for i, (rot, t, n) in enumerate(zip(rotations, translations, normals, strict=True)):
        n = n.ravel()
        depth1 = m1 @ n  # n.X = 1 -> X = m / (n.m): in front iff n.m > 0
        if np.mean(depth1 > 0) < 0.95:
            continue
        x1 = m1[depth1 > 0] / depth1[depth1 > 0, None]
        z2 = x1 @ rot[2] + t.ravel()[2]
        if np.mean(z2 > 0) < 0.95:
            continue
        facing = float(n[2])  # plane normal vs the first camera's optical axis
        if best is None or facing > best[0]:
            best = (facing, i)
    if best is None:
        return None
    i = best[1]
    rot, t, n = rotations[i], translations[i].ravel(), normals[i].ravel()
    if np.linalg.norm(t) < min_baseline:
        return None
    depth1 = m1 @ n
    ok = depth1 > 1e-6
    x1 = m1[ok] / depth1[ok, None]
    return TwoView(rot, t, x1, inl[ok], "homography")


def _from_essential(E: F64, K: F64, p1: F64, p2: F64, inl: NDArray[np.intp],  # noqa: N803
                    min_baseline: float) -> TwoView | None:
    _, rot, t, mask = cv2.recoverPose(E, p1[inl], p2[inl], K)
    t = t.ravel()
    proj1 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    proj2 = K @ np.hstack([rot, t[:, None]])
    xh = cv2.triangulatePoints(proj1, proj2, p1[inl].T, p2[inl].T)
    x1 = (xh[:3] / xh[3]).T
    ok = (mask.ravel() > 0) & (x1[:, 2] > 0) & ((x1 @ rot[2] + t[2]) > 0)
    if ok.sum() < 10:
        return None
    # map unit = median depth of the first view, like the plane distance of the other branch
    depth = float(np.median(x1[ok, 2]))
    if np.linalg.norm(t) / depth < min_baseline:
        return None
    return TwoView(rot, t / depth, x1[ok] / depth, inl[ok], "essential")
