"""mono_slam maths: Umeyama Sim(3), VO on rendered frames of the lego plane against the known
camera trajectory, loss of track on black frames and relocalisation."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from devices.physics.camera_scene import CameraScene, Conditions
from fusion.vo.align import fit_alignment, smooth_variance, umeyama
from fusion.vo.bench import K_NOMINAL, circle_pose
from fusion.vo.features import MAX_HAMMING, match
from fusion.vo.tracker import LOST, TRACKING, Tracker

ROBOT_LENGTH_MM = 90.0  # CameraScene's default: the plane 150 mm beyond the straight tip


def test_umeyama_recovers_a_known_similarity_exactly() -> None:
    rng = np.random.default_rng(3)
    src = rng.normal(size=(40, 3)) * [5.0, 3.0, 1.0]
    rot = Rotation.from_rotvec([0.3, -1.1, 2.0]).as_matrix()
    t = np.array([12.0, -4.0, 95.0])
    sim = umeyama(src, 147.5 * src @ rot.T + t)
    assert sim.scale == pytest.approx(147.5, rel=1e-12)
    np.testing.assert_allclose(sim.rotation, rot, atol=1e-12)
    np.testing.assert_allclose(sim.translation, t, atol=1e-9)
    assert fit_alignment(src, sim.apply(src)).residual_rms < 1e-9
    rigid = umeyama(src, src @ rot.T + t, with_scale=False)
    assert rigid.scale == 1.0
    np.testing.assert_allclose(rigid.rotation, rot, atol=1e-12)


def test_umeyama_refuses_collinear_points() -> None:
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="collinear"):
        umeyama(line, line)


def test_smooth_variance_separates_a_slow_error_from_white_noise() -> None:
    rng = np.random.default_rng(0)
    t = np.linspace(0, 10, 2000)[:, None]
    slow = 0.4 * np.sin(2 * np.pi * t / 10 + np.arange(3))
    white = rng.normal(0.0, 0.7, (len(t), 3))
    assert smooth_variance(white) < 0.02  # white only: next to nothing is smooth
    assert smooth_variance(slow + white) == pytest.approx(np.mean(slow ** 2), rel=0.15)


def _match_by_knn(query: np.ndarray, train: np.ndarray, ratio: float) -> set[tuple[int, int]]:
    """The matching rule written plainly on BFMatcher.knnMatch: ratio test, distance cap,
    one query per train descriptor (its best)."""
    best: dict[int, tuple[float, int]] = {}
    for p in cv2.BFMatcher(cv2.NORM_HAMMING).knnMatch(query, train, k=2):
        m, second = p
        if not (m.distance < ratio * second.distance and m.distance < MAX_HAMMING):
            continue
        if m.trainIdx not in best or m.distance < best[m.trainIdx][0]:
            best[m.trainIdx] = (m.distance, m.queryIdx)
    return {(q, t) for t, (_, q) in best.items()}


def test_match_equals_the_knn_ratio_test_with_one_query_per_train() -> None:
    rng = np.random.default_rng(4)
    train = rng.integers(0, 256, (300, 32), dtype=np.uint8)
    # near copies of train rows (a few flipped bits), ambiguous pairs of copies, and noise
    flips = np.packbits(rng.random((200, 256)) < 0.04, axis=1)
    query = np.vstack([train[:200] ^ flips, train[:50] ^ flips[50:100],
                       rng.integers(0, 256, (100, 32), dtype=np.uint8)])
    train[250:280] = train[:30] ^ np.packbits(rng.random((30, 256)) < 0.02, axis=1)
    for ratio in (0.6, 0.8):
        qi, ti = match(query, train, ratio)
        assert set(zip(qi.tolist(), ti.tolist(), strict=True)) == _match_by_knn(
            query, train, ratio)
        assert len(np.unique(ti)) == len(ti)
    assert len(match(query, train[:1])[0]) == 0  # no second neighbour: no ratio test


def _frames(n: int, dark: range = range(0)) -> list[tuple[np.ndarray, np.ndarray]]:
    scene = CameraScene("lego", robot_length_mm=ROBOT_LENGTH_MM)
    rng = np.random.default_rng(1)
    out = []
    for k in range(n):
        p, rot = circle_pose(k / 30.0)
        p = p + [0.0, 0.0, ROBOT_LENGTH_MM]
        img = scene.render(p, rot, Conditions(noise_std_dn=2.0), rng=rng)
        if k in dark:
            img = np.zeros_like(img)
        jpg = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 85])[1]
        out.append((p, cv2.imdecode(jpg, cv2.IMREAD_COLOR)))
    return out


def test_vo_recovers_the_trajectory_within_its_covariance() -> None:
    tracker = Tracker(K_NOMINAL, 400, 400)
    truth, centres, covs = [], [], []
    for p, img in _frames(210):
        res = tracker.process(img)
        if res.state == TRACKING:
            assert res.centre is not None and res.centre_cov is not None
            truth.append(p)
            centres.append(res.centre)
            covs.append(res.centre_cov)
    assert len(truth) > 150  # all but the start (the map needs 7.5 mm of motion)
    truth, centres = np.array(truth), np.array(centres)
    # the first 90 tracked frames align the SLAM frame (as the node does), the rest is scored
    fit = fit_alignment(centres[:90], truth[:90])
    sim = fit.transform
    assert sim.scale == pytest.approx(150.0, rel=0.15)  # map unit: the first view's distance
    map_var = smooth_variance(sim.apply(centres[:90]) - truth[:90])
    err = sim.apply(centres[90:]) - truth[90:]
    cov = np.array([sim.scale ** 2 * sim.rotation @ c @ sim.rotation.T + np.eye(3) * map_var
                    for c in covs[90:]])
    rmse = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
    assert rmse < 1.5, rmse
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err)
    inside = np.mean(nees < chi2.ppf(0.99, 3))
    assert inside > 0.8, (inside, rmse, np.sqrt(np.mean(cov[:, [0, 1, 2], [0, 1, 2]])))


def test_black_frames_lose_track_and_relocalise_afterwards() -> None:
    dark = range(100, 115)
    tracker = Tracker(K_NOMINAL, 400, 400)
    results = [tracker.process(img) for _, img in _frames(150, dark)]
    assert results[99].state == TRACKING
    for k in dark:  # no features: lost, and never a pose
        assert results[k].state == LOST and results[k].centre is None
    after = results[dark.stop:]
    assert after[0].relocalised and after[0].state == TRACKING
    assert tracker.relocalisations == 1
    assert all(r.state == TRACKING for r in after)
    # back where it was: the pose after the gap continues the one before it
    before, back = results[99].centre, after[0].centre
    assert before is not None and back is not None
    assert np.linalg.norm(back - before) < 0.05  # map units (~7.5 mm); the tip moved ~2 mm
