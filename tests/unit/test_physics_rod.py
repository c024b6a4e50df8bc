"""Soft rod body (devices/physics/soft_rod.py) and the realistic soft-robot plant."""

from __future__ import annotations

import numpy as np
import pytest

from devices.physics import soft_rod as sr
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from devices.physics.state import RobotState
from hil import kinematics as km

D = 4.0  # chamber offset (mm)


def free_q(lengths: list[float]) -> tuple[np.ndarray, float]:
    a, b, length = km._bend_vector(np.array(lengths), D)
    return np.array([-b, a, 0.0]) / length, length


@pytest.mark.parametrize("lengths", [[90.0, 90.0, 90.0], [95.0, 90.0, 91.0], [104.0, 90.0, 97.0]])
def test_zero_load_is_the_cc_arc(lengths: list[float]) -> None:
    q0, length = free_q(lengths)
    sol = sr.solve(sr.RodParams(), q0, length, D, sr.RodLoad())
    kappa, phi, ell = km.chamber_lengths_to_config(lengths, D)
    np.testing.assert_allclose(sol.tip_mm, km.chamber_lengths_tip_position(lengths, D),
                               atol=1e-9)
    np.testing.assert_allclose(sol.tip_rotation, km.cc_tip_rotation(kappa, phi, ell), atol=1e-12)
    np.testing.assert_allclose(sr.backbone(sol.q, sol.segment_length_mm, 15),
                               km.cc_backbone(kappa, phi, ell, 15), atol=1e-9)


@pytest.mark.parametrize("gravity", [(9.81, 0.0, 0.0), (0.0, -9.81, 0.0)])
def test_small_deflection_matches_cantilever(gravity: tuple[float, float, float]) -> None:
    # stiff enough for small deflection: w L^4 / 8EI + P L^3 / 3EI (Euler-Bernoulli)
    params = sr.RodParams(youngs_modulus_mpa=10.0, tip_mass_g=8.0)
    length = 67.0
    ei, _, rho = params.section(D)
    sol = sr.solve(params, np.zeros(3), length, D, sr.RodLoad(gravity_m_s2=gravity))
    g = np.linalg.norm(gravity) * 1e-3
    expected = rho * g * length**4 / (8 * ei) + params.tip_mass_g * g * length**3 / (3 * ei)
    direction = np.asarray(gravity) / np.linalg.norm(gravity)
    deflection = float(sol.tip_mm @ direction)
    assert expected > 0.5  # a real deflection, not a rounding error
    assert deflection == pytest.approx(expected, rel=0.05)
    assert abs(deflection - expected) / expected < 0.02  # the discretisation is much better


def test_tip_force_and_extra_mass_bend_towards_the_load() -> None:
    params = sr.RodParams(youngs_modulus_mpa=40.0)
    ei, _, _ = params.section(D)
    sol = sr.solve(params, np.zeros(3), 60.0, D, sr.RodLoad(tip_force_n=(0.0, 0.02, 0.0),
                                                             tip_mass_g=-params.tip_mass_g))
    assert sol.tip_mm[1] == pytest.approx(0.02 * 60.0**3 / (3 * ei), rel=0.05)


def test_equilibrium_minimises_potential_energy() -> None:
    params = sr.RodParams()
    q0, length = free_q([100.0, 90.0, 93.0])
    load = sr.RodLoad(gravity_m_s2=(6.0, 2.0, 7.0), tip_mass_g=10.0)
    sol = sr.solve(params, q0, length, D, load)
    elastic, potential = sr.potential_energy_mj(params, sol, q0, D, load)
    assert elastic > 0
    total = elastic + potential
    rng = np.random.default_rng(3)
    for _ in range(5):  # any nearby shape has more energy (stable equilibrium)
        q = sol.q + 2e-4 * rng.standard_normal(sol.q.shape)
        frames, mids, tip, rot = sr.forward(q, sol.segment_length_mm)
        other = sr.RodSolution(q, mids, tip, rot, sol.segment_length_mm, 0)
        assert sum(sr.potential_energy_mj(params, other, q0, D, load)) > total
    free = sr.solve(params, q0, length, D, sr.RodLoad())
    assert sum(sr.potential_energy_mj(params, free, q0, D, load)) > total


def test_warm_start_matches_cold_solve_and_is_cheaper() -> None:
    params = sr.RodParams()
    load = sr.RodLoad(gravity_m_s2=(0.0, 0.0, 9.81))
    q_a, l_a = free_q([100.0, 90.0, 93.0])
    q_b, l_b = free_q([100.4, 90.1, 93.0])
    first = sr.solve(params, q_a, l_a, D, load)
    warm = sr.solve(params, q_b, l_b, D, load, guess=first)
    cold = sr.solve(params, q_b, l_b, D, load)
    np.testing.assert_allclose(warm.tip_mm, cold.tip_mm, atol=1e-4)
    assert warm.iterations < cold.iterations


def test_hanging_robot_bends_more_than_90_degrees_but_less_than_its_cc_model() -> None:
    # §4.3.1: 20 g robot, Ø13 x 67 mm, > 90° bending (hanging, one chamber at full stroke)
    params = sr.RodParams()
    _, _, rho = params.section(D)
    assert rho * 67.0 + params.tip_mass_g == pytest.approx(20.0, abs=0.5)
    q0, length = free_q([67.0 + 15.0, 67.0, 67.0])
    sol = sr.solve(params, q0, length, D, sr.RodLoad(gravity_m_s2=(0.0, 0.0, 9.81)))
    bend = np.degrees(np.arccos(sol.tip_rotation[2, 2]))
    free = np.degrees(np.linalg.norm(q0[:2]) * length)
    assert 90.0 < bend < free


def test_plant_rod_body_differs_from_cc_and_twists_a_few_degrees() -> None:
    ideal = Pneumatic3ChamberRobot(Pneumatic3ChamberParams())
    real = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(body="rod", actuator="native"))
    assert np.allclose(real.tip_position_mm(real.initial_state()), [0, 0, 90.0])
    s_i, s_r = ideal.initial_state(), real.initial_state()
    for _ in range(1500):
        s_i = ideal.step(s_i, [900.0, 300.0, 0.0], 2e-3)
        s_r = real.step(s_r, [900.0, 300.0, 0.0], 2e-3)
    gap = np.linalg.norm(ideal.tip_position_mm(s_i) - real.tip_position_mm(s_r))
    assert gap > 5.0  # the CC model is wrong by a measured amount
    rot = real.tip_rotation(s_r)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-9)
    bb = real.backbone_mm(s_r, 25)
    np.testing.assert_allclose(bb[-1], real.tip_position_mm(s_r), atol=1e-9)
    # twist: the tip frame vs the torsion-free frame of the same tangent
    t = rot[:, 2]
    k = np.cross([0.0, 0.0, 1.0], t)
    angle = np.arccos(t[2])
    k = k / np.linalg.norm(k)
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    bishop = np.eye(3) + np.sin(angle) * kx + (1 - np.cos(angle)) * kx @ kx
    twist = np.degrees(np.arccos(np.clip((np.trace(bishop.T @ rot) - 1) / 2, -1, 1)))
    assert 0.1 < twist < 5.0


def test_gravity_direction_is_configurable() -> None:
    hang = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(body="rod"))
    side = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(body="rod",
                                                          gravity_m_s2=(9.81, 0.0, 0.0)))
    state = RobotState([0.0, 0.0, 0.0])
    assert np.allclose(hang.tip_position_mm(state), [0, 0, 90.0])
    tip = side.tip_position_mm(state)
    assert tip[0] > 10.0 and abs(tip[1]) < 1e-9  # sags towards +x


def test_rod_parameter_errors_name_the_field() -> None:
    with pytest.raises(ValueError, match="youngs_modulus_mpa"):
        sr.RodParams(youngs_modulus_mpa=0.0)
    with pytest.raises(ValueError, match="outer_diameter_mm"):
        sr.RodParams(outer_diameter_mm=5.0).section(4.0)
    with pytest.raises(ValueError, match="body"):
        Pneumatic3ChamberParams(body="beam")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="actuator"):
        Pneumatic3ChamberParams(actuator="fmu:")


def test_realistic_plant_is_deterministic() -> None:
    def run() -> np.ndarray:
        robot = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(body="rod", actuator="native"))
        state = robot.initial_state()
        for k in range(600):
            state = robot.step(state, [1200.0 * (k > 100), 400.0, 800.0 * (k > 300)], 1e-3)
        return robot.backbone_mm(state, 10)

    assert np.array_equal(run(), run())


def _closed_form_transform(u: np.ndarray, length: float) -> np.ndarray:
    """Rodrigues with the closed-form A, B, C (the reference for the series batch)."""
    theta = float(np.linalg.norm(u))
    a, b, c = np.sin(theta) / theta, (1 - np.cos(theta)) / theta**2, \
        (theta - np.sin(theta)) / theta**3
    sk = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    out = np.eye(4)
    out[:3, :3] += a * sk + b * sk @ sk
    out[:3, 3] = length * (np.array([0, 0, 1.0]) + b * sk[:, 2] + c * (sk @ sk)[:, 2])
    return out


@pytest.mark.parametrize("scale", [0.02, 0.3, 1.5])
def test_segment_transforms_match_rodrigues_closed_form(scale: float) -> None:
    # the batched series (theta <= 1) and closed-form (beyond) paths give the exponential
    rng = np.random.default_rng(7)
    q = scale * rng.standard_normal((6, 3)) / 4.0
    rot, pos = sr.segment_transforms(q, 4.0)
    for j in range(q.shape[0]):
        ref = _closed_form_transform(4.0 * q[j], 4.0)
        np.testing.assert_allclose(rot[j], ref[:3, :3], atol=1e-12)
        np.testing.assert_allclose(pos[j], ref[:3, 3], atol=1e-11)
        np.testing.assert_allclose(rot[j] @ rot[j].T, np.eye(3), atol=1e-12)


@pytest.mark.parametrize("uniform", [True, False])
def test_moment_map_matches_direct_moments(uniform: bool) -> None:
    rng = np.random.default_rng(11)
    n = 7
    mids, tip = rng.standard_normal((n, 3)), rng.standard_normal(3)
    f_seg = np.tile(rng.standard_normal(3), (n, 1)) if uniform else rng.standard_normal((n, 3))
    f_tip = rng.standard_normal(3)
    lmat = sr._moment_map(f_seg, f_tip)
    got = (lmat @ np.concatenate([mids, tip[None]]).ravel()).reshape(n, 3)
    np.testing.assert_allclose(got, sr._moments(mids, tip, f_seg, f_tip), atol=1e-12)
    tip_first = sr._moment_map(f_seg, f_tip, tip_first=True)  # columns for [tip, c_0, ...]
    got = (tip_first @ np.concatenate([tip[None], mids]).ravel()).reshape(n, 3)
    np.testing.assert_allclose(got, sr._moments(mids, tip, f_seg, f_tip), atol=1e-12)


def test_frames_buffer_holds_chain_then_midpoints() -> None:
    """``_frames`` rows: base, segment ends (tip last), then the midpoints, as ``_chain``."""
    q = np.random.default_rng(5).standard_normal((6, 3)) * 0.02
    frames = sr._frames(q, 8.0)
    chain, mids = sr._chain(q, 8.0)
    np.testing.assert_array_equal(frames[:7], chain)
    np.testing.assert_array_equal(frames[7:], mids)
    rot, pos, tip, _ = sr.forward(q, 8.0)
    np.testing.assert_allclose(frames[6, :3, 3], tip, atol=0)
    # each midpoint is half a segment past its start frame
    for j in range(6):
        half = sr._homogeneous(q[j:j + 1], 4.0)[0]
        np.testing.assert_allclose(frames[7 + j], frames[j] @ half, atol=1e-13)
    np.testing.assert_allclose(frames[7:, :3, 3], pos, atol=0)


def test_uniform_forces_are_the_loads() -> None:
    """The (6,) forces the solver uses are exactly every segment row and the tip of _loads."""
    load = sr.RodLoad((1.0, -2.0, 9.81), 3.5, (0.01, 0.0, -0.02))
    f_seg, f_tip = sr._loads(10, 6.7, 0.12, 12.0, load)
    forces = sr._uniform_forces(6.7, 0.12, 12.0, load)
    np.testing.assert_array_equal(forces[:3], f_seg[0])
    np.testing.assert_array_equal(f_seg, np.tile(forces[:3], (10, 1)))
    np.testing.assert_array_equal(forces[3:], f_tip)
