"""``mono_slam``: monocular VO/SLAM on the tip camera, output in the robot base frame.

Tip-camera frames go through the `tracker` (ORB, PnP against a bounded local map, keyframes
with a GTSAM local bundle adjustment, loss of track and relocalisation). The SLAM frame has no
metric scale and an arbitrary origin; during the first ``align_duration_s`` of tracking the
camera centres are paired with a reference pose stream (``reference``, the EM tip estimate by
default) interpolated at the frame sample times, and the similarity transform of Eq. 6.44 is
fitted (Umeyama). Only then are poses output; the reference does not move them again (unless
the map is lost for good and started anew, which needs a new alignment), it only calibrates
their covariance (below).

Lost for good (``reinit_after_s`` without relocalising, e.g. a hand over the view) the node
starts a new map but keeps the lost one with its Sim(3), as ORB-SLAM3's Atlas does, in small:
while the new map has no alignment (initialising, tracking or lost), every frame's ORB features
(extracted once) are also tried against the kept map, which relocalises against all its
descriptors. When it does, the node switches back to it: poses flow at once through ITS
alignment, the new unaligned map is dropped, and ``map_recoveries`` counts it. One map is kept,
not more: a map is worth keeping only with its alignment, and the only aligned map besides the
current one is the one lost before it; once a new map is aligned it covers the same scene with
a fresh Sim(3), so the kept one is dropped (and with it the per-frame cost of trying it, one
relocalisation attempt, skipped on frames with fewer than the tracker's ``min_features``).
An unaligned map lost for good is not kept (it could give no pose). ``keep_lost_map = false``
gives the plain restart.

Intrinsics are the nominal datasheet ones (400 x 400 px, 90° diagonal FOV: f = 282.8 px,
principal point at the centre), not the emulator's: ``focal_px`` with its stated error
``focal_error_px`` (a focal error scales the map, which the Sim(3) absorbs, and bends it
slightly, which shows in the errors). The camera frame is taken as the tip frame (camera on
the tip axis, looking along it), so the camera centre is the tip position.

``metrics`` adds to the default scores (vs truth at the sample time): the fraction of frames
tracked and with a pose, relocalisations, map recoveries, keyframes, mean inliers and
reprojection RMS, and ``vs_ref_*``, the same APE/RPE against the reference stream (the
thesis's 0.998 mm is vs EM).

Covariance of a pose: the PnP one of the camera centre (``σ² (JᵀJ)⁻¹`` from the inlier
reprojection residuals, `tracker`) mapped through the Sim(3) (``s² R Σ Rᵀ``), plus the map's
error. The alignment gives a first figure: isotropic, the variance of its residual less its
white part (reference and PnP noise, estimated from the differences of consecutive
residuals), plus the Sim(3)'s own fit error at that point (`Alignment.position_cov`: it grows
with the distance from where the alignment was fitted, as a rotation or scale error does).
But a monocular map extended by new keyframes drifts, and 8 s of alignment see little of
it (ch6-elephant: mean NEES 30 on that figure, 15 with the growth). So while the reference
keeps coming (``calibrate_covariance``), each pose is paired with it, as the FBG ELM's are,
and the running covariance of the residuals (`fusion.residual`), less what of the
reference's stated covariance the low-pass lets through (``subtract_reference_noise``),
replaces that figure; after
``residual_timeout_s`` without a pair the growth term is added to the last one. The reference
only calibrates the covariance: the poses stay those of the one alignment.
Lost frames give no pose, only a `SlamStatus`.
Both outputs leave ``latency_s`` after the frame arrived (the declared processing time), with
``t_sample_s`` the frame's sample time.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from devices.camera.messages import CameraFrame
from fusion.error_share import share_metrics
from fusion.residual import RunningResidual
from fusion.vo.align import Alignment, fit_alignment, smooth_variance
from fusion.vo.features import ORB_SCORES, Features, orb_size_error
from fusion.vo.tracker import LOST, STATE_CODES, TRACKING, FrameResult, Tracker, TrackerConfig
from hil.components import AssemblyContext, Estimator
from hil.estimates import EstimateRun, trajectory_metrics
from hil.messages import FloatArray, Message, PoseEstimate, frozen_array
from hil.node import Context, Node

#: Datasheet tip camera: 400 x 400 px, 90° diagonal field of view.
NOMINAL_FOCAL_PX = (math.hypot(400, 400) / 2) / math.tan(math.radians(45.0))


@dataclass(frozen=True, kw_only=True, eq=False)
class SlamStatus(Message):
    """Per-frame state of the SLAM: tracking state, inliers, reprojection RMS (px), map size."""

    state: str
    state_code: int
    """0 initialising, 1 tracking, 2 lost."""
    aligned: bool
    n_features: int
    inliers: int
    reprojection_rms_px: float
    keyframes: int
    map_points: int
    relocalisations: int
    """Relocalisations within a map, plus the restarts with a new map."""
    keyframe: bool
    features_px: FloatArray | None = None
    """Image positions (n, 2) px of the tracked (inlier) features, for display; None when
    not tracking. Not a trace column."""

    map_recoveries: int = 0
    """Switches back to a kept (lost, aligned) map that relocalised while a new map had no
    alignment yet."""
    kept_maps: int = 0
    """Lost maps kept with their alignment (0 or 1)."""

    trace_exclude: ClassVar[tuple[str, ...]] = ("features_px",)


@dataclass(frozen=True)
class MonoSlamParams:
    """Inputs, nominal intrinsics, alignment and tracker figures of ``mono_slam``."""

    frames: str = "camera.frames"
    """The tip camera output by scenario name (``<device>.frames``)."""
    reference: str = "em_tip.pose"
    """Pose stream (robot base frame) the Sim(3) is fitted against at the start."""
    focal_px: float = NOMINAL_FOCAL_PX
    """Nominal focal length (px): 400 x 400 px, 90° diagonal FOV -> 282.8 px (datasheet)."""
    focal_error_px: float = 8.5
    """Stated 1-sigma error of that nominal focal length (px, ~3 %)."""
    width_px: int = 400
    height_px: int = 400
    latency_s: float = 0.03
    """Declared processing time of a frame (s): outputs leave this long after the frame."""
    align_duration_s: float = 8.0
    """Seconds of tracking whose poses are paired with the reference for the Sim(3)."""
    align_min_spread_mm: float = 3.0
    """Least RMS spread (mm) of the reference positions along their 2nd principal axis: a
    motion along a line leaves the rotation about it undefined, so wait for more."""
    reinit_after_s: float = 5.0
    """Lost this long without relocalising: start a new map (and align it anew)."""
    keep_lost_map: bool = True
    """Keep the map lost for good with its alignment, and switch back to it if it relocalises
    before the new map is aligned (Atlas, see the module docstring)."""
    calibrate_covariance: bool = True
    """After the alignment, keep pairing the poses with the reference for their covariance's
    map part (`fusion.residual`, as the FBG ELM does); False: the alignment's figures only."""
    residual_smoothing_s: float = 0.15
    """Low-pass time constant on the residuals against the reference (s): its white noise
    (~0.4 mm per axis for an EM sensor) averages out, the map's error stays."""
    subtract_reference_noise: bool = True
    """Take the reference's stated covariance, as much of it as the low-pass lets through,
    off the running residual (`fusion.residual`); False: the residual's whole moment."""
    reference_error_correlation_s: float = 0.0
    """1/e time (s) of the reference's error this estimator does not share, for that share
    (`fusion.residual`); 0: white, as an EM sensor's jitter at its frame rate."""
    residual_forgetting: float = 0.98
    """Weight of the running residual covariance per pose (~50 poses, 1.7 s at 30 fps)."""
    residual_timeout_s: float = 1.0
    """Without a reference pair this long, the alignment's growth away from where it was
    fitted is added to the last running figure (the reference may be gone)."""
    init_min_baseline: float = 0.05
    """Least camera motion between the two views that start the map, as a fraction of the
    scene distance (the homography's |t|/d): a short baseline gives a tilted plane."""
    n_features: int = 800
    n_levels: int = 2
    fast_threshold: int = 20
    """ORB's FAST corner threshold (grey levels)."""
    rich_fast_threshold: int = 0
    """Stricter FAST threshold tried first (grey levels): kept when it yields ``n_features``
    (a well-lit, textured view), else the frame is extracted at ``fast_threshold``
    (`fusion.vo.features.OrbExtractor`); <= ``fast_threshold``: off (the default). 35 cuts
    the extraction by ~0.6 ms a frame, but changes which features are kept, and with them the
    map: ch6-slam seed 1 / 2 position RMSE 0.53 / 1.64 mm -> 0.74 / 0.89, relocalisations
    0 / 3 -> 0 / 5; not shown to be as accurate, so off."""
    orb_score: str = "harris"
    """How ORB ranks the FAST corners it keeps: "harris" (OpenCV's default) or "fast" (the FAST
    score, as ORB-SLAM; no Harris pass, ~0.3 ms a frame less). "fast" makes SLAM itself more
    accurate: ch6-slam seeds 1-4 APE 0.55 / 0.72 / 0.54 / 0.54 -> 0.50 / 0.46 / 0.44 / 0.40 mm,
    relocalisations 3 -> 0; in the closed loops of ch6-lighting and ch6-occlusion (seeds 1-3
    each) APE 0.55 / 0.50 / 0.54 and 0.59 / 0.48 / 0.53 -> 0.43 / 0.49 / 0.52 and 0.43 / 0.49 /
    0.52 mm, relocalisations 18 / 22 -> 5 / 11. But the GTSAM output did not follow: ch6-lighting
    0.358 / 0.322 / 0.318 -> 0.381 / 0.344 / 0.349 mm (worse on all three, and the loop's
    tracking error with it), ch6-occlusion 0.453 / 0.478 / 0.592 -> 0.486 / 0.418 / 0.531 mm.
    The ELM, trained on the EM along the path the loop takes, moves as much (0.50-0.93 mm), so
    part of it is the loop's spread; and test_vo's dark-gap sequence relocalises once more
    with it. Not shown to help the fused loop, so "harris" stays the default."""
    gate_px: float = 60.0
    """A map point's match must lie this close (px) to its predicted projection."""
    min_inliers: int = 30
    max_rms_px: float = 2.0
    max_keyframes: int = 10

    def __post_init__(self) -> None:
        for name in ("focal_px", "init_min_baseline", "align_duration_s", "gate_px",
                     "align_min_spread_mm", "reinit_after_s", "max_rms_px",
                     "residual_smoothing_s", "residual_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"latency_s must be finite and >= 0, got {self.latency_s}")
        v = self.reference_error_correlation_s
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"reference_error_correlation_s must be finite and >= 0, got {v}")
        if not 0.0 < self.residual_forgetting < 1.0:
            raise ValueError(f"residual_forgetting must be in (0, 1), got "
                             f"{self.residual_forgetting}")
        if not (math.isfinite(self.focal_error_px) and self.focal_error_px >= 0):
            raise ValueError(f"focal_error_px must be finite and >= 0, got "
                             f"{self.focal_error_px}")
        if self.orb_score not in ORB_SCORES:
            raise ValueError(f"orb_score must be one of {', '.join(ORB_SCORES)}, got "
                             f"{self.orb_score!r}")
        for name in ("n_features", "n_levels", "fast_threshold", "min_inliers",
                     "max_keyframes", "width_px", "height_px"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if why := orb_size_error(self.n_features, self.n_levels, self.width_px, self.height_px):
            raise ValueError(why)

    def camera_matrix(self) -> np.ndarray:
        cx, cy = (self.width_px - 1) / 2, (self.height_px - 1) / 2
        f = self.focal_px
        return np.array([[f, 0, cx], [0, f, cy], [0, 0, 1.0]])

    def tracker_config(self) -> TrackerConfig:
        return TrackerConfig(n_features=self.n_features, n_levels=self.n_levels,
                             fast_threshold=self.fast_threshold,
                             rich_fast_threshold=self.rich_fast_threshold,
                             orb_score=self.orb_score, gate_px=self.gate_px,
                             init_min_baseline=self.init_min_baseline,
                             min_inliers=self.min_inliers, max_rms_px=self.max_rms_px,
                             max_keyframes=self.max_keyframes)


@dataclass(frozen=True)
class _KeptMap:
    """A map lost for good (its tracker, LOST) with the Sim(3) and map variance it had."""

    tracker: Tracker
    alignment: Alignment
    map_var_mm2: float
    residual: RunningResidual | None


@dataclass
class _State:
    tracker: Tracker
    slam_t_s: list[float] = field(default_factory=list)
    slam_centre: list[np.ndarray] = field(default_factory=list)
    ref_t_s: list[float] = field(default_factory=list)
    ref_position_mm: list[np.ndarray] = field(default_factory=list)
    alignment: Alignment | None = None
    map_var_mm2: float = 0.0
    lost_since_s: float | None = None
    restarts: int = 0
    relocalisations: int = 0
    kept: _KeptMap | None = None
    map_recoveries: int = 0
    residual: RunningResidual | None = None
    """The map error's running covariance against the reference (``calibrate_covariance``)."""
    unpaired: deque[tuple[float, np.ndarray]] = field(default_factory=deque)
    """Poses (sample time, position) waiting for the reference after them."""
    last_ref: tuple[float, np.ndarray, np.ndarray | None] | None = None
    """The previous reference: sample time, position and stated covariance (None: unknown)."""


class MonoSlamNode(Node):
    """CameraFrame in (+ reference poses for the alignment); PoseEstimate and SlamStatus out."""

    def __init__(self, name: str, params: MonoSlamParams) -> None:
        super().__init__(name)
        self.params = params
        self.declare_input("frames", CameraFrame, on_message=self._on_frame)
        self.declare_input("reference", PoseEstimate, on_message=self._on_reference)
        self.declare_output("pose", PoseEstimate)
        self.declare_output("status", SlamStatus)

    def _new_tracker(self) -> Tracker:
        p = self.params
        return Tracker(p.camera_matrix(), p.width_px, p.height_px, p.tracker_config())

    def initial_state(self, rng: np.random.Generator) -> _State:
        return _State(self._new_tracker())

    def _on_reference(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, PoseEstimate)
        st: _State = ctx.state
        if st.alignment is None:
            st.ref_t_s.append(msg.t_sample_s)
            st.ref_position_mm.append(np.asarray(msg.position_mm))
        elif st.residual is not None and np.all(np.isfinite(msg.position_mm)):
            cov = np.asarray(msg.position_cov_mm2, float)
            self._pair(st, msg.t_sample_s, np.asarray(msg.position_mm, float),
                       cov if np.all(np.isfinite(cov)) else None)

    def _pair(self, st: _State, t_s: float, ref_mm: np.ndarray,
              ref_cov: np.ndarray | None) -> None:
        """Residuals of the poses between the previous reference and this one (the reference
        interpolated at their sample times) into the running covariance, each with the
        interpolated reference's covariance (its two samples' errors taken as independent)."""
        assert st.residual is not None
        prev = st.last_ref
        st.last_ref = (t_s, ref_mm, ref_cov)
        while st.unpaired and st.unpaired[0][0] <= t_s:
            t, pos = st.unpaired.popleft()
            if prev is None or t < prev[0] or t_s - prev[0] > st.residual.max_gap_s:
                continue
            a = 0.0 if t_s == prev[0] else (t - prev[0]) / (t_s - prev[0])
            cov = None if ref_cov is None or prev[2] is None else \
                (1 - a) ** 2 * prev[2] + a ** 2 * ref_cov
            st.residual.add(t, pos - ((1 - a) * prev[1] + a * ref_mm), cov)

    def _on_frame(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, CameraFrame)
        st: _State = ctx.state
        feats = st.tracker.extract(msg.image)
        res = st.tracker.process_features(feats)
        st.relocalisations += res.relocalised
        if st.kept is not None and st.alignment is None:
            res = self._try_kept(st, feats, res)
        t = msg.t_sample_s
        self._watch_loss(st, res, t)
        pose: PoseEstimate | None = None
        if res.state == TRACKING and res.centre is not None:
            if st.alignment is None:
                st.slam_t_s.append(t)
                st.slam_centre.append(res.centre)
                if t - st.slam_t_s[0] >= self.params.align_duration_s:
                    self._try_align(st)
            if st.alignment is not None:
                pose = self._robot_pose(st, res, t)
                if st.residual is not None:  # to be paired with the reference after it
                    st.unpaired.append((t, np.asarray(pose.position_mm)))
                    if len(st.unpaired) > 64:
                        st.unpaired.popleft()
        tr = st.tracker
        status = SlamStatus(
            t_sample_s=t, state=res.state, state_code=STATE_CODES[res.state],
            aligned=st.alignment is not None, n_features=res.n_features, inliers=res.inliers,
            reprojection_rms_px=res.reprojection_rms_px, keyframes=tr.keyframes,
            map_points=len(tr.map), relocalisations=st.relocalisations + st.restarts,
            keyframe=res.keyframe, map_recoveries=st.map_recoveries,
            kept_maps=int(st.kept is not None),
            features_px=None if res.inliers_uv_px is None else frozen_array(res.inliers_uv_px))

        def emit(c: Context) -> None:
            if pose is not None:
                c.emit("pose", pose)
            c.emit("status", status)

        ctx.schedule(self.params.latency_s, emit)

    def _try_kept(self, st: _State, feats: Features, res: FrameResult) -> FrameResult:
        """Try the frame's features on the kept map; if it relocalises, make it current again
        with its alignment (the new map is dropped) and return its result, else ``res``."""
        kept = st.kept
        assert kept is not None
        old = kept.tracker.process_features(feats)
        if old.state != TRACKING:
            return res
        st.tracker, st.alignment, st.map_var_mm2 = kept.tracker, kept.alignment, kept.map_var_mm2
        st.residual = kept.residual
        st.kept = None
        st.map_recoveries += 1
        for buf in (st.slam_t_s, st.slam_centre, st.ref_t_s, st.ref_position_mm):
            buf.clear()
        return old

    def _watch_loss(self, st: _State, res: FrameResult, t: float) -> None:
        """Start a new map (to be aligned anew) after ``reinit_after_s`` lost; an aligned
        map is kept aside (``keep_lost_map``), an unaligned one is dropped."""
        if res.state != LOST:
            st.lost_since_s = None
            return
        if st.lost_since_s is None:
            st.lost_since_s = t
        elif t - st.lost_since_s >= self.params.reinit_after_s:
            if self.params.keep_lost_map and st.alignment is not None:
                st.tracker.mark_lost()
                st.kept = _KeptMap(st.tracker, st.alignment, st.map_var_mm2, st.residual)
            st.tracker = self._new_tracker()
            st.alignment, st.lost_since_s, st.residual = None, None, None
            st.unpaired.clear()
            st.slam_t_s.clear()
            st.slam_centre.clear()
            st.restarts += 1

    def _try_align(self, st: _State) -> None:
        """Fit the Sim(3) on the collected pairs if the reference covers them and spreads."""
        if len(st.ref_t_s) < 2:
            return
        rt, rp = np.array(st.ref_t_s), np.array(st.ref_position_mm)
        order = np.argsort(rt, kind="stable")
        rt, rp = rt[order], rp[order]
        t = np.array(st.slam_t_s)
        inside = (t >= rt[0]) & (t <= rt[-1])
        if inside.sum() < 20:
            return
        target = np.column_stack([np.interp(t[inside], rt, rp[:, k]) for k in range(3)])
        spread = np.linalg.svd(target - target.mean(axis=0), compute_uv=False)
        if spread[1] / math.sqrt(len(target)) < self.params.align_min_spread_mm:
            return
        source = np.array(st.slam_centre)[inside]
        st.alignment = fit_alignment(source, target)
        st.map_var_mm2 = smooth_variance(st.alignment.transform.apply(source) - target)
        st.kept = None  # the new map covers the scene with a fresh Sim(3)
        p = self.params
        if p.calibrate_covariance:
            # map_var_mm2 is already net of the reference's white noise: its share W starts at 0
            st.residual = RunningResidual(np.eye(3) * st.map_var_mm2, p.residual_smoothing_s,
                                          p.residual_forgetting, max_gap_s=0.1,
                                          subtract_reference=p.subtract_reference_noise,
                                          reference_correlation_s=p.reference_error_correlation_s)
            st.last_ref = None
        st.ref_t_s.clear()
        st.ref_position_mm.clear()

    def _robot_pose(self, st: _State, res: FrameResult, t: float) -> PoseEstimate:
        assert st.alignment is not None and res.centre is not None
        assert res.rotation_cw is not None and res.centre_cov is not None
        sim = st.alignment.transform
        position = sim.apply(res.centre)
        rotation = sim.rotation @ res.rotation_cw.T
        cov = sim.scale ** 2 * sim.rotation @ res.centre_cov @ sim.rotation.T
        if st.residual is None:
            cov = cov + np.eye(3) * st.map_var_mm2 + st.alignment.position_cov(position)
        else:
            cov = cov + st.residual.cov
            if t - st.residual.last_t_s > self.params.residual_timeout_s:
                cov = cov + st.alignment.position_cov(position)
        return PoseEstimate(t_sample_s=t, position_mm=frozen_array(position),
                            rotation=frozen_array(rotation),
                            position_cov_mm2=frozen_array(0.5 * (cov + cov.T)))


class MonoSlam(Estimator):
    """Monocular VO/SLAM on the tip camera, Sim(3)-aligned to the robot (``mono_slam``)."""

    Params: ClassVar[type] = MonoSlamParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(MonoSlamNode(name, params))
        ctx.builder.connect(ctx.output(params.frames, f"estimators.{name}.frames"),
                            f"{name}.frames")
        ctx.builder.connect(ctx.output(params.reference, f"estimators.{name}.reference"),
                            f"{name}.reference")
        return {"pose": f"{name}.pose", "status": f"{name}.status"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        """The default scores vs truth, plus tracking figures, the APE against the reference
        (the thesis compares with the EM tracker): ``vs_ref_*``, and the truth-free slow share
        of the error against it (`fusion.error_share`)."""
        out = super().metrics(name, params, run)
        status = [m for m in run.messages(f"{name}.status")
                  if isinstance(m, SlamStatus) and m.t_sample_s >= run.start_s]
        poses = [m for m in run.messages(f"{name}.pose")
                 if isinstance(m, PoseEstimate) and m.t_sample_s >= run.start_s]
        if not status:
            return out
        tracked = [s for s in status if s.state == TRACKING]
        out |= {"frames": len(status),
                "frames_tracked_fraction": len(tracked) / len(status),
                "frames_with_pose_fraction": len(poses) / len(status),
                "relocalisations": status[-1].relocalisations,
                "map_recoveries": status[-1].map_recoveries,
                "keyframes_made": sum(s.keyframe for s in status)}
        if tracked:
            out["inliers_mean"] = float(np.mean([s.inliers for s in tracked]))
            out["reprojection_rms_px_mean"] = float(np.mean(
                [s.reprojection_rms_px for s in tracked]))
        try:
            refs = [m for m in run.messages(params.reference) if isinstance(m, PoseEstimate)]
        except KeyError:
            refs = []
        out |= _versus_reference(poses, refs)
        out |= share_metrics(poses, refs)  # for the fusers' bias states
        return out


def _versus_reference(poses: list[PoseEstimate], refs: list[PoseEstimate]) -> dict[str, float]:
    """Position RMSE and evo APE/RPE of the poses against the reference stream, interpolated
    at the poses' sample times (only inside its span)."""
    if len(refs) < 2 or len(poses) < 3:
        return {}
    refs.sort(key=lambda m: m.t_sample_s)
    rt = np.array([m.t_sample_s for m in refs])
    t = np.array([m.t_sample_s for m in poses])
    inside = (t >= rt[0]) & (t <= rt[-1])
    if inside.sum() < 3:
        return {}
    t = t[inside]
    pos = np.stack([m.position_mm for m in poses])[inside]
    rot = np.stack([m.rotation for m in poses])[inside]
    rp = np.stack([m.position_mm for m in refs])
    ref_pos = np.column_stack([np.interp(t, rt, rp[:, k]) for k in range(3)])
    ref_rot = Slerp(rt, Rotation.from_matrix(np.stack([m.rotation for m in refs])))(t)
    err = np.linalg.norm(pos - ref_pos, axis=1)
    out = {"vs_ref_position_rmse_mm": float(np.sqrt(np.mean(err ** 2)))}
    out |= trajectory_metrics(t, pos, rot, ref_pos, ref_rot.as_matrix(), prefix="vs_ref_")
    return out
