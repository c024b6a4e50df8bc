"""The FBG emulator's and ELM's fast paths give the floats of the straightforward code."""

from __future__ import annotations

import numpy as np

from devices.physics.fiber import CurvatureProfile, HelicalFiber, _base_frame


def _reference_components(tangents: np.ndarray, e1: np.ndarray, e2: np.ndarray,
                          kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Parallel transport with numpy 3-vectors (Rodrigues), as first written."""
    kx, ky = np.zeros(len(kappa)), np.zeros(len(kappa))
    for i in range(len(kappa)):
        t0, t1 = tangents[i], tangents[i + 1]
        u1, u2 = t1 @ e1, t1 @ e2
        if np.hypot(u1, u2) > 1e-15:
            kx[i], ky[i] = kappa[i] * u1 / np.hypot(u1, u2), kappa[i] * u2 / np.hypot(u1, u2)
        axis = np.cross(t0, t1)
        s, c = np.linalg.norm(axis), t0 @ t1
        if s >= 1e-15:
            k = axis / s
            e1, e2 = (v * c + np.cross(k, v) * s + k * (k @ v) * (1 - c) for v in (e1, e2))
    return kx, ky


def test_transported_curvature_matches_numpy_rodrigues() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        steps = rng.normal(size=(25, 3)) * [0.3, 0.3, 0.0] + [0.0, 0.0, 4.0]
        pts = np.vstack([np.zeros(3), np.cumsum(steps, axis=0)])
        prof = CurvatureProfile.from_backbone(pts)
        chords = np.diff(pts, axis=0)
        lengths = np.linalg.norm(chords, axis=1)
        tangents = chords / lengths[:, None]
        beta = np.arccos(np.clip(np.sum(tangents[:-1] * tangents[1:], axis=1), -1.0, 1.0))
        kappa = 2.0 * np.sin(0.5 * beta) / (0.5 * (lengths[:-1] + lengths[1:]))
        e1, e2 = _base_frame(tangents[0])
        np.testing.assert_allclose(e2, np.cross(tangents[0], e1), rtol=0, atol=1e-15)
        kx, ky = _reference_components(tangents, e1, e2, kappa)
        np.testing.assert_allclose(prof.kx_per_mm, kx, rtol=1e-9, atol=1e-15)
        np.testing.assert_allclose(prof.ky_per_mm, ky, rtol=1e-9, atol=1e-15)


def test_helical_geometry_is_centres_plus_offsets() -> None:
    fiber = HelicalFiber()
    for length in (80.0, 90.123456789, 101.5):
        g = fiber.geometry(length)
        axial = np.linspace(-4.0, 4.0, 5) * np.cos(fiber.helix_angle_rad)
        span = fiber.end_fraction - fiber.start_fraction  # the centres, written out
        centres = length * (fiber.start_fraction + (np.arange(16) + 0.5) * span / 16)
        np.testing.assert_array_equal(fiber.centers_mm(length), centres)
        np.testing.assert_array_equal(g.s_mm, centres[:, None] + axial)
        np.testing.assert_array_equal(g.r_mm, np.full((16, 5), fiber.radius_mm))
        np.testing.assert_array_equal(g.gain, np.full(16, fiber.helix_gain))
