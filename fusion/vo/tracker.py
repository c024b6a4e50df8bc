"""The per-frame VO/SLAM state machine: initialising -> tracking <-> lost.

* initialising: a reference frame is held; each new frame is matched to it until the two views
  start the map (`initializer.two_view`, enough baseline and inliers). The first view is the
  SLAM frame's origin.
* tracking: the local map points that project into the predicted view (constant velocity) are
  matched to the frame's ORB features (ratio test, and a pixel gate around the prediction, as
  the stud grid repeats), then ``cv2.solvePnPRansac`` + ``solvePnPRefineLM``. A frame with too
  few features, inliers, or a reprojection RMS above ``max_rms_px`` loses track: no pose. A
  solution that jumps from the prediction (``max_jump`` map units, ``max_jump_deg``) gives
  no pose either; more than ``max_skips`` such frames in a row lose track.
  A keyframe is made when the inlier count falls below ``kf_inlier_fraction`` of the last
  keyframe's; its unmatched features become new points on the map's dominant plane (the scene
  is a plane; the local bundle adjustment then refines them, held near that plane).
* lost: every frame is matched against all map descriptors and solved by PnP without a prior
  (SQPnP in RANSAC); enough inliers relocalise it.

The pose covariance of a tracked frame is the Gauss-Newton one of PnP: ``σ² (JᵀJ)⁻¹`` with J
the Jacobian of the inlier projections w.r.t. (rvec, tvec) and σ² their residual variance,
propagated to the camera centre ``C = -Rᵀ t`` (SLAM units).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from fusion.vo.bundle import local_bundle_adjustment
from fusion.vo.features import Features, OrbExtractor, match
from fusion.vo.initializer import two_view
from fusion.vo.map import LocalMap

F64 = NDArray[np.float64]

INITIALISING, TRACKING, LOST = "initialising", "tracking", "lost"
STATE_CODES = {INITIALISING: 0, TRACKING: 1, LOST: 2}


@dataclass(frozen=True)
class TrackerConfig:
    """Tuning of the tracker (pixels, counts)."""

    n_features: int = 800
    n_levels: int = 2
    fast_threshold: int = 20
    rich_fast_threshold: int = 0
    orb_score: str = "harris"
    min_features: int = 80
    min_inliers: int = 30
    reloc_min_inliers: int = 40
    pnp_threshold_px: float = 3.0
    max_rms_px: float = 2.0
    ratio: float = 0.8
    gate_px: float = 60.0
    max_jump: float = 0.04
    max_jump_deg: float = 3.0
    max_skips: int = 3
    max_keyframes: int = 10
    ba_window: int = 5
    kf_inlier_fraction: float = 0.8
    kf_min_gap: int = 3
    init_max_frames: int = 90
    init_min_baseline: float = 0.05
    new_points_per_kf: int = 300


@dataclass(frozen=True, eq=False)
class FrameResult:
    """One frame's outcome. Pose (world -> camera) and centre only when tracking; units are
    the SLAM map's (first view's scene distance = 1)."""

    state: str
    n_features: int
    inliers: int = 0
    reprojection_rms_px: float = float("nan")
    rotation_cw: F64 | None = None
    translation_cw: F64 | None = None
    centre: F64 | None = None
    centre_cov: F64 | None = None
    keyframe: bool = False
    relocalised: bool = False
    inliers_uv_px: F64 | None = None
    """Image positions (n, 2) px of the pose's inlier features (for display)."""


class Tracker:
    """Monocular VO on a bounded local map; feed it frames in order with `process`."""

    def __init__(self, K: F64, width_px: int, height_px: int,  # noqa: N803
                 config: TrackerConfig | None = None) -> None:
        self.K = np.asarray(K, float)
        self.k_inv = np.linalg.inv(self.K)
        self.size = (width_px, height_px)
        self.cfg = config or TrackerConfig()
        self.orb = OrbExtractor(self.cfg.n_features, self.cfg.n_levels, self.cfg.fast_threshold,
                                self.cfg.rich_fast_threshold, score=self.cfg.orb_score)
        self.map = LocalMap(self.cfg.max_keyframes)
        self.state = INITIALISING
        self._ref: Features | None = None
        self._ref_age = 0
        self._pose: tuple[F64, F64] | None = None  # last (rvec, tvec)
        self._prev: tuple[F64, F64] | None = None
        self._since_kf = 0
        self._kf_inliers = 0
        self._skips = 0
        self.relocalisations = 0

    # -- public ------------------------------------------------------------------------------
    def process(self, image: NDArray[np.uint8]) -> FrameResult:
        """Run one frame (H, W[, 3]) uint8 through the state machine."""
        return self.process_features(self.extract(image))

    def extract(self, image: NDArray[np.uint8]) -> Features:
        """The ORB features of a frame (H, W[, 3]) uint8, as `process_features` takes them."""
        return self.orb(image)

    def process_features(self, feats: Features) -> FrameResult:
        """Run one frame's ORB features through the state machine (several trackers of the
        same configuration can share one extraction: the node's kept maps)."""
        if self.state == INITIALISING:
            return self._initialise(feats)
        if len(feats) < self.cfg.min_features:
            return self._lose(feats)
        if self.state == TRACKING:
            return self._track(feats)
        return self._relocalise(feats)

    def mark_lost(self) -> None:
        """Forget the motion prior: the next frame relocalises against the whole map (a map
        put aside has no valid constant-velocity prediction when it is tried again)."""
        if self.state == TRACKING:
            self.state = LOST

    @property
    def keyframes(self) -> int:
        return len(self.map.keyframes)

    # -- states ------------------------------------------------------------------------------
    def _initialise(self, feats: Features) -> FrameResult:
        cfg = self.cfg
        if len(feats) < cfg.min_features:
            self._ref = None
            return FrameResult(INITIALISING, len(feats))
        if self._ref is None or self._ref_age > cfg.init_max_frames:
            self._ref, self._ref_age = feats, 0
            return FrameResult(INITIALISING, len(feats))
        self._ref_age += 1
        qi, ti = match(self._ref.descriptors, feats.descriptors, cfg.ratio)
        if len(qi) < cfg.min_inliers:
            self._ref, self._ref_age = feats, 0
            return FrameResult(INITIALISING, len(feats))
        tv = two_view(self._ref.uv_px[qi], feats.uv_px[ti], self.K,
                      threshold_px=cfg.pnp_threshold_px / 1.5, min_inliers=2 * cfg.min_inliers,
                      min_baseline=cfg.init_min_baseline)
        if tv is None:
            return FrameResult(INITIALISING, len(feats))
        qi, ti = qi[tv.index], ti[tv.index]
        ids = self.map.add_points(tv.points, feats.descriptors[ti])
        self.map.add_keyframe(np.eye(3), np.zeros(3), ids, self._ref.uv_px[qi])
        self.map.add_keyframe(tv.rotation, tv.translation, ids, feats.uv_px[ti])
        rvec = cv2.Rodrigues(tv.rotation)[0].ravel()
        self._pose = self._prev = (rvec, tv.translation.copy())
        self._ref = None
        self.state = TRACKING
        self._since_kf, self._kf_inliers = 0, len(ids)
        return self._result(tv.points, feats.uv_px[ti], rvec, tv.translation, len(feats),
                            keyframe=True)

    def _lose(self, feats: Features) -> FrameResult:
        self.state = LOST
        return FrameResult(LOST, len(feats))

    def _track(self, feats: Features) -> FrameResult:
        cfg = self.cfg
        assert self._pose is not None and self._prev is not None
        rvec, tvec = self._predict()
        rot = cv2.Rodrigues(rvec)[0]
        cam = self.map.xyz @ rot.T + tvec
        with np.errstate(divide="ignore", invalid="ignore"):
            proj = cam[:, :2] / cam[:, 2:3] @ self.K[:2, :2].T + self.K[:2, 2]
        w, h = self.size
        m = 20.0
        visible = np.flatnonzero((cam[:, 2] > 1e-6) & (proj[:, 0] > -m) & (proj[:, 0] < w + m)
                                 & (proj[:, 1] > -m) & (proj[:, 1] < h + m))
        qi, ti = match(feats.descriptors, self.map.descriptors[visible], cfg.ratio)
        rows = visible[ti]
        near = np.linalg.norm(feats.uv_px[qi] - proj[rows], axis=1) < cfg.gate_px
        qi, rows = qi[near], rows[near]
        predicted = (rvec, tvec)
        solved = self._solve(self.map.xyz[rows], feats.uv_px[qi], predicted, cfg.min_inliers)
        if solved is None:
            return self._lose(feats)
        rvec, tvec, inl = solved
        if self._jumped((rvec, tvec), predicted):  # no pose for this frame, keep the track
            self._skips += 1
            return self._lose(feats) if self._skips > cfg.max_skips else FrameResult(
                LOST, len(feats))
        self._skips = 0
        self._prev, self._pose = self._pose, (rvec, tvec)
        self._since_kf += 1
        keyframe = (self._since_kf >= cfg.kf_min_gap
                    and len(inl) < cfg.kf_inlier_fraction * self._kf_inliers)
        obj = self.map.xyz[rows[inl]]  # before a keyframe may prune the map's rows
        if keyframe:
            self._insert_keyframe(feats, qi[inl], rows[inl], rvec, tvec, proj[visible])
            rvec, tvec = self._pose
        return self._result(obj, feats.uv_px[qi[inl]], rvec, tvec, len(feats),
                            keyframe=keyframe)

    def _relocalise(self, feats: Features) -> FrameResult:
        cfg = self.cfg
        qi, rows = match(feats.descriptors, self.map.descriptors, 0.75)
        solved = self._solve(self.map.xyz[rows], feats.uv_px[qi], None, cfg.reloc_min_inliers)
        if solved is None:
            return FrameResult(LOST, len(feats))
        rvec, tvec, inl = solved
        self._pose = self._prev = (rvec, tvec)
        self.state = TRACKING
        self._skips = 0
        self.relocalisations += 1
        self._since_kf, self._kf_inliers = 0, len(inl)
        return self._result(self.map.xyz[rows[inl]], feats.uv_px[qi[inl]], rvec, tvec,
                            len(feats), relocalised=True)

    # -- pieces ------------------------------------------------------------------------------
    def _jumped(self, pose: tuple[F64, F64], predicted: tuple[F64, F64]) -> bool:
        """A solution far from the constant-velocity prediction (the stud grid can lure PnP
        onto a copy of the view shifted by whole studs): not a pose to report."""
        r_new, r_pred = cv2.Rodrigues(pose[0])[0], cv2.Rodrigues(predicted[0])[0]
        c_new, c_pred = -r_new.T @ pose[1], -r_pred.T @ predicted[1]
        angle = np.degrees(np.linalg.norm(cv2.Rodrigues(r_new @ r_pred.T)[0]))
        return bool(np.linalg.norm(c_new - c_pred) > self.cfg.max_jump
                    or angle > self.cfg.max_jump_deg)

    def _predict(self) -> tuple[F64, F64]:
        """Constant-velocity prediction of (rvec, tvec) from the last two poses."""
        assert self._pose is not None and self._prev is not None
        r_l, r_p = cv2.Rodrigues(self._pose[0])[0], cv2.Rodrigues(self._prev[0])[0]
        r_v = r_l @ r_p.T
        t_v = self._pose[1] - r_v @ self._prev[1]
        return cv2.Rodrigues(r_v @ r_l)[0].ravel(), r_v @ self._pose[1] + t_v

    def _solve(self, obj: F64, uv: NDArray[np.float32], guess: tuple[F64, F64] | None,
               min_inliers: int) -> tuple[F64, F64, NDArray[np.intp]] | None:
        """PnP RANSAC + LM refinement; None unless enough inliers at a small RMS."""
        cfg = self.cfg
        if len(obj) < min_inliers:
            return None
        obj = np.ascontiguousarray(obj, np.float64)
        img = np.ascontiguousarray(uv, np.float64)
        if guess is None:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, self.K, None, iterationsCount=200,
                reprojectionError=cfg.pnp_threshold_px, confidence=0.999,
                flags=cv2.SOLVEPNP_SQPNP)
        else:
            ok, rvec, tvec, inl = cv2.solvePnPRansac(
                obj, img, self.K, None, guess[0].reshape(3, 1).copy(),
                guess[1].reshape(3, 1).copy(), useExtrinsicGuess=True, iterationsCount=60,
                reprojectionError=cfg.pnp_threshold_px, confidence=0.99,
                flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or inl is None or len(inl) < min_inliers:
            return None
        inl = inl.ravel()
        rvec, tvec = cv2.solvePnPRefineLM(obj[inl], img[inl], self.K, None, rvec, tvec)
        proj = cv2.projectPoints(obj, rvec, tvec, self.K, None)[0].reshape(-1, 2)
        err = np.linalg.norm(proj - img, axis=1)
        inl = np.flatnonzero(err < cfg.pnp_threshold_px)
        if len(inl) < min_inliers or np.sqrt(np.mean(err[inl] ** 2)) > cfg.max_rms_px:
            return None
        return rvec.ravel(), tvec.ravel(), inl

    def _insert_keyframe(self, feats: Features, qi: NDArray[np.intp], rows: NDArray[np.intp],
                         rvec: F64, tvec: F64, projected: F64) -> None:
        """New keyframe with the matched points, plus new points from unmatched features."""
        cfg = self.cfg
        rot = cv2.Rodrigues(rvec)[0]
        free = np.ones(len(feats), bool)
        free[qi] = False
        if len(projected):  # not where a map point already projects (no duplicate descriptors)
            d, _ = cKDTree(projected).query(feats.uv_px, distance_upper_bound=6.0)
            free &= ~np.isfinite(d)
        new = np.flatnonzero(free)[: cfg.new_points_per_kf]
        n, c = self.map.plane()
        centre = -rot.T @ tvec
        rays = np.column_stack([feats.uv_px[new], np.ones(len(new))]) @ self.k_inv.T @ rot
        denom = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            s = (c - n @ centre) / denom
        ok = np.isfinite(s) & (s > 0)
        new = new[ok]
        new_ids = self.map.add_points(centre + s[ok, None] * rays[ok], feats.descriptors[new])
        ids = np.concatenate([self.map.ids[rows], new_ids])
        uv = np.vstack([feats.uv_px[qi], feats.uv_px[new]])
        kf = self.map.add_keyframe(rot, tvec, ids, uv)
        local_bundle_adjustment(self.map, self.K, window=cfg.ba_window)
        new_r = cv2.Rodrigues(kf.rotation)[0].ravel()
        self._pose = (new_r, kf.translation.copy())
        self._since_kf, self._kf_inliers = 0, len(qi)

    def _result(self, obj: F64, uv: NDArray[np.float32], rvec: F64, tvec: F64, n_features: int,
                keyframe: bool = False, relocalised: bool = False) -> FrameResult:
        """A tracked frame: pose, inlier RMS and the PnP covariance of the camera centre."""
        obj = np.ascontiguousarray(obj, np.float64)
        proj, jac = cv2.projectPoints(obj, rvec, tvec, self.K, None)
        res = proj.reshape(-1, 2) - uv
        n = len(obj)
        sigma2 = float(np.sum(res * res) / max(2 * n - 6, 1))
        j = jac[:, :6]
        try:
            cov6 = sigma2 * np.linalg.inv(j.T @ j)
        except np.linalg.LinAlgError:
            cov6 = np.full((6, 6), np.inf)
        rot = cv2.Rodrigues(rvec)[0]
        centre = -rot.T @ tvec
        g = np.zeros((3, 6))
        eps = 1e-6
        for k in range(3):
            dr = rvec.copy()
            dr[k] += eps
            g[:, k] = (-cv2.Rodrigues(dr)[0].T @ tvec - centre) / eps
        g[:, 3:] = -rot.T
        rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
        return FrameResult(TRACKING, n_features, n, rms, rot, np.asarray(tvec, float), centre,
                           g @ cov6 @ g.T, keyframe, relocalised,
                           np.asarray(uv, dtype=np.float64).reshape(-1, 2))
