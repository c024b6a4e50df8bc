"""EM sensor physics: noise at the Aurora figures, volume zones, distortion, frames."""

from __future__ import annotations

import numpy as np

from devices.physics import em_field
from devices.physics.em_field import Distortion, FieldVolume, VolumeZone


def test_noise_matches_aurora_figures() -> None:
    rng = np.random.default_rng(1)
    p, r = np.array([0.0, 0.0, -300.0]), np.eye(3)
    ms = [em_field.measure(p, r, rng) for _ in range(4000)]
    pos_rms = np.sqrt(np.mean([np.sum((m.position_mm - p) ** 2) for m in ms]))
    ang = [2 * np.degrees(np.arccos(min(1.0, abs(m.quaternion_wxyz[0])))) for m in ms]
    ang_rms = np.sqrt(np.mean(np.square(ang)))
    assert 0.66 < pos_rms < 0.74
    assert 0.27 < ang_rms < 0.33


def test_volume_zones() -> None:
    v = FieldVolume()
    assert v.zone([0, 0, -300]) == VolumeZone.INSIDE
    assert v.zone([240, 0, -300]) == VolumeZone.PARTIAL
    assert v.zone([260, 0, -300]) == VolumeZone.PARTIAL
    assert v.zone([300, 0, -300]) == VolumeZone.OUT
    assert v.zone([0, 0, 200]) == VolumeZone.NO_FIELD
    assert v.signed_distance_mm([0, 0, -300]) == -250.0


def test_distortion_bias_near_metal_only() -> None:
    d = Distortion(centre_mm=(0.0, 0.0, -200.0), scale_mm=50.0, gain_mm=3.0)
    near = d.bias_mm(np.array([20.0, 0.0, -200.0]))
    far = d.bias_mm(np.array([200.0, 0.0, -400.0]))
    assert 2.5 < np.linalg.norm(near) < 3.0 and near[0] > 0
    assert np.linalg.norm(far) < 1e-6


def test_sensor_pose_and_quaternions() -> None:
    rot = em_field.rotvec_to_matrix([0.0, np.pi / 2, 0.0])
    p, r = em_field.sensor_pose_fg([1.0, 2.0, 60.0], rot, [0.0, 0.0, -5.0], [0.0, 0.0, -300.0])
    assert np.allclose(p, [-4.0, 2.0, -240.0])
    q = em_field.matrix_to_quaternion(r)
    assert np.allclose(em_field.quaternion_to_matrix(q), rot)
    assert q[0] >= 0


def test_measure_uses_fixed_rng_draws() -> None:
    a, b = np.random.default_rng(5), np.random.default_rng(5)
    em_field.measure([0, 0, -300], np.eye(3), a)
    em_field.measure([0, 0, 900], np.eye(3), b)  # another zone, same consumption
    assert a.random() == b.random()
