"""EM sensor physics for an NDI Aurora 6-DoF sensor (field generator frame, mm).

The sensor sits on the robot at a fixed offset from the tip frame (a catheter tip coil or a
sensor glued near the soft robot's tip, thesis §6.6 uses the Aurora as ground truth). Its pose
in the field-generator (FG) frame is

    p_fg = R_reg @ (p_tip + R_tip @ offset) + t_reg,     R_fg = R_reg @ R_tip @ R_offset

where (R_reg, t_reg) place the robot base in the FG frame (the host's registration).

Measurement model (REFERENCE.md "Device figures", Aurora 6-DoF):

* position noise: isotropic Gaussian, ``position_rms_mm`` is the 3-D RMS (default 0.7 mm,
  inside the 0.48-0.8 mm datasheet band), so each axis has sigma = rms / sqrt(3);
* orientation noise: a random rotation vector with 3-D RMS ``orientation_rms_deg`` (0.3 deg);
* field volume: the Aurora Planar Field Generator "cube" volume, 500 x 500 x 500 mm, x and y in
  [-250, 250] mm, z in [-550, -50] mm (the volume lies 50-550 mm in front of the FG face, on
  its -z side). [doc-level figure; NDI's exact corner shape is not modelled]
  - inside, more than ``edge_mm`` from every face: in volume;
  - within ``edge_mm`` of a face (either side): *partially out of volume* (port status 0x80),
    noise x ``edge_noise_gain``;
  - outside by more than ``edge_mm`` but less than ``reach_mm``: *out of volume* (0x40); the
    Aurora still computes a pose (reported only with reply option 0x0800), noise x
    ``out_noise_gain``;
  - further out: the field is too weak, no solution at all (MISSING even with 0x0800).
* distortion near a metal object (optional): a position bias
  ``b(p) = gain_mm * exp(-|p - c|^2 / (2 s^2)) * (p - c)/|p - c|`` pointing away from the
  object centre ``c`` (mm) with spatial scale ``s`` (mm), plus a proportional tilt
  ``tilt_deg * exp(...)`` about the FG z axis; a radial eddy-current-like error that is large
  close to the object and vanishes far from it. The reported RMS error grows with it.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


class VolumeZone(enum.IntEnum):
    """Where a sensor is with respect to the characterised field volume."""

    INSIDE = 0
    PARTIAL = 1  # near a face: port status 0x80
    OUT = 2  # outside but still solvable: port status 0x40, pose only with option 0x0800
    NO_FIELD = 3  # beyond reach: MISSING


@dataclass(frozen=True)
class FieldVolume:
    """Aurora Planar FG cube volume (mm, FG frame) and the widths of its boundary zones."""

    min_mm: tuple[float, float, float] = (-250.0, -250.0, -550.0)
    max_mm: tuple[float, float, float] = (250.0, 250.0, -50.0)
    edge_mm: float = 20.0
    reach_mm: float = 150.0

    def signed_distance_mm(self, p_mm: ArrayLike) -> float:
        """Signed distance to the box surface: < 0 inside, > 0 outside (mm)."""
        p = np.asarray(p_mm, dtype=float)
        lo, hi = np.asarray(self.min_mm), np.asarray(self.max_mm)
        centre, half = (lo + hi) / 2, (hi - lo) / 2
        q = np.abs(p - centre) - half
        outside = float(np.linalg.norm(np.maximum(q, 0.0)))
        inside = float(min(np.max(q), 0.0))
        return outside + inside

    def zone(self, p_mm: ArrayLike) -> VolumeZone:
        d = self.signed_distance_mm(p_mm)
        if d < -self.edge_mm:
            return VolumeZone.INSIDE
        if d <= self.edge_mm:
            return VolumeZone.PARTIAL
        if d <= self.reach_mm:
            return VolumeZone.OUT
        return VolumeZone.NO_FIELD


@dataclass(frozen=True)
class Distortion:
    """A metal object distorting the field: centre (mm, FG frame), scale (mm), gains."""

    centre_mm: tuple[float, float, float] = (0.0, 0.0, -200.0)
    scale_mm: float = 60.0
    gain_mm: float = 0.0
    tilt_deg: float = 0.0

    def weight(self, p_mm: FloatArray) -> float:
        d2 = float(np.sum((p_mm - np.asarray(self.centre_mm)) ** 2))
        return float(np.exp(-d2 / (2 * self.scale_mm**2)))

    def bias_mm(self, p_mm: FloatArray) -> FloatArray:
        """Position bias (3,) mm at ``p_mm``."""
        r = p_mm - np.asarray(self.centre_mm)
        n = float(np.linalg.norm(r))
        if self.gain_mm == 0.0 or n < 1e-9:
            return np.zeros(3)
        return self.gain_mm * self.weight(p_mm) * r / n


@dataclass(frozen=True)
class EmNoise:
    """Aurora 6-DoF figures: 3-D RMS position (mm), RMS orientation (deg), zone gains."""

    position_rms_mm: float = 0.7
    orientation_rms_deg: float = 0.3
    edge_noise_gain: float = 2.0
    out_noise_gain: float = 5.0
    #: Nominal RMS "error" indicator the Aurora reports for a clean fit (mm).
    indicator_mm: float = 0.15


@dataclass(frozen=True)
class EmMeasurement:
    """One sampled sensor reading in the FG frame."""

    position_mm: FloatArray  # (3,)
    quaternion_wxyz: FloatArray  # (4,)
    error_mm: float
    zone: VolumeZone


def rotvec_to_matrix(v: ArrayLike) -> FloatArray:
    """Rodrigues: rotation vector (3,) rad -> (3, 3)."""
    v = np.asarray(v, dtype=float)
    th = float(np.linalg.norm(v))
    if th < 1e-12:
        return np.eye(3)
    k = v / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx


def matrix_to_quaternion(r: ArrayLike) -> FloatArray:
    """(3, 3) rotation -> unit quaternion (4,) wxyz with w >= 0 (Shepperd's method)."""
    m = np.asarray(r, dtype=float)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = [0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        q = [(m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s]
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        q = [(m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        q = [(m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s]
    qa = np.asarray(q)
    qa /= np.linalg.norm(qa)
    return -qa if qa[0] < 0 else qa


def quaternion_to_matrix(q_wxyz: ArrayLike) -> FloatArray:
    """Unit quaternion (4,) wxyz -> (3, 3)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float) / np.linalg.norm(q_wxyz)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def sensor_pose_fg(tip_position_mm: ArrayLike, tip_rotation: ArrayLike,
                   offset_mm: ArrayLike, base_in_field_mm: ArrayLike,
                   base_rotation_in_field: ArrayLike | None = None,
                   sensor_rotation: ArrayLike | None = None) -> tuple[FloatArray, FloatArray]:
    """True sensor pose in the FG frame: position (3,) mm and rotation (3, 3)."""
    r_tip = np.asarray(tip_rotation, dtype=float)
    r_reg = np.eye(3) if base_rotation_in_field is None else np.asarray(base_rotation_in_field)
    r_off = np.eye(3) if sensor_rotation is None else np.asarray(sensor_rotation)
    p_base = np.asarray(tip_position_mm, dtype=float) + r_tip @ np.asarray(offset_mm, dtype=float)
    return r_reg @ p_base + np.asarray(base_in_field_mm, dtype=float), r_reg @ r_tip @ r_off


def measure(position_mm: ArrayLike, rotation: ArrayLike, rng: np.random.Generator,
            volume: FieldVolume | None = None, noise: EmNoise | None = None,
            distortion: Distortion | None = None) -> EmMeasurement:
    """Sample one Aurora reading of a sensor at the true pose (FG frame).

    Draws exactly 6 normals from ``rng`` for every call (fixed consumption keeps runs
    reproducible whatever the zone).
    """
    volume = volume or FieldVolume()
    noise = noise or EmNoise()
    p = np.asarray(position_mm, dtype=float)
    r = np.asarray(rotation, dtype=float)
    zone = volume.zone(p)
    gain = {VolumeZone.INSIDE: 1.0, VolumeZone.PARTIAL: noise.edge_noise_gain}.get(
        zone, noise.out_noise_gain)
    dp = rng.standard_normal(3) * (noise.position_rms_mm / np.sqrt(3.0)) * gain
    dth = rng.standard_normal(3) * (np.deg2rad(noise.orientation_rms_deg) / np.sqrt(3.0)) * gain
    bias = np.zeros(3)
    tilt = np.eye(3)
    err = noise.indicator_mm * gain
    if distortion is not None and (distortion.gain_mm or distortion.tilt_deg):
        w = distortion.weight(p)
        bias = distortion.bias_mm(p)
        tilt = rotvec_to_matrix([0.0, 0.0, np.deg2rad(distortion.tilt_deg) * w])
        err += float(np.linalg.norm(bias)) * 0.5
    p_meas = p + bias + dp
    r_meas = rotvec_to_matrix(dth) @ tilt @ r
    return EmMeasurement(p_meas, matrix_to_quaternion(r_meas), float(err), zone)


def standalone_path(t_s: float, centre_mm: tuple[float, float, float] = (0.0, 0.0, -250.0),
                    radius_mm: float = 40.0, period_s: float = 20.0,
                    sensor_index: int = 0) -> tuple[FloatArray, FloatArray]:
    """The slow path `hil serve em-tracker` animates when no plant runs: (position, rotation).

    Sensor k circles ``centre + (0, 0, 30 k)`` in the FG x-y plane with ``radius_mm``, one turn
    per ``period_s``, phase-shifted by k * 90 deg, and turns about FG z with the circle while
    tilting 20 deg about x.
    """
    phase = 2 * np.pi * t_s / period_s + sensor_index * np.pi / 2
    c = np.asarray(centre_mm, dtype=float) + np.array([0.0, 0.0, 30.0 * sensor_index])
    p = c + radius_mm * np.array([np.cos(phase), np.sin(phase), 0.0])
    rot = rotvec_to_matrix([0.0, 0.0, phase]) @ rotvec_to_matrix([np.deg2rad(20.0), 0.0, 0.0])
    return p, rot
