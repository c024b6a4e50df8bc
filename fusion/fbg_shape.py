"""``fbg_shape``: catheter shape and tip pose from the multi-core FBG fiber (thesis §5.5).

Input: ``FbgPeaks`` of the ``multicore_3x21`` fiber (3 cores at 120°, 21 gratings per core over
the 63.4 mm bendable section). Every ``average_scans`` complete scans (the thesis averaged 100)
the node solves, per grating, the curvature vector from the three cores' shifts with the common
mode removed (``fbg_shape_math.CurvatureSolver``), chains them as PCC pieces into a 3D curve,
extends it straight by the nominal rigid tip (14 mm, §5.7.3) and emits:

* ``shape`` (`ShapeEstimate`): points at the gratings, curvature, bend direction and angle;
* ``pose`` (`PoseEstimate`): the tip, with a covariance propagated (linearised, through the
  same integration) from the wavelength noise (datasheet ~1 pm RMS plus the peak code step),
  the λ0 and gain errors and fit residual of the calibration, and the datasheet grating
  spacing and tip length tolerances.

λ0, the core gains and the grating positions come from the calibration file of
``hil calibrate fbg-shape`` (never from the emulator). With ``em_sensor`` set, the shape is
registered to the EM frame (§5.5.2): pairs of (FBG-predicted coil position, EM coil position)
over ``registration_poses`` distinct shapes give the rigid transform (Kabsch); until then no pose
is emitted (the shape comes out in the fiber frame, ``registered = False``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from devices.em_tracker.messages import EmSensorPose
from devices.fbg.messages import FbgPeaks
from fusion import fbg_shape_math as fm
from fusion.fbg_shape_math import FloatArray, ShapeCalibration
from hil.components import AssemblyContext, Estimator
from hil.errors import HilError
from hil.messages import Message, PoseEstimate, frozen_array
from hil.node import Context, Node

#: SmartScan peak-code step near 1550 nm (nm): the wire's quantisation (devices/fbg codec doc).
CODE_STEP_NM = 0.78e-3


@dataclass(frozen=True, kw_only=True, eq=False)
class ShapeEstimate(Message):
    """Reconstructed section: per grating (k = 21) points, curvature and bend; the tip."""

    s_mm: FloatArray
    """Grating positions along the section (k,) mm."""
    backbone_mm: FloatArray
    """Points at the gratings (k, 3) mm (fiber frame, or EM frame once registered)."""
    curvature_per_mm: FloatArray
    """Curvature magnitude per grating (k,) 1/mm."""
    bend_direction_rad: FloatArray
    """Bending direction per grating (k,) rad, in the transported cross-section frame."""
    bend_angle_deg: FloatArray
    """Tangent angle from the base tangent at each grating (k,) deg."""
    tip_position_mm: FloatArray
    """Catheter tip (3,) mm: section end + nominal rigid tip."""
    window_s: float
    """Time span of the averaged scans (s); ``t_sample_s`` is its middle."""
    registered: bool = False


@dataclass(frozen=True)
class FbgShapeParams:
    """Scenario table ``[estimators.NAME]`` with ``type = "fbg_shape"``."""

    calibration: str = "../out/fbg_shape_calibration.json"
    """Calibration file of ``hil calibrate fbg-shape`` (relative to the scenario's folder)."""
    peaks: str = "fbg.peaks"
    """The FBG device output (``<device>.peaks``) of the multi-core fiber."""
    average_scans: int = 100
    """Complete scans averaged per estimate (the thesis averaged 100)."""
    latency_s: float = 0.002
    """Processing latency of one reconstruction (s)."""
    noise_pm: float = 1.0
    """Wavelength noise per scan (pm RMS), interrogator datasheet."""
    tip_length_mm: float = 14.0
    """Rigid distal tip beyond the sensed section (mm), nominal d0 of the catheter (Eq. 5.10)."""
    tip_length_std_mm: float = 0.5
    """Tolerance of that tip length (mm, 1 sigma)."""
    em_sensor: str = ""
    """EM coil output (``em.sensor0``) to register to; empty: stay in the fiber frame."""
    em_sensor_offset_mm: tuple[float, float, float] = (0.0, 0.0, -5.0)
    """Nominal coil position in the tip frame (mm), from the mounting drawing."""
    em_rms_mm: float = 0.7
    """EM position RMS (mm), datasheet."""
    registration_poses: int = 4
    """Distinct shapes (coil positions > 5 mm apart) collected before registering."""

    def __post_init__(self) -> None:
        if self.average_scans < 1:
            raise ValueError(f"average_scans must be >= 1, got {self.average_scans}")
        if self.registration_poses < 3:
            raise ValueError(f"registration_poses must be >= 3, got {self.registration_poses}")
        for name in ("noise_pm", "tip_length_mm", "tip_length_std_mm", "em_rms_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be finite and >= 0, got {v}")


@dataclass
class _State:
    total: FloatArray = field(default_factory=lambda: np.zeros((fm.CORES, fm.PER_CORE)))
    count: int = 0
    t_first_s: float = math.nan
    t_last_s: float = math.nan
    pairs: list[tuple[FloatArray, FloatArray]] = field(default_factory=list)
    registration: tuple[FloatArray, FloatArray, float] | None = None


class ShapeReconstructor:
    """The maths of one estimate, with its tip covariance (no graph)."""

    def __init__(self, cal: ShapeCalibration, params: FbgShapeParams) -> None:
        self.cal, self.params = cal, params
        self.solver = fm.CurvatureSolver(cal.lambda0_nm, cal.gain_vectors)
        self.s_mm = np.asarray(cal.grating_s_mm, dtype=float)
        self.length_mm = float(self.s_mm[-1])

    def shape(self, mean_nm: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray,
                                                  FloatArray]:
        """(curvature vectors (k,2), points (k,3), frames (k,3,3), tip (3,), tip frame)."""
        kv, _ = self.solver.solve(mean_nm)
        pts, frames, tip, rot = fm.integrate_pcc(kv, self.s_mm, self.length_mm,
                                                 self.params.tip_length_mm)
        return kv, pts, frames, tip, rot

    def tip_cov(self, kv: FloatArray, n_scans: int) -> FloatArray:
        """Tip position covariance (3,3) mm² by linearisation through the integration."""
        p, cal = self.params, self.cal
        k = kv.shape[0]
        eps = 1e-7
        batch = np.repeat(kv[None], 2 * k + 1, axis=0)
        for j in range(2 * k):
            batch[j + 1, j // 2, j % 2] += eps
        _, _, tips, _ = fm.integrate_pcc(batch, self.s_mm, self.length_mm, p.tip_length_mm)
        jac = ((tips[1:] - tips[0]) / eps).reshape(k, 2, 3)  # d tip / d k_i
        var_nm2 = ((p.noise_pm * 1e-3) ** 2 + CODE_STEP_NM ** 2 / 12.0) / n_scans \
            + cal.lambda0_std_nm ** 2
        ck = self.solver.curvature_cov(var_nm2) + cal.residual_curvature_per_mm ** 2 * np.eye(2)
        cov = np.einsum("iaj,iab,ibk->jk", jac, ck, jac)
        # fully correlated terms: gain scale, grating spacing scale, tip length
        base = tips[0]
        scaled = fm.integrate_pcc(kv * (1 + 1e-6), self.s_mm, self.length_mm,
                                  p.tip_length_mm)[2]
        j_gain = (scaled - base) / 1e-6
        stretched = fm.integrate_pcc(kv, self.s_mm * (1 + 1e-6), self.length_mm * (1 + 1e-6),
                                     p.tip_length_mm)[2]
        j_len = (stretched - base) / 1e-6
        _, _, _, rot = fm.integrate_pcc(kv, self.s_mm, self.length_mm, 0.0)
        j_tip = rot[:, 2]
        cov += cal.gain_rel_std ** 2 * np.outer(j_gain, j_gain) \
            + cal.spacing_rel_std ** 2 * np.outer(j_len, j_len) \
            + p.tip_length_std_mm ** 2 * np.outer(j_tip, j_tip)
        return 0.5 * (cov + cov.T)


class FbgShapeNode(Node):
    """FbgPeaks in (and optionally EmSensorPose), ShapeEstimate and PoseEstimate out."""

    def __init__(self, name: str, params: FbgShapeParams, cal: ShapeCalibration) -> None:
        super().__init__(name)
        self.params = params
        self.rec = ShapeReconstructor(cal, params)
        self.declare_input("peaks", FbgPeaks, on_message=self._on_peaks)
        if params.em_sensor:
            self.declare_input("em", EmSensorPose)
        self.declare_output("shape", ShapeEstimate)
        self.declare_output("pose", PoseEstimate)

    def initial_state(self, rng: np.random.Generator) -> _State:
        return _State()

    def _on_peaks(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, FbgPeaks)
        st: _State = ctx.state
        try:
            lam = fm.core_wavelengths_nm(msg.wavelength_nm)
        except ValueError as exc:
            raise HilError(f"estimators.{self.name}: {exc} (is the device's fiber "
                           f"'multicore_3x21'?)") from None
        if not np.all(np.isfinite(lam)):
            return  # a grating read no peak: the scan cannot be solved
        if st.count == 0:
            st.t_first_s = msg.t_sample_s
        st.total += lam
        st.count += 1
        st.t_last_s = msg.t_sample_s
        if st.count >= self.params.average_scans:
            mean, n = st.total / st.count, st.count
            t0, t1 = st.t_first_s, st.t_last_s
            st.total, st.count = np.zeros_like(st.total), 0
            ctx.schedule(self.params.latency_s,
                         lambda c: self._estimate(c, mean, n, t0, t1))

    def _estimate(self, ctx: Context, mean_nm: FloatArray, n: int, t0: float, t1: float) -> None:
        st: _State = ctx.state
        p = self.params
        kv, pts, frames, tip, rot = self.rec.shape(mean_nm)
        cov = self.rec.tip_cov(kv, n)
        if p.em_sensor:
            self._collect(ctx, tip, rot)
            if st.registration is None:
                self._emit_shape(ctx, kv, pts, frames, tip, t0, t1, False)
                return
            r, t, res = st.registration
            pts, tip, rot = pts @ r.T + t, r @ tip + t, r @ rot
            cov = r @ cov @ r.T + res ** 2 * np.eye(3)
        self._emit_shape(ctx, kv, pts, frames, tip, t0, t1, bool(p.em_sensor))
        ctx.emit("pose", PoseEstimate(t_sample_s=0.5 * (t0 + t1), position_mm=frozen_array(tip),
                                      rotation=frozen_array(rot),
                                      position_cov_mm2=frozen_array(cov)))

    def _emit_shape(self, ctx: Context, kv: FloatArray, pts: FloatArray, frames: FloatArray,
                    tip: FloatArray, t0: float, t1: float, registered: bool) -> None:
        ctx.emit("shape", ShapeEstimate(
            t_sample_s=0.5 * (t0 + t1), s_mm=frozen_array(self.rec.s_mm),
            backbone_mm=frozen_array(pts), curvature_per_mm=frozen_array(np.hypot(*kv.T)),
            bend_direction_rad=frozen_array(np.arctan2(kv[:, 1], kv[:, 0])),
            bend_angle_deg=frozen_array(np.degrees(fm.bend_angles_rad(frames))),
            tip_position_mm=frozen_array(tip), window_s=t1 - t0, registered=registered))

    def _collect(self, ctx: Context, tip: FloatArray, rot: FloatArray) -> None:
        """§5.5.2: pair the FBG-predicted coil position with the EM one; register when enough."""
        st: _State = ctx.state
        em = ctx.latest("em")
        if st.registration is not None or em is None or getattr(em, "missing", False) or \
                getattr(em, "out_of_volume", False):
            return
        coil_fiber = tip + rot @ np.asarray(self.params.em_sensor_offset_mm, dtype=float)
        coil_em = np.asarray(em.position_mm, dtype=float)  # type: ignore[attr-defined]
        if all(np.linalg.norm(coil_fiber - a) > 5.0 for a, _ in st.pairs):
            st.pairs.append((coil_fiber, coil_em))
        if len(st.pairs) >= self.params.registration_poses:
            src = np.array([a for a, _ in st.pairs])
            dst = np.array([b for _, b in st.pairs])
            try:
                r, t, res = fm.rigid_registration(src, dst)
            except ValueError:
                return  # collinear so far: wait for another shape
            st.registration = (r, t, max(res, self.params.em_rms_mm / math.sqrt(len(src))))


class FbgShape(Estimator):
    """Multi-core FBG shape reconstruction (registered as ``fbg_shape``)."""

    Params: ClassVar[type] = FbgShapeParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        p: FbgShapeParams = params
        path = Path(ctx.scenario_dir) / p.calibration
        try:
            cal = ShapeCalibration.load(path)
        except ValueError as exc:
            raise HilError(f"estimators.{name}.calibration: {exc}") from None
        ctx.builder.add(FbgShapeNode(name, p, cal))
        ctx.builder.connect(ctx.output(p.peaks, f"estimators.{name}.peaks"), f"{name}.peaks")
        if p.em_sensor:
            ctx.builder.connect(ctx.output(p.em_sensor, f"estimators.{name}.em_sensor"),
                                f"{name}.em")
        return {"shape": f"{name}.shape", "pose": f"{name}.pose"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: Any) -> dict[str, Any]:
        """The pose scores of the base class plus the three shape errors of §5.7.2-5.7.3,
        each beside the thesis's figure, and the NEES of the scored (still) tips."""
        from hil.estimates import nees_consistency

        out: dict[str, Any] = dict(super().metrics(name, params, run))
        shapes = [m for m in run.messages(f"{name}.shape")
                  if isinstance(m, ShapeEstimate) and m.t_sample_s >= run.start_s]
        if not shapes or len(run.truth_t_s) < 2 or run.truth_backbone_mm.size == 0:
            return out
        scores = fm.shape_errors(
            [m.t_sample_s for m in shapes], [m.window_s for m in shapes], shapes[0].s_mm,
            np.stack([m.backbone_mm for m in shapes]),
            np.stack([m.bend_angle_deg for m in shapes]),
            np.stack([m.tip_position_mm for m in shapes]), run.truth_t_s,
            run.truth_backbone_mm, run.truth_position_mm)
        out |= scores
        out |= {"thesis_bend_angle_error_mean_deg": 2.33, "thesis_along_bend_error_mean_mm": 0.63,
                "thesis_tip_error_mean_mm": 1.64}
        poses = [m for m in run.messages(f"{name}.pose")
                 if isinstance(m, PoseEstimate) and m.t_sample_s >= run.start_s]
        if poses:
            t = np.array([m.t_sample_s for m in poses])
            win = {m.t_sample_s: m.window_s for m in shapes}
            still = fm.still_mask(t, np.array([win.get(x, 0.0) for x in t]), run.truth_t_s,
                                  run.truth_backbone_mm)
            if still.sum() >= 2:
                pos = np.stack([m.position_mm for m in poses])[still]
                cov = np.stack([m.position_cov_mm2 for m in poses])[still]
                err = pos - run.truth_pose_at(t[still])[0]
                out |= nees_consistency(err, cov).as_dict("still_nees")
        return out
