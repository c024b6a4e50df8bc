"""Tendon-driven EP catheter: knob, handle rotation and insertion -> true PCC shape (pure).

Thesis §5.4.2.1, §5.6.1-5.6.2, §5.7. Actuators u = [phi (knob), alpha (handle rotation),
d (insertion)] (rad, rad, mm). What the controllers model (CC: Eq. 5.1-5.2; PCC n = 3: Eq.
5.10-5.14) differs from this plant in the ways the thesis describes:

* the knob moves the tendons by dL = 2 r_cam sin(phi) (Eq. 5.12) at the handle, but the distal
  tendon displacement lags behind through a play plus tension-dependent friction (backlash
  and friction hysteresis on direction change, the effect Eq. 5.15-5.19 learns), and only a
  fraction ``transmission`` of it reaches the tip (tendon stretch, sheath compression) — so the
  CC model overestimates the bend (§5.7.6), differently for each bending direction;
* the bendable section is PCC with ``n_segments`` (> 3) segments whose curvature ratio changes
  with the bend: distal segments bend first, the distribution evens out as the bend grows;
* tip rotation theta_r = K alpha (torsional transmission K ~ 1, with a small play) and the
  guide sheath adds a friction play to insertion (d ~ d_i);
* the rigid tip d0 = 14 mm continues straight from the last segment (Eq. 5.10).

Units: mm, rad. Base of the bendable section at the origin (sheath exit), z along the sheath.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics.state import RobotState, check_limits, frozen
from hil import kinematics

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CatheterParams:
    """Geometry and transmission of a bi-directional EP catheter on the robot (§5.7.1)."""

    bendable_length_mm: float = 63.4
    """Bendable section (mm): the 63.4 mm sensed by the multi-core FBG (§5.7.2)."""
    tip_length_mm: float = 14.0
    """Rigid distal tip d0 (mm), Eq. 5.10."""
    n_segments: int = 8
    """PCC segments of the true shape (the learned model of §5.7.4 uses 3)."""
    cam_radius_mm: float = 5.0
    """Knob cam radius r_cam (mm), Eq. 5.12 (assumed; not given in the thesis)."""
    tendon_spacing_mm: float = 2.0
    """Tendon separation dR (mm), Eq. 5.11 (~ a 7.5 Fr shaft; assumed)."""
    transmission: tuple[float, float] = (0.85, 0.80)
    """Fraction of the distal tendon displacement that bends the tip, for (+, -) bending."""
    tendon_play_mm: float = 0.25
    """Tendon slack: the distal tendon does not move until the handle takes it up (mm)."""
    tendon_friction: float = 0.08
    """Extra play per mm of tendon displacement from tendon-sheath friction (capstan)."""
    distal_bias: float = 0.6
    """Curvature ratio tilt towards the distal end at small bends (0 = uniform)."""
    bias_decay_rad: float = 1.0
    """Tip bend (rad) over which the distal tilt decays (e^-|theta|/decay)."""
    torsion_k: float = 0.97
    """Torsional transmission coefficient K, theta_r = K alpha (§5.4.2.1: ~1 in PTFE)."""
    rotation_play_rad: float = 0.01
    """Handle-to-tip rotation play (rad)."""
    insertion_play_mm: float = 0.4
    """Guide-sheath friction play of insertion (mm)."""
    lower_limits: tuple[float, float, float] = (-0.61, -2 * math.pi, -170.0)
    """Lower limits [knob rad (-35°), rotation rad (-360°), insertion mm] (340 mm range)."""
    upper_limits: tuple[float, float, float] = (0.61, 2 * math.pi, 170.0)
    """Upper limits [knob rad (+35°), rotation rad (+360°), insertion mm]."""
    max_actuator_speed: tuple[float, float, float] = (0.5, 1.5, 10.0)
    """Slew rates (rad/s, rad/s, mm/s)."""

    def __post_init__(self) -> None:
        for name in ("bendable_length_mm", "cam_radius_mm", "tendon_spacing_mm", "torsion_k"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("tip_length_mm", "tendon_play_mm", "tendon_friction", "rotation_play_rad",
                     "insertion_play_mm", "bias_decay_rad"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.n_segments < 1:
            raise ValueError(f"n_segments must be >= 1, got {self.n_segments}")
        if len(self.transmission) != 2 or not all(0 < t <= 1 for t in self.transmission):
            raise ValueError(f"transmission must be 2 values in (0, 1], got {self.transmission}")
        if not 0 <= self.distal_bias < 1:
            raise ValueError(f"distal_bias must be in [0, 1), got {self.distal_bias}")
        check_limits("CatheterParams", self.lower_limits, self.upper_limits, 3)
        if len(self.max_actuator_speed) != 3 or min(self.max_actuator_speed) < 0:
            raise ValueError(f"max_actuator_speed must be 3 values >= 0, got "
                             f"{self.max_actuator_speed}")


@dataclass(frozen=True, eq=False)
class CatheterState(RobotState):
    """Handle actuators plus the hysteresis memory of the transmission."""

    distal: FloatArray = field(default_factory=lambda: np.zeros(3))
    """[distal tendon dL (mm), tip rotation (rad) before K, tip insertion (mm)] after the plays."""

    def __post_init__(self) -> None:
        super().__post_init__()
        d = self.distal
        if not (isinstance(d, np.ndarray) and d.dtype == np.float64 and not d.flags.writeable
                and d.base is None):  # own read-only array: share it
            object.__setattr__(self, "distal", frozen(d))


def tendon_displacement_mm(knob_rad: ArrayLike, cam_radius_mm: float) -> FloatArray:
    """Handle tendon displacement difference dL = 2 r_cam sin(phi), Eq. 5.12."""
    return 2.0 * cam_radius_mm * np.sin(np.asarray(knob_rad, dtype=float))


def play(output: float, input_: float, half_width: float) -> float:
    """Backlash (play) operator: the output follows the input once it leaves the band."""
    if input_ - output > half_width:
        return input_ - half_width
    if output - input_ > half_width:
        return input_ + half_width
    return output


def transmit(params: CatheterParams, distal: FloatArray, handle: FloatArray) -> FloatArray:
    """New distal [dL mm, rotation rad, insertion mm] from handle [knob, alpha, d] (hysteresis)."""
    dl = float(tendon_displacement_mm(handle[0], params.cam_radius_mm))
    half = 0.5 * (params.tendon_play_mm + params.tendon_friction * abs(dl))
    return np.array([play(float(distal[0]), dl, half),
                     play(float(distal[1]), float(handle[1]), 0.5 * params.rotation_play_rad),
                     play(float(distal[2]), float(handle[2]), 0.5 * params.insertion_play_mm)])


def tip_bend_rad(params: CatheterParams, distal_dl_mm: float) -> float:
    """True tip bend theta_n (rad): Eq. 5.11 with the transmitted tendon displacement."""
    eff = params.transmission[0] if distal_dl_mm >= 0 else params.transmission[1]
    return eff * distal_dl_mm / params.tendon_spacing_mm


def curvature_ratio(params: CatheterParams, theta_rad: float) -> FloatArray:
    """Curvature ratio k_c (n,) with sum 1 (Eq. 5.13), tilted distally at small bends."""
    n = params.n_segments
    s = (np.arange(n) + 0.5) / n - 0.5
    tilt = params.distal_bias * math.exp(-abs(theta_rad) / max(params.bias_decay_rad, 1e-12))
    w = 1.0 + 2.0 * tilt * s
    return w / w.sum()


def segment_curvatures(params: CatheterParams, theta_rad: float) -> FloatArray:
    """Per-segment curvatures kappa_i (n,) 1/mm with sum kappa_i l_i = theta (Eq. 5.11)."""
    seg = params.bendable_length_mm / params.n_segments
    return theta_rad * curvature_ratio(params, theta_rad) / seg


def segment_lengths(params: CatheterParams) -> FloatArray:
    """Equal segment lengths (n,) mm."""
    n = params.n_segments
    return np.full(n, params.bendable_length_mm / n)


def _sinc(x: FloatArray) -> FloatArray:
    """sin(x)/x, entire (series below |x| = 1e-4)."""
    return np.sinc(np.asarray(x) * (1.0 / math.pi))


def sampling_plan(lengths: FloatArray, s_mm: FloatArray) -> tuple[NDArray[np.intp], FloatArray]:
    """Segment index (m,) and arc length into it (m,) mm of each sample position ``s_mm``."""
    lens = np.asarray(lengths, dtype=float)
    starts = np.concatenate([[0.0], np.cumsum(lens)[:-1]])
    idx = np.clip(np.searchsorted(starts, s_mm, side="right") - 1, 0, lens.size - 1)
    return idx, np.clip(s_mm - starts[idx], 0.0, lens[idx])


def planar_points(curvatures: FloatArray, lengths: FloatArray, s_mm: FloatArray | None,
                  plan: tuple[NDArray[np.intp], FloatArray] | None = None
                  ) -> tuple[FloatArray, FloatArray]:
    """In-plane points (x', z) (m,) mm at arc lengths ``s_mm`` (m,) along PCC segments.

    Per segment, from its start angle theta_0: offset(u) = u sinc(k u / 2) [sin, cos](theta_0 +
    k u / 2) — Eq. 3.3-3.7 in a form that is exact and finite for k -> 0. ``plan``
    (``sampling_plan``) may be precomputed for fixed lengths and positions.
    """
    k = np.asarray(curvatures, dtype=float)
    lens = np.asarray(lengths, dtype=float)
    if plan is None:
        if s_mm is None:
            raise ValueError("planar_points needs s_mm or a plan")
        plan = sampling_plan(lens, s_mm)
    idx, u = plan
    n = k.shape[0]
    turn = k * lens
    half = 0.5 * turn
    theta0 = np.zeros(n)  # segment start angles
    np.cumsum(turn[:-1], out=theta0[1:])
    mid = theta0 + half  # direction of each segment's chord
    chord = np.stack((np.sin(mid), np.cos(mid))) * (lens * _sinc(half))
    starts = np.zeros((2, n))  # (x0, z0) of each segment start
    np.cumsum(chord[:, :-1], axis=1, out=starts[:, 1:])
    hu = 0.5 * k[idx] * u
    c = u * _sinc(hu)
    ang = theta0[idx] + hu
    return starts[0, idx] + c * np.sin(ang), starts[1, idx] + c * np.cos(ang)


def planar_shape(params: CatheterParams, curvatures: FloatArray, lengths: FloatArray
                 ) -> tuple[float, float, float]:
    """(x_p, z_p, theta_n) of the bendable end in the bending plane (Eq. 3.7 via PCC)."""
    x_p, z_p = kinematics.pcc_planar_tip(curvatures, lengths)
    return x_p, z_p, float(np.sum(curvatures * lengths))


def tip_position_mm(params: CatheterParams, curvatures: FloatArray, lengths: FloatArray,
                    rotation_rad: float, insertion_mm: float) -> FloatArray:
    """Tip position (3,) mm, Eq. 5.10 (with theta_r = K alpha already in ``rotation_rad``)."""
    x_p, z_p, theta = planar_shape(params, curvatures, lengths)
    r = x_p + params.tip_length_mm * math.sin(theta)
    z = z_p + params.tip_length_mm * math.cos(theta) + insertion_mm
    return np.array([r * math.cos(rotation_rad), r * math.sin(rotation_rad), z])


def backbone_mm(params: CatheterParams, curvatures: FloatArray, lengths: FloatArray,
                rotation_rad: float, insertion_mm: float, n_points: int,
                plan: tuple[NDArray[np.intp], FloatArray] | None = None) -> FloatArray:
    """Backbone (n_points, 3) mm over the bendable section and the rigid tip (even spacing).

    The last point is the tip of Eq. 5.10. ``plan``: ``backbone_plan`` for these lengths.
    """
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    kap = np.append(curvatures, 0.0)
    lens = np.append(lengths, params.tip_length_mm)
    if plan is None:
        plan = sampling_plan(lens, np.linspace(0.0, float(np.sum(lens)), n_points))
    x_p, z = planar_points(kap, lens, None, plan)
    return np.column_stack([x_p * math.cos(rotation_rad), x_p * math.sin(rotation_rad),
                            z + insertion_mm])


def backbone_plan(params: CatheterParams, lengths: FloatArray, n_points: int
                  ) -> tuple[NDArray[np.intp], FloatArray]:
    """Precomputed ``sampling_plan`` of ``backbone_mm`` (segment index, local arc length)."""
    lens = np.append(lengths, params.tip_length_mm)
    return sampling_plan(lens, np.linspace(0.0, float(np.sum(lens)), n_points))
