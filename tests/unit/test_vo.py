"""mono_slam maths: Umeyama Sim(3), VO on rendered frames of the lego plane against the known
camera trajectory, loss of track on black frames and relocalisation, and the node's kept map
(lost for good, then relocalised with its own alignment)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from scipy.stats import chi2

from devices.camera.messages import CameraFrame
from devices.physics.camera_scene import CameraScene, Conditions
from fusion.vo.align import fit_alignment, smooth_variance, umeyama
from fusion.vo.bench import K_NOMINAL, circle_pose
from fusion.vo.features import MAX_HAMMING, OrbExtractor, match
from fusion.vo.match_kernel import NONE, two_nearest
from fusion.vo.node import MonoSlamNode, MonoSlamParams, SlamStatus
from fusion.vo.tracker import LOST, TRACKING, Tracker
from hil.clock import SimClock
from hil.graph import GraphBuilder
from hil.messages import PoseEstimate, frozen_array
from hil.node import Context, Node
from hil.runtime import Runtime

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


def test_two_nearest_gives_opencvs_hamming_distances() -> None:
    """The compiled brute force against ``cv2.batchDistance`` (NORM_HAMMING, K=2): the same
    best and second distances, and the same best index wherever the best is unique."""
    rng = np.random.default_rng(7)
    train = rng.integers(0, 256, (257, 32), dtype=np.uint8)
    train[200:210] = train[:10]  # exact duplicates: ties for the best
    query = np.vstack([train[:40] ^ np.packbits(rng.random((40, 256)) < 0.05, axis=1),
                       rng.integers(0, 256, (60, 32), dtype=np.uint8), train[5:6]])
    dist, nidx = cv2.batchDistance(query, train, cv2.CV_32S, normType=cv2.NORM_HAMMING, K=2)
    best_j, best, second = two_nearest(query.view(np.uint64), train.view(np.uint64))
    np.testing.assert_array_equal(best, dist[:, 0])
    np.testing.assert_array_equal(second, dist[:, 1])
    unique = best < second
    assert unique.sum() > 60 and (~unique).any()
    np.testing.assert_array_equal(best_j[unique], nidx[unique, 0])
    j, b, s = two_nearest(query.view(np.uint64)[:3], train.view(np.uint64)[:1])
    assert (j == 0).all() and (s == NONE).all() and (b < NONE).all()


def test_orb_tries_the_strict_fast_threshold_first_and_falls_back_in_dim_light() -> None:
    (_, bright), = _frames(1)
    dim = (bright.astype(np.float32) * 0.25).astype(np.uint8)

    def plain(threshold: int, image: np.ndarray) -> np.ndarray:
        return OrbExtractor(800, 2, threshold)(image).uv_px

    orb = OrbExtractor(800, 2, 20, rich_fast_threshold=35, backoff_frames=2)
    np.testing.assert_array_equal(orb(bright).uv_px, plain(35, bright))  # enough strict ones
    assert len(plain(35, dim)) < 800
    for _ in range(3):  # too few: the configured threshold, then straight to it while backing off
        np.testing.assert_array_equal(orb(dim).uv_px, plain(20, dim))
    np.testing.assert_array_equal(orb(bright).uv_px, plain(35, bright))  # tried again after it
    off = OrbExtractor(800, 2, 20, rich_fast_threshold=20)
    np.testing.assert_array_equal(off(bright).uv_px, plain(20, bright))


def test_orb_score_picks_opencvs_corner_ranking() -> None:
    (_, bright), = _frames(1)
    grey = cv2.cvtColor(bright, cv2.COLOR_BGR2GRAY)
    for score, flag in (("harris", cv2.ORB_HARRIS_SCORE), ("fast", cv2.ORB_FAST_SCORE)):
        ref = cv2.ORB_create(nfeatures=800, scaleFactor=1.2, nlevels=2, edgeThreshold=19,
                             patchSize=19, fastThreshold=20, scoreType=flag)
        kp, desc = ref.detectAndCompute(grey, None)
        got = OrbExtractor(800, 2, 20, score=score)(bright)
        np.testing.assert_array_equal(got.uv_px, cv2.KeyPoint_convert(kp).reshape(-1, 2))
        np.testing.assert_array_equal(got.descriptors, desc)
    with pytest.raises(ValueError, match="harris, fast"):
        OrbExtractor(800, 2, 20, score="shi-tomasi")
    with pytest.raises(ValueError, match="orb_score"):
        MonoSlamParams(orb_score="shi-tomasi")


def _frames(n: int, dark: range = range(0), noise_seed: int = 1,
            ) -> list[tuple[np.ndarray, np.ndarray]]:
    scene = CameraScene("lego", robot_length_mm=ROBOT_LENGTH_MM)
    rng = np.random.default_rng(noise_seed)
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


def _scored_run(noise_seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """One run on the circle: errors (n, 3) mm and stated covariances (n, 3, 3) mm² of the
    frames after the alignment, and the Sim(3)'s scale."""
    tracker = Tracker(K_NOMINAL, 400, 400)
    truth, centres, covs = [], [], []
    for p, img in _frames(210, noise_seed=noise_seed):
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
    map_var = smooth_variance(sim.apply(centres[:90]) - truth[:90])
    err = sim.apply(centres[90:]) - truth[90:]
    cov = np.array([sim.scale ** 2 * sim.rotation @ c @ sim.rotation.T + np.eye(3) * map_var
                    + fit.position_cov(p) for c, p in zip(covs[90:], sim.apply(centres[90:]),
                                                           strict=True)])
    return err, cov, sim.scale


def test_vo_recovers_the_trajectory_within_its_covariance() -> None:
    """Consistency is a statistical claim, so it is tested as one: over several independent
    runs (sensor-noise seeds) pooled, as a Monte-Carlo NEES test does. One run's errors are
    a slow map drift, so its ~120 frames are a handful of independent samples: single runs
    (seeds 1-6) put 68-100 % of their frames inside the 99 % bound."""
    errs, covs = [], []
    for noise_seed in (1, 2, 3, 4):
        err, cov, scale = _scored_run(noise_seed)
        assert scale == pytest.approx(150.0, rel=0.15)  # map unit: the first view's distance
        rmse = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
        assert rmse < 1.5, (noise_seed, rmse)
        errs.append(err)
        covs.append(cov)
    err, cov = np.concatenate(errs), np.concatenate(covs)
    nees = np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err)
    inside = np.mean(nees < chi2.ppf(0.99, 3))
    assert inside > 0.8, (inside, np.sqrt(np.mean(cov[:, [0, 1, 2], [0, 1, 2]])))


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


class _Playback(Node):
    """Plays rendered frames at 30 Hz, with the true tip position as the reference stream."""

    def __init__(self, frames: list[tuple[np.ndarray, np.ndarray]]) -> None:
        super().__init__("playback")
        self.frames = frames
        self.declare_output("frames", CameraFrame)
        self.declare_output("reference", PoseEstimate)
        self.declare_periodic(1 / 30.0, self._step)

    def _step(self, ctx: Context) -> None:
        k = round(ctx.time_s * 30.0)
        if k >= len(self.frames):
            return
        p, img = self.frames[k]
        t = k / 30.0
        ctx.emit("reference", self._reference(t, p))
        ctx.emit("frames", CameraFrame(t_sample_s=t, image=img, frame_counter=k))

    def _reference(self, t_s: float, p: np.ndarray) -> PoseEstimate:
        return PoseEstimate(t_sample_s=t_s, position_mm=frozen_array(p))


class _Record(Node):
    """Keeps what the SLAM node outputs."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("pose", PoseEstimate, on_message=lambda c, m: c.state[0].append(m))
        self.declare_input("status", SlamStatus, on_message=lambda c, m: c.state[1].append(m))

    def initial_state(self, rng: np.random.Generator
                      ) -> tuple[list[PoseEstimate], list[SlamStatus]]:
        return [], []


def _run_slam(frames: list[tuple[np.ndarray, np.ndarray]], **variants: MonoSlamParams,
              ) -> dict[str, tuple[list[PoseEstimate], list[SlamStatus]]]:
    """Each variant of the node on the same frames, in one simulated-time run."""
    b = GraphBuilder()
    b.add(_Playback(frames))
    for name, params in variants.items():
        b.add(MonoSlamNode(name, params))
        b.add(_Record(f"{name}_out"))
        b.connect("playback.frames", f"{name}.frames")
        b.connect("playback.reference", f"{name}.reference")
        b.connect(f"{name}.pose", f"{name}_out.pose")
        b.connect(f"{name}.status", f"{name}_out.status")
    rt = Runtime(b.build(), SimClock(), 1)
    rt.run(len(frames) / 30.0 + 0.2)
    return {name: rt.contexts[f"{name}_out"].state for name in variants}


class _NoisyReference(_Playback):
    """The playback with an EM-like reference: the true tip plus white noise of a stated
    ``sigma_mm`` (the node's covariance is calibrated against it, as against the EM)."""

    def __init__(self, frames: list[tuple[np.ndarray, np.ndarray]], seed: int,
                 sigma_mm: float = 0.3) -> None:
        super().__init__(frames)
        self.rng = np.random.default_rng(100 + seed)
        self.sigma_mm = sigma_mm

    def _reference(self, t_s: float, p: np.ndarray) -> PoseEstimate:
        return PoseEstimate(
            t_sample_s=t_s, position_mm=frozen_array(p + self.rng.normal(0, self.sigma_mm, 3)),
            position_cov_mm2=frozen_array(np.eye(3) * self.sigma_mm ** 2))


def test_the_node_s_stated_covariance_is_consistent_over_independent_runs() -> None:
    """What the node states to the fusion: the tracker's covariance through the Sim(3) plus the
    map error calibrated against a noisy reference, scored against the truth over four runs
    (sensor- and reference-noise seeds) pooled. Measured: mean NEES 3.5 (3 if consistent),
    0.98 of the poses inside the 99 % bound; single runs 2.8-4.3."""
    nees = []
    for seed in (1, 2, 3, 4):
        frames = _frames(300, noise_seed=seed)
        b = GraphBuilder()
        b.add(_NoisyReference(frames, seed))
        b.add(MonoSlamNode("slam", MonoSlamParams(align_duration_s=3.0,
                                                  align_min_spread_mm=1.0)))
        b.add(_Record("out"))
        for src, dst in (("playback.frames", "slam.frames"),
                         ("playback.reference", "slam.reference"),
                         ("slam.pose", "out.pose"), ("slam.status", "out.status")):
            b.connect(src, dst)
        rt = Runtime(b.build(), SimClock(), 1)
        rt.run(len(frames) / 30.0 + 0.2)
        poses = rt.contexts["out"].state[0]
        assert len(poses) > 150, (seed, len(poses))
        err = np.array([p.position_mm - frames[round(p.t_sample_s * 30)][0] for p in poses])
        cov = np.array([p.position_cov_mm2 for p in poses])
        nees.append(np.einsum("ni,nij,nj->n", err, np.linalg.inv(cov), err))
    pooled = np.concatenate(nees)
    assert 1.5 < pooled.mean() < 6.0, pooled.mean()  # neither over- nor under-confident 2x
    assert np.mean(pooled < chi2.ppf(0.99, 3)) > 0.9


def test_a_map_lost_for_good_is_kept_and_relocalises_with_its_alignment() -> None:
    # 6-8 s black (a hand over the whole view): lost at 6 s, a new map started at 7 s; the
    # view back at 8 s. The kept map relocalises at once and its poses flow through its own
    # Sim(3); the plain restart would give none before 8 s + init + align_duration_s (> 10 s).
    frames = _frames(300, dark=range(180, 240))
    kw = {"align_duration_s": 3.0, "reinit_after_s": 1.0, "align_min_spread_mm": 1.0}
    out = _run_slam(frames, atlas=MonoSlamParams(**kw),
                    plain=MonoSlamParams(keep_lost_map=False, **kw))
    for poses, status in out.values():  # the same run up to the restart
        assert 0.0 < poses[0].t_sample_s < 5.0
        assert not any(6.0 <= p.t_sample_s < 8.0 for p in poses)
        assert any(s.state == "initialising" and 7.0 <= s.t_sample_s < 8.0 for s in status)
    poses, status = out["atlas"]
    assert any(s.kept_maps == 1 and s.t_sample_s < 8.0 for s in status)
    back = [p for p in poses if p.t_sample_s >= 8.0]
    assert back and back[0].t_sample_s <= 8.1, back[:1]
    assert len(back) >= 0.9 * 60
    assert status[-1].map_recoveries == 1 and status[-1].kept_maps == 0
    assert status[-1].aligned and status[-1].relocalisations == 1  # the restart
    err = [np.linalg.norm(p.position_mm - frames[round(p.t_sample_s * 30)][0]) for p in poses]
    assert max(err) < 2.0, max(err)  # before and after the gap: the same (old) alignment
    plain_poses, plain_status = out["plain"]
    assert not any(p.t_sample_s >= 8.0 for p in plain_poses)
    assert plain_status[-1].map_recoveries == 0 and not plain_status[-1].aligned


def test_the_alignment_s_own_error_grows_away_from_where_it_was_fitted() -> None:
    """Its parameter covariance from the residuals: the translation's is the mean's variance,
    the rotation and scale part is nil at the centroid and grows with the distance, and all
    is larger for a time-correlated residual than a white one of the same size (fewer
    independent samples)."""
    rng = np.random.default_rng(3)
    t = np.linspace(0.0, 8.0, 240)
    target = np.column_stack([5 * np.cos(t), 5 * np.sin(t), 0.1 * t]) + [0.0, 0.0, 100.0]
    source = (target - [0.0, 0.0, 100.0]) / 150.0
    white = fit_alignment(source, target + rng.normal(0, 0.3, target.shape))
    slow = 0.3 * np.column_stack([np.sin(0.9 * t + k) for k in range(3)]) * np.sqrt(2)
    correlated = fit_alignment(source, target + slow)
    assert white.param_cov is not None and correlated.param_cov is not None
    assert correlated.n_eff < 0.1 * white.n_eff
    c = white.centroid
    assert c is not None
    assert np.trace(white.param_cov[:3, :3]) == pytest.approx(3 * 0.3 ** 2 / 240, rel=0.3)
    assert np.trace(white.position_cov(c)) < 1e-12
    at = [np.trace(white.position_cov(c + [d, 0.0, 0.0])) for d in (5.0, 25.0)]
    assert at[1] == pytest.approx(25 * at[0], rel=0.05)  # the std grows linearly
    assert np.trace(correlated.position_cov(c + [25.0, 0.0, 0.0])) > 10 * at[1]


def test_the_vo_bench_prints_the_time_per_frame_and_its_orb_share(
        capsys: pytest.CaptureFixture[str]) -> None:
    from fusion.vo.bench import main

    assert main(["--frames", "40", "--repeat", "1", "--cv-threads", "1"]) == 0
    out = capsys.readouterr().out
    assert "of which" in out and "ORB" in out and "target (issue 9)" in out
    row = next(line for line in out.splitlines() if line.startswith("│") and "40" in line)
    cells = [c.strip() for c in row.strip("│").split("│")]
    total_ms, orb_ms = float(cells[4]), float(cells[5])
    assert 0 < orb_ms < total_ms  # extraction is part of the frame, and not all of it
