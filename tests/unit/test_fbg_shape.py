"""Multi-core FBG shape maths: curvature from core strains, PCC curve, calibration, registration."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from devices.physics.catheter_plant import CatheterPlantParams, CatheterRobot
from fusion import fbg_shape_math as fm
from fusion.fbg_shape_calib import fit_calibration, groove_mean_curvature_per_mm
from hil import kinematics

R_CORE_MM, PE = 0.035, 0.22


def synthetic_nm(lam0: np.ndarray, roll: float, kv: np.ndarray, tau_nm: np.ndarray | float = 0.0
                 ) -> np.ndarray:
    """Core wavelengths (3, 21) from the bending-strain formula eps = -k r cos(phi - psi)."""
    psi = roll + 2 * np.pi * np.arange(3) / 3
    strain = -R_CORE_MM * (np.outer(np.cos(psi), kv[:, 0]) + np.outer(np.sin(psi), kv[:, 1]))
    return lam0 * (1 + (1 - PE) * strain) + tau_nm


def exact_gains(roll: float) -> np.ndarray:
    return fm.nominal_gain_vectors(-(1 - PE) * R_CORE_MM, roll)


@pytest.fixture
def lam0() -> np.ndarray:
    return np.random.default_rng(3).uniform(1520.0, 1566.0, (3, 21))


@pytest.mark.parametrize("kappa, phi", [(0.02, 0.4), (0.0333, -2.5), (1e-4, 1.0)])
def test_exact_cc_arc_recovers_curvature_direction_and_curve(lam0: np.ndarray, kappa: float,
                                                             phi: float) -> None:
    roll = 0.3
    kv = np.tile([kappa * math.cos(phi), kappa * math.sin(phi)], (21, 1))
    solver = fm.CurvatureSolver(lam0, exact_gains(roll))
    got, tau = solver.solve(synthetic_nm(lam0, roll, kv, tau_nm=0.012))  # + common mode
    np.testing.assert_allclose(np.hypot(*got.T), kappa, rtol=1e-7)
    np.testing.assert_allclose(np.arctan2(got[:, 1], got[:, 0]), phi, atol=1e-6)
    np.testing.assert_allclose(tau, 0.012, atol=1e-9)
    pts, frames, tip, rot = fm.integrate_pcc(got, fm.nominal_grating_s_mm(), fm.SECTION_MM, 14.0)
    np.testing.assert_allclose(pts, kinematics.cc_backbone(kappa, phi, fm.SECTION_MM, 21),
                               atol=1e-6)
    np.testing.assert_allclose(rot, kinematics.cc_tip_rotation(kappa, phi, fm.SECTION_MM),
                               atol=1e-7)
    np.testing.assert_allclose(tip, pts[-1] + 14.0 * rot[:, 2], atol=1e-9)
    assert math.degrees(fm.bend_angles_rad(frames)[-1]) == pytest.approx(
        math.degrees(kappa * fm.SECTION_MM), abs=1e-5)


def test_calibration_recovers_lambda0_gain_and_roll(lam0: np.ndarray) -> None:
    rng = np.random.default_rng(11)
    roll, s = 2.2, fm.nominal_grating_s_mm()
    noise_nm, n = 1e-3, 200

    def scans(angle: float) -> np.ndarray:
        k = groove_mean_curvature_per_mm(angle, s)
        kv = np.column_stack([k, np.zeros_like(k)])  # grooves bend in the x-z plane
        clean = synthetic_nm(lam0, roll, kv, tau_nm=rng.normal(0, 0.02))  # temperature
        return clean + rng.normal(0, noise_nm, (n, 3, 21))

    recs = {a: scans(a) for a in (0.0, 45.0, -45.0, 90.0, -90.0)}
    cal = fit_calibration(recs[0.0], recs)
    assert np.max(np.abs(np.asarray(cal.lambda0_nm) - lam0 - recs[0.0].mean(0) + lam0)) < 1e-12
    assert cal.lambda0_std_nm == pytest.approx(noise_nm / math.sqrt(n), rel=0.1)
    # λ0 is the straight mean, which carries that fixture's common mode: the gains don't care
    np.testing.assert_allclose(cal.gain_vectors, exact_gains(roll), rtol=2e-3, atol=2e-5)
    assert cal.residual_curvature_per_mm < 1e-4
    with pytest.raises(ValueError, match="bent fixture"):
        fit_calibration(recs[0.0], {0.0: recs[0.0]})


def test_calibration_file_round_trip_and_errors(tmp_path: Path, lam0: np.ndarray) -> None:
    cal = fm.ShapeCalibration(lambda0_nm=lam0.tolist(), gain_vectors=exact_gains(0.0).tolist(),
                              grating_s_mm=fm.nominal_grating_s_mm().tolist(), lambda0_std_nm=1e-4,
                              gain_rel_std=1e-3, residual_curvature_per_mm=1e-5)
    path = tmp_path / "cal.json"
    cal.write(path)
    assert fm.ShapeCalibration.load(path).lambda0_nm == cal.lambda0_nm
    with pytest.raises(ValueError, match="no such calibration file"):
        fm.ShapeCalibration.load(tmp_path / "missing.json")
    path.write_text(path.read_text().replace('"gain_rel_std": 0.001', '"gain_rel_std": -1'))
    with pytest.raises(ValueError, match=r"cal\.json: gain_rel_std"):
        fm.ShapeCalibration.load(path)


def test_rigid_registration_recovers_a_planar_set() -> None:
    rng = np.random.default_rng(5)
    src = np.column_stack([rng.uniform(-30, 30, 6), np.zeros(6), rng.uniform(40, 75, 6)])
    rot = Rotation.from_euler("xyz", [10, -20, 35], degrees=True).as_matrix()
    t = np.array([5.0, -3.0, 100.0])
    r, tt, res = fm.rigid_registration(src, src @ rot.T + t)
    np.testing.assert_allclose(r, rot, atol=1e-9)
    np.testing.assert_allclose(tt, t, atol=1e-9)
    assert res < 1e-9
    with pytest.raises(ValueError, match="collinear"):
        fm.rigid_registration(np.outer(np.arange(4.0), [0, 0, 1]), np.outer(np.arange(4.0),
                                                                             [0, 0, 1]))


def test_catheter_fixture_schedule_switches_grooves() -> None:
    p = CatheterPlantParams(phantom_enabled=False, fixture_schedule_deg=(30.0, -60.0),
                            fixture_dwell_s=1.0)
    assert [p.fixture_at(t) for t in (0.0, 0.99, 1.0, 5.0)] == [30.0, 30.0, -60.0, -60.0]
    robot = CatheterRobot(p)
    state = robot.initial_state()
    assert math.degrees(robot.tip_bend_rad(state)) == pytest.approx(30.0)
    state = robot.advance(state, state.actuator_position, 1000, 1e-3)
    assert math.degrees(robot.tip_bend_rad(state)) == pytest.approx(-60.0)
    with pytest.raises(ValueError, match="fixture_schedule_deg"):
        CatheterPlantParams(fixture_schedule_deg=(30.0, 120.0))
    with pytest.raises(ValueError, match="not both"):
        CatheterPlantParams(fixture_deg=10.0, fixture_schedule_deg=(30.0,))
    with pytest.raises(ValueError, match="fixture_dwell_s"):
        CatheterPlantParams(fixture_schedule_deg=(30.0,), fixture_dwell_s=0.0)


def test_tip_covariance_from_wavelength_noise_is_consistent(lam0: np.ndarray) -> None:
    """Noise-only case: NEES of the tip inside its chi-square bounds (no model error terms)."""
    from fusion.fbg_shape import CODE_STEP_NM, FbgShapeParams, ShapeReconstructor
    from hil.estimates import nees_consistency

    cal = fm.ShapeCalibration(lambda0_nm=lam0.tolist(), gain_vectors=exact_gains(0.5).tolist(),
                              grating_s_mm=fm.nominal_grating_s_mm().tolist(), lambda0_std_nm=0.0,
                              gain_rel_std=0.0, residual_curvature_per_mm=0.0,
                              spacing_rel_std=0.0)
    rec = ShapeReconstructor(cal, FbgShapeParams(tip_length_std_mm=0.0, noise_pm=1.0))
    kv = np.tile([0.02 * math.cos(1.0), 0.02 * math.sin(1.0)], (21, 1))
    clean = synthetic_nm(lam0, 0.5, kv)
    true_tip = rec.shape(clean)[3]
    sigma_nm = math.sqrt(1e-6 + CODE_STEP_NM ** 2 / 12)
    rng = np.random.default_rng(2)
    errs, covs = [], []
    for _ in range(200):
        kv_hat, _, _, tip, _ = rec.shape(clean + rng.normal(0, sigma_nm, clean.shape))
        errs.append(tip - true_tip)
        covs.append(rec.tip_cov(kv_hat, 1))
    res = nees_consistency(np.array(errs), np.array(covs))
    assert res.lower <= res.mean <= res.upper, res
