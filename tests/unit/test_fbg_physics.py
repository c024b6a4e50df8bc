"""Fiber strain optics: straight fiber, known curvature, temperature, backbone curvature."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.fbg import codec
from devices.fbg.emulator import FbgEmulator, FbgEmulatorConfig
from devices.physics import fiber as F
from hil.kinematics import cc_backbone, pcc_backbone


def test_straight_fiber_reads_lambda0_within_noise() -> None:
    emu = FbgEmulator(FbgEmulatorConfig(fiber="helical_16", noise_pm=1.0))
    st_ = emu.initial_state()
    rng = np.random.default_rng(1)
    straight = F.CurvatureProfile.from_backbone(cc_backbone(0.0, 0.0, 90.0, 20))
    clean = emu.clean_wavelengths_nm(straight)
    np.testing.assert_allclose(clean, emu.fiber.lambda0_nm(), atol=1e-12)
    # 44 noisy scans -> one datagram; noise ~1 pm RMS plus 0.78 pm code steps
    out: list[bytes] = []
    for k in range(st_.scans_per_datagram):
        out += emu.scan(st_, k * 1e-3, clean, rng)
    lam = codec.decode_peak_datagram(out[0]).wavelengths_nm()
    err_pm = (lam - emu.fiber.lambda0_nm()) * 1e3
    assert np.sqrt(np.mean(err_pm**2)) == pytest.approx(1.0, abs=0.25)
    assert np.abs(err_pm).max() < 5.0


def test_lambda0_inside_the_code_range() -> None:
    for fiber in F.FIBERS.values():
        lam0 = fiber.lambda0_nm()
        ok = lam0[np.isfinite(lam0)]
        assert ok.size == fiber.n_gratings
        assert ok.min() > codec.LAMBDA_MIN_NM and ok.max() < codec.LAMBDA_MAX_NM


def test_multicore_known_curvature_gives_the_expected_shift() -> None:
    m = F.MultiCoreFiber()
    kappa, phi = 1 / 30.0, 0.0  # bend towards core 0 (psi = 0): it is compressed
    lam = m.per_core_nm(m.wavelengths_nm(F.CurvatureProfile.constant(kappa, phi, 63.4)))
    lam0 = m.per_core_nm(m.lambda0_nm())
    strain = -kappa * 0.035 * np.cos(phi - np.array([0.0, 2 * np.pi / 3, 4 * np.pi / 3]))
    expected = lam0 * (1 + (1 - F.PHOTOELASTIC_PE) * strain[:, None])
    np.testing.assert_allclose(lam, expected, atol=1e-9)
    # ~1.2 pm/µε: core 0 sees -1167 µε -> about -1.4 nm at 1550 nm
    assert (lam - lam0)[0].mean() == pytest.approx(-1.21e-3 * 1167, rel=0.03)
    # the three cores' strains sum to zero for pure bending
    np.testing.assert_allclose(((lam - lam0) / lam0).sum(axis=0), 0.0, atol=1e-12)


def test_helical_known_curvature() -> None:
    h = F.HelicalFiber()
    kappa, phi, length = np.pi / 2 / 90.0, 0.7, 90.0
    strain = h.strain(F.CurvatureProfile.constant(kappa, phi, length))
    # by hand: average -kappa r cos(phi - psi) over each grating, times the helix gain
    a = np.arctan2(2 * np.pi * 9.5, 60.0)
    gain = 0.025 * (np.cos(a) ** 2 - 0.5 * np.sin(a) ** 2)
    centers = (np.arange(16) + 0.5) * length / 16
    offs = np.linspace(-4.0, 4.0, F.GRATING_SAMPLES) * np.cos(a)
    psi = 2 * np.pi * (centers[:, None] + offs) / 60.0
    expected = gain * (-kappa * 9.5 * np.cos(phi - psi)).mean(axis=1)
    np.testing.assert_allclose(strain, expected, rtol=1e-12)
    assert 800e-6 < np.abs(strain).max() < 1200e-6  # ~±1000 µε at a 90° bend
    # the helix makes the gratings see different phases: signs change along the fiber
    assert (strain > 0).any() and (strain < 0).any()


def test_temperature_shift() -> None:
    m = F.MultiCoreFiber()
    straight = F.CurvatureProfile.constant(0.0, 0.0, 63.4)
    d = m.wavelengths_nm(straight, delta_t_c=3.0) - m.lambda0_nm()
    np.testing.assert_allclose(d[np.isfinite(d)], 3.0 * F.K_T_NM_PER_C)
    emu = FbgEmulator(FbgEmulatorConfig(noise_pm=0.0, temperature_offset_c=1.0,
                                        temperature_drift_c_per_s=0.5))
    s = emu.initial_state()
    lam0 = emu.fiber.lambda0_nm()
    first = codec.decode_peak_datagram(
        b"".join(sum((emu.scan(s, 1e9 + k * 0.1, lam0, np.random.default_rng(0))
                      for k in range(44)), [])))
    drift_nm = np.nanmean(first.wavelengths_nm() - lam0, axis=(1, 2))
    # 10 pm/°C x (1 °C + 0.5 °C/s x t since the first scan), whatever the clock's origin
    np.testing.assert_allclose(drift_nm, 0.010 * (1.0 + 0.5 * np.arange(44) * 0.1), atol=0.5e-3)


@given(st.floats(0.0, 2.2), st.floats(-np.pi, np.pi), st.sampled_from(["helical_16",
                                                                        "multicore_3x21"]))
@settings(max_examples=40, deadline=None)
def test_backbone_points_match_analytic_curvature(bend_rad: float, phi: float, name: str
                                                  ) -> None:
    fiber = F.make_fiber(name)
    length = 90.0 if name == "helical_16" else 63.4
    kappa = bend_rad / length  # up to 126°, beyond the robots' ~100°
    analytic = fiber.strain(F.CurvatureProfile.constant(kappa, phi, length))
    points = fiber.strain(F.CurvatureProfile.from_backbone(cc_backbone(kappa, phi, length, 40)))
    assert np.abs(points - analytic).max() < 2e-6  # 2 µε


def test_discrete_curvature_of_a_pcc_backbone() -> None:
    kappas, lengths = [0.005, 0.02, 0.01], [20.0, 20.0, 23.4]
    prof = F.CurvatureProfile.from_backbone(pcc_backbone(kappas, lengths, 1.0, n_points=200))
    assert prof.length_mm == pytest.approx(63.4, abs=1e-3)
    kx, ky = prof.at([10.0, 30.0, 52.0])
    np.testing.assert_allclose(np.hypot(kx, ky), kappas, rtol=1e-3)
    np.testing.assert_allclose(np.arctan2(ky, kx), 1.0, atol=1e-6)


def test_from_arrays_and_bad_backbone() -> None:
    prof = F.CurvatureProfile.from_arrays([0.0, 50.0], [0.0, 0.02], np.pi / 2, 50.0)
    kx, ky = prof.at(25.0)
    assert kx == pytest.approx(0.0, abs=1e-15) and ky == pytest.approx(0.01)
    with pytest.raises(ValueError, match="shape"):
        F.CurvatureProfile.from_backbone(np.zeros((5, 2)))
    with pytest.raises(ValueError, match="unknown fiber"):
        F.make_fiber("helical_99")
