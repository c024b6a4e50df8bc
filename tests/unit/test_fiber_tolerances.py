"""The as-built multi-core fiber: zero tolerances give the ideal fiber, each effect its sign."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from devices.fbg.device import FbgParams
from devices.fbg.emulator import FbgEmulator, FbgEmulatorConfig
from devices.physics import fiber as F
from hil.kinematics import cc_backbone, pcc_backbone

NONE = F.MultiCoreTolerances()
ZERO_PARAMS = {f.name: 0.0 for f in dataclasses.fields(FbgParams)
               if f.name in ("core_radius_std_um", "core_angle_std_deg",
                             "grating_position_std_mm", "grating_spacing_rel_std",
                             "fiber_base_roll_range_deg", "fiber_twist_std_deg_per_mm",
                             "fiber_roll_per_bend_std", "channel_play_mm", "channel_offset_mm",
                             "fiber_axial_bond", "strain_transfer_std")}


def only(**kw: float) -> F.MultiCoreTolerances:
    return F.MultiCoreTolerances(**kw)


def fiber(tol: F.MultiCoreTolerances, seed: int = 3) -> F.MultiCoreFiber:
    f = F.make_fiber("multicore_3x21", tol, seed)
    assert isinstance(f, F.MultiCoreFiber)
    return f


def profiles() -> list[F.CurvatureProfile]:
    pcc = pcc_backbone([0.005, 0.03, 0.012], [20.0, 20.0, 23.4], 1.1, n_points=80)
    return [F.CurvatureProfile.constant(1 / 30.0, 0.4, 63.4),
            F.CurvatureProfile.from_backbone(pcc),
            F.CurvatureProfile.from_backbone(cc_backbone(np.radians(105) / 55, -2.0, 63.4, 64))]


def read_curvature(f: F.MultiCoreFiber, prof: F.CurvatureProfile) -> np.ndarray:
    """Curvature vectors (21, 2) an estimator with the DATASHEET cores would read."""
    eps = f.strain(prof).reshape(3, 21)
    psi = np.asarray(f.core_angles_rad)
    a = np.column_stack([-f.core_offset_mm * np.cos(psi), -f.core_offset_mm * np.sin(psi),
                         np.ones(3)])
    return np.linalg.solve(a, eps)[:2].T


def test_zero_tolerances_are_the_ideal_fiber_exactly() -> None:
    ideal = F.MultiCoreFiber()
    for seed in (0, 1, 12345):
        f = fiber(NONE, seed)
        for prof in profiles():
            np.testing.assert_array_equal(f.wavelengths_nm(prof), ideal.wavelengths_nm(prof))
    # through the device table: every tolerance set to 0 gives today's wavelengths
    emu = FbgEmulator(FbgParams(fiber="multicore_3x21", **ZERO_PARAMS).emulator_config())
    for prof in profiles():
        np.testing.assert_array_equal(emu.clean_wavelengths_nm(prof),
                                      ideal.wavelengths_nm(prof))
    # the channel path (per-shape work) with vanishing play converges on the ideal one
    tiny = fiber(only(channel_play_mm=1e-9))
    for prof in profiles():
        np.testing.assert_allclose(tiny.strain(prof), ideal.strain(prof), rtol=0, atol=1e-12)


def test_defaults_are_the_as_built_fiber_and_the_helix_is_untouched() -> None:
    emu = FbgEmulator(FbgParams(fiber="multicore_3x21").emulator_config())
    assert isinstance(emu.fiber, F.MultiCoreFiber) and emu.fiber.tolerances == F.AS_BUILT
    prof = profiles()[0]
    assert np.nanmax(np.abs(emu.clean_wavelengths_nm(prof)
                            - F.MultiCoreFiber().wavelengths_nm(prof))) > 1e-3
    assert F.make_fiber("helical_16", F.AS_BUILT, 5) is F.FIBERS["helical_16"]


def test_same_seed_same_fiber_other_seed_other_fiber() -> None:
    draw = F._draw_as_built.__wrapped__  # bypass the cache: a fresh draw
    a, b = draw(fiber(F.AS_BUILT, 4)), draw(fiber(F.AS_BUILT, 4))
    for field in dataclasses.fields(a):
        np.testing.assert_array_equal(getattr(a, field.name), getattr(b, field.name))
    c = draw(fiber(F.AS_BUILT, 5))
    assert not np.array_equal(a.core_radius_mm, c.core_radius_mm)
    prof = profiles()[1]
    np.testing.assert_array_equal(fiber(F.AS_BUILT, 4).wavelengths_nm(prof),
                                  fiber(F.AS_BUILT, 4).wavelengths_nm(prof))
    # a tolerance at 0 leaves the other draws as they were
    d = draw(fiber(dataclasses.replace(F.AS_BUILT, core_radius_std_um=0.0), 4))
    np.testing.assert_array_equal(d.core_angle_rad, a.core_angle_rad)
    np.testing.assert_array_equal(d.centers_mm, a.centers_mm)


def test_tolerance_sizes() -> None:
    ab = fiber(F.AS_BUILT, 2).as_built()
    assert np.all(np.abs(ab.core_radius_mm - 0.035) < 5e-3)  # 5 sigma of 1 µm
    assert np.all(np.abs(np.degrees(ab.core_angle_rad) - [0, 120, 240]) < 5.0)
    pitch = np.diff(ab.centers_mm)
    assert np.all(np.abs(pitch - 3.17) < 1.0) and abs(pitch.mean() / 3.17 - 1) < 0.03
    assert abs(ab.base_roll_rad) <= math.pi
    assert np.all(ab.strain_transfer == 1.0)  # no bond layer by default


def test_base_roll_and_core_angle_errors_rotate_the_read_direction() -> None:
    f = fiber(only(base_roll_range_deg=180.0), seed=1)
    rho = f.as_built().base_roll_rad
    phi = 0.3
    kv = read_curvature(f, F.CurvatureProfile.constant(0.02, phi, 63.4))
    np.testing.assert_allclose(np.arctan2(kv[:, 1], kv[:, 0]), np.angle(np.exp(1j * (phi - rho))),
                               atol=1e-9)
    np.testing.assert_allclose(np.hypot(*kv.T), 0.02, rtol=1e-9)
    # core angle errors delta_c: over all bending directions, the read direction is rotated
    # by about -mean(delta) (the cores are read at their nominal angles)
    g = fiber(only(core_angle_std_deg=1.0), seed=6)
    delta = g.as_built().core_angle_rad - np.asarray(g.core_angles_rad)
    errs = []
    for phi in np.linspace(-np.pi, np.pi, 72, endpoint=False):
        kv = read_curvature(g, F.CurvatureProfile.constant(0.02, phi, 63.4))
        errs.append(np.angle(np.exp(1j * (np.arctan2(kv[0, 1], kv[0, 0]) - phi))))
    assert np.mean(errs) == pytest.approx(-delta.mean(), abs=0.05 * np.abs(delta).max())
    assert np.abs(errs).max() < 2.5 * np.abs(delta).max()


def test_core_radius_error_changes_that_cores_shift_only() -> None:
    f = fiber(only(core_radius_std_um=1.0), seed=8)
    r = f.as_built().core_radius_mm
    prof = profiles()[0]
    ratio = f.strain(prof).reshape(3, 21) / F.MultiCoreFiber().strain(prof).reshape(3, 21)
    np.testing.assert_allclose(ratio, np.repeat((r / 0.035)[:, None], 21, axis=1), rtol=1e-9)


def test_twist_rotates_the_read_direction_progressively_along_the_fiber() -> None:
    f = fiber(only(twist_std_deg_per_mm=0.05), seed=3)
    tw = f.as_built().twist_rad_per_mm
    assert tw != 0.0
    kv = read_curvature(f, F.CurvatureProfile.constant(0.02, 0.0, 63.4))
    err = np.unwrap(np.arctan2(kv[:, 1], kv[:, 0]))
    s = 3.17 * np.arange(21)
    np.testing.assert_allclose(err, -tw * s, atol=1e-4)  # grating-mean vs centre: ~1e-5 rad


def test_roll_with_bend_grows_with_the_bend_angle() -> None:
    f = fiber(only(roll_per_bend_std=1.0), seed=2)
    c = f.as_built().roll_per_bend
    kappa = np.radians(105) / 63.4
    kv = read_curvature(f, F.CurvatureProfile.constant(kappa, 0.0, 63.4))
    err = np.arctan2(kv[:, 1], kv[:, 0])
    s = 3.17 * np.arange(21)
    np.testing.assert_allclose(err[1:-1], -c * kappa * s[1:-1], atol=2e-6)
    assert np.sign(err[-2]) == -np.sign(c)


def test_play_puts_the_fiber_on_the_outer_wall_and_slides_it() -> None:
    play = 0.4
    f = fiber(only(channel_play_mm=play))
    kappa = np.radians(105) / 63.4
    kv = read_curvature(f, F.CurvatureProfile.constant(kappa, 1.0, 63.4))
    # the fiber's path has the larger radius R + play: its curvature reads smaller
    kc = 8 * play / 63.4 ** 2
    expected = kappa / (1 + play * kappa / math.sqrt(1 + (kc / kappa) ** 2))
    np.testing.assert_allclose(np.hypot(*kv.T), expected, rtol=1e-9)
    np.testing.assert_allclose(np.arctan2(kv[:, 1], kv[:, 0]), 1.0, atol=1e-12)
    # on a curvature ramp, a sliding fiber's gratings sit nearer the base: they read less
    a = 1e-3  # 1/mm per mm
    s = np.linspace(0.0, 70.0, 141)
    ramp = F.CurvatureProfile.from_arrays(s, a * s, 0.0, 70.0)
    sig = 3.17 * np.arange(21)
    read = np.hypot(*read_curvature(f, ramp).T)
    s_cat = sig - play * a * sig ** 2 / 2  # first order: path excess = play x bend angle
    np.testing.assert_allclose(read[3:], (a * s_cat / (1 + play * a * s_cat))[3:], rtol=2e-3)
    # bonded instead: no sliding, and the outer wall is stretched (a tensile common mode)
    b = fiber(only(channel_play_mm=play, axial_bond=1.0))
    read_b = np.hypot(*read_curvature(b, ramp).T)
    np.testing.assert_allclose(read_b[3:], (a * sig / (1 + play * a * sig))[3:], rtol=2e-3)
    common = b.strain(ramp).reshape(3, 21).mean(axis=0)
    assert np.all(common[3:] > 0)
    k = a * sig[3:]
    np.testing.assert_allclose(common[3:], play * k / np.sqrt(1 + (kc / k) ** 2), rtol=1e-3)


def test_channel_offset_towards_the_bend_centre_tightens_the_fiber_bend() -> None:
    d = 0.25
    f = fiber(only(channel_offset_mm=d), seed=4)
    towards = f.as_built().channel_offset_dir_rad
    kappa = 0.03
    inside = np.hypot(*read_curvature(f, F.CurvatureProfile.constant(kappa, towards,
                                                                     63.4)).T)
    outside = np.hypot(*read_curvature(f, F.CurvatureProfile.constant(kappa, towards + np.pi,
                                                                      63.4)).T)
    np.testing.assert_allclose(inside, kappa / (1 - d * kappa), rtol=1e-9)
    np.testing.assert_allclose(outside, kappa / (1 + d * kappa), rtol=1e-9)


def test_bad_tolerances_are_named() -> None:
    with pytest.raises(ValueError, match="channel_play_mm"):
        F.MultiCoreTolerances(channel_play_mm=-0.1)
    with pytest.raises(ValueError, match="axial_bond"):
        F.MultiCoreTolerances(axial_bond=1.5)
    with pytest.raises(ValueError, match="fiber_seed"):
        FbgEmulatorConfig(fiber="multicore_3x21", fiber_seed=-1)
