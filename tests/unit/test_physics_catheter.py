"""EP catheter plant, LA phantom, fixtures and scheduled disturbances."""

from __future__ import annotations

import math

import numpy as np
import pytest

from devices.physics import catheter as cath
from devices.physics import disturbances as dist
from devices.physics import fixtures, la_phantom
from devices.physics.catheter_plant import CatheterPlant, CatheterPlantParams, CatheterRobot
from devices.physics.nodes import Pneumatic3ChamberPlant
from devices.physics.pneumatic_3ch import Pneumatic3ChamberParams, Pneumatic3ChamberRobot
from hil.errors import HilError
from hil.scenario.model import Disturbance


def free_catheter(**kw: object) -> CatheterRobot:
    return CatheterRobot(CatheterPlantParams(phantom_enabled=False, **kw))  # type: ignore[arg-type]


def sweep(robot: CatheterRobot, knob: np.ndarray, dt: float = 0.01) -> np.ndarray:
    """Tip bend (rad) after following each knob value (settled: the knob slews at 0.5 rad/s)."""
    state = robot.initial_state()
    out = []
    for k in knob:
        for _ in range(4):
            state = robot.step(state, [k, 0.0, 0.0], dt)
        out.append(robot.tip_bend_rad(state))
    return np.array(out)


def test_triangular_knob_input_gives_a_hysteresis_loop() -> None:
    robot = free_catheter()
    amp = math.radians(20.0)
    up1 = np.linspace(0.0, amp, 60)
    down = np.linspace(amp, -amp, 120)
    up2 = np.linspace(-amp, amp, 120)
    knob = np.concatenate([up1, down, up2])
    bend = sweep(robot, knob)
    on_down, on_up = bend[60:180], bend[180:300][::-1]  # both indexed by knob from +amp to -amp
    gap = on_down - on_up
    assert np.all(gap >= -1e-12)  # the decreasing branch lies above the increasing one
    assert math.degrees(gap[len(gap) // 2]) > 2.0  # a loop of degrees at knob = 0
    area = float(np.sum(gap) * (2 * amp / len(gap)))
    assert area > 0
    # the tip does not move right after a direction change (the play of Eq. 5.15-5.19)
    assert abs(bend[61] - bend[59]) < 1e-9


def test_cc_overestimates_the_bend_and_curvature_is_not_uniform() -> None:
    p = CatheterPlantParams()
    robot = free_catheter()
    knob = math.radians(15.0)
    bend = sweep(robot, np.linspace(0.0, knob, 40))[-1]
    cc = 2 * p.cam_radius_mm * math.sin(knob) / p.tendon_spacing_mm  # Eq. 5.11
    assert 0.5 * cc < bend < 0.95 * cc
    small = cath.curvature_ratio(p, 0.2)
    large = cath.curvature_ratio(p, 2.0)
    assert small.sum() == pytest.approx(1.0) and p.n_segments > 3
    assert small[-1] > small[0]  # distal first
    assert np.ptp(large) < np.ptp(small)  # more uniform at large bends
    # negative bends transmit differently (manufacturing asymmetry)
    assert cath.tip_bend_rad(p, 1.0) != pytest.approx(-cath.tip_bend_rad(p, -1.0))


def test_rigid_tip_rotation_and_insertion() -> None:
    p = CatheterPlantParams()
    robot = free_catheter()
    state = robot.initial_state()
    np.testing.assert_allclose(robot.tip_position_mm(state),
                               [0, 0, p.bendable_length_mm + p.tip_length_mm])
    for _ in range(400):
        state = robot.step(state, [0.3, 1.0, 12.0], 0.01)
    pose = robot.pose(state)
    end = pose.backbone_mm[-1] - pose.tip_rotation[:, 2] * p.tip_length_mm
    # the straight rigid tip d0 = 14 mm leaves the bendable section along its tangent
    pts = pose.backbone_mm
    assert np.linalg.norm(pts[-1] - end) == pytest.approx(14.0)
    azimuth = math.atan2(pose.tip_mm[1], pose.tip_mm[0])
    distal_rotation = float(state.distal[1])  # type: ignore[attr-defined]
    assert azimuth == pytest.approx(p.torsion_k * distal_rotation)
    assert abs(distal_rotation - 1.0) <= p.rotation_play_rad / 2 + 1e-12
    assert abs(float(state.distal[2]) - 12.0) <= p.insertion_play_mm / 2 + 1e-12  # type: ignore[attr-defined]


def test_phantom_contact_and_impedance() -> None:
    ph = la_phantom.PhantomParams()
    free = la_phantom.contact(ph, [0.0, 0.0, 40.0])
    assert not free.in_contact and free.impedance_ohm > 200.0
    wall = la_phantom.wall_point_mm(ph, 0.6, 0.0)
    outward = (wall - np.asarray(ph.center_mm)) / ph.radius_mm
    touching = la_phantom.contact(ph, wall + 3.0 * outward)
    assert touching.in_contact and touching.force_n > 0 and touching.impedance_ohm < 200.0
    held = wall + 3.0 * outward + touching.correction_mm
    assert np.linalg.norm(held - np.asarray(ph.center_mm)) == pytest.approx(
        ph.radius_mm + touching.indentation_mm)
    hole = la_phantom.ostium_center_mm(ph) * 1.0 + 2.0 * np.asarray(ph.ostium_direction)
    assert not la_phantom.contact(ph, hole).in_contact  # the vein lumen has no wall
    targets = la_phantom.ablation_targets_mm(ph, 15)
    assert targets.shape == (15, 3)
    assert np.allclose(np.linalg.norm(targets - np.asarray(ph.center_mm), axis=1), ph.radius_mm)


def test_catheter_pushed_into_the_wall_reports_contact() -> None:
    robot = CatheterRobot(CatheterPlantParams())
    state = robot.initial_state()
    for _ in range(300):
        state = robot.step(state, [0.3, 0.0, 0.0], 0.01)
    pose = robot.pose(state)
    assert pose.contact.in_contact and pose.contact.impedance_ohm < 200.0
    ph = robot.params.phantom
    r = np.linalg.norm(pose.tip_mm - np.asarray(ph.center_mm))
    assert r == pytest.approx(ph.radius_mm + pose.contact.indentation_mm)


def test_pulsatile_flow_moves_the_tip_at_the_heart_rate() -> None:
    events = dist.parse({"pulsatile_flow": [Disturbance("pulsatile_flow", 0.0, 100.0, {
        "heart_rate_bpm": 60.0, "amplitude_mm": 1.5, "direction": [0.0, 1.0, 0.0]})]},
        dist.CATHETER_KINDS)
    robot = CatheterRobot(CatheterPlantParams(phantom_enabled=False), tuple(events))
    base = robot.initial_state()
    ys = []
    state = base
    for _ in range(200):  # 2 s at 100 Hz
        state = robot.step(state, [0.0, 0.0, 0.0], 0.01)
        ys.append(robot.tip_position_mm(state)[1])
    ys_arr = np.array(ys)
    assert ys_arr.max() == pytest.approx(1.5, rel=0.01) and ys_arr.min() >= -1e-12
    np.testing.assert_allclose(ys_arr[:100], ys_arr[100:], atol=1e-9)  # 1 s period


def test_fixture_grooves() -> None:
    robot = free_catheter(fixture_deg=-60.0)
    state = robot.initial_state()
    assert math.degrees(robot.tip_bend_rad(state)) == pytest.approx(-60.0)
    kappa, lengths = fixtures.groove_segments(105.0, 63.4)
    assert lengths.tolist() == pytest.approx([55.0, 8.4])
    assert math.degrees(kappa[0] * 55.0) == pytest.approx(105.0)
    pts = fixtures.groove_backbone_mm(90.0, 55.0, 30)
    radius = 55.0 / (math.pi / 2)
    assert np.allclose(np.hypot(pts[:, 0] - radius, pts[:, 2]), radius)
    with pytest.raises(ValueError, match="105"):
        fixtures.groove_segments(120.0, 63.4)
    with pytest.raises(ValueError, match="fixture_deg"):
        CatheterPlantParams(fixture_deg=110.0)


def test_catheter_plant_factory() -> None:
    node, info = CatheterPlant.create("plant", CatheterPlantParams(), 1000.0, {})
    assert info.actuator_names == ("knob_rad", "rotation_rad", "insertion_mm")
    assert "contact" in node.outputs
    assert info.upper_limits[1] == pytest.approx(2 * math.pi)


# ------------------------------------------------------------------- soft robot loads


def soft_events(*items: Disturbance) -> list[dist.Event]:
    table: dict[str, list[Disturbance]] = {}
    for d in items:
        table.setdefault(d.kind, []).append(d)
    return dist.parse(table, dist.SOFT_ROBOT_KINDS)


def test_water_balloon_fills_and_tip_sags_more() -> None:
    events = soft_events(Disturbance("tip_mass", 0.0, 100.0, {"mass_g": 6.0}),
                         Disturbance("tip_mass", 10.0, 30.0, {"from_g": 0.0, "mass_g": 15.0,
                                                              "ramp_s": 10.0}))
    tip = np.zeros(3)
    masses = [dist.soft_robot_loads(events, t, tip).tip_mass_g for t in (5.0, 15.0, 25.0, 35.0)]
    assert masses == pytest.approx([6.0, 13.5, 21.0, 6.0])
    params = Pneumatic3ChamberParams(body="rod", gravity_m_s2=(9.81, 0.0, 0.0))
    robot = Pneumatic3ChamberRobot(params, events)
    sag = []
    state = robot.initial_state()
    for t_end in (5.0, 25.0):
        while state.time_s < t_end:
            state = robot.step(state, [0.0, 0.0, 0.0], 0.05)
        sag.append(robot.tip_position_mm(state)[0])
    assert sag[1] > sag[0] + 1.0


def test_air_jet_follows_the_robot_and_ramps() -> None:
    events = soft_events(Disturbance("air_jet", 10.0, 50.0, {
        "nozzle_mm": [50.0, 0.0, 90.0], "axis": [-1.0, 0.0, 0.0], "ramp_at_s": 20.0}))
    on_axis = np.array([0.0, 0.0, 90.0])
    f4 = dist.soft_robot_loads(events, 15.0, on_axis).tip_force_n
    f6 = dist.soft_robot_loads(events, 40.0, on_axis).tip_force_n
    assert f4[0] < 0 and np.linalg.norm(f6) == pytest.approx(1.5 * np.linalg.norm(f4))
    assert 0.05 < np.linalg.norm(f4) < 0.6  # comparable to the 20 g robot's weight
    off = dist.soft_robot_loads(events, 15.0, np.array([0.0, 8.0, 90.0])).tip_force_n
    assert off[1] > 0 and np.linalg.norm(off) < np.linalg.norm(f4)  # direction and power vary
    assert not np.any(dist.soft_robot_loads(events, 55.0, on_axis).tip_force_n)


def test_the_jet_force_is_taken_at_the_tip_it_produces() -> None:
    """ch6-wind's robot in its jet: one steady shape, consistent with its own force; before,
    the force of the previous tick's tip made the rod jump between two shapes every tick."""
    events = soft_events(Disturbance("air_jet", 0.5, 50.0, {
        "nozzle_mm": [50.0, 0.0, 95.0], "axis": [-1.0, 0.0, 0.0], "from_bar": 4.0,
        "to_bar": 4.0}))
    params = Pneumatic3ChamberParams(length_mm=90.0, chamber_offset_mm=4.0, body="rod")
    robot = Pneumatic3ChamberRobot(params, events)
    state = robot.initial_state()
    tips = []
    while state.time_s < 1.5:
        state = robot.step(state, [559.0, 760.0, 216.0], 0.01)  # bent towards the nozzle
        tips.append(robot.tip_position_mm(state).copy())
    late = np.array(tips[-20:])
    assert np.ptp(late, axis=0).max() < 0.05  # steady in the jet (the old flip-flop: ~1 mm)
    tip = late[-1]
    assert tip[0] < -1.0  # blown along -x
    force = dist.soft_robot_loads(events, state.time_s, tip).tip_force_n
    assert force[0] < 0 and robot.load_point_misses == 0


def test_a_jet_tip_not_found_is_said_and_counted(monkeypatch: pytest.MonkeyPatch) -> None:
    """Two solves per tick cannot settle the jet's onset: a warning, and the count."""
    import devices.physics.pneumatic_3ch as p3

    monkeypatch.setattr(p3, "LOAD_POINT_ITERATIONS", 1)
    events = soft_events(Disturbance("air_jet", 0.02, 50.0, {
        "nozzle_mm": [50.0, 0.0, 95.0], "axis": [-1.0, 0.0, 0.0], "from_bar": 4.0,
        "to_bar": 4.0}))
    robot = Pneumatic3ChamberRobot(Pneumatic3ChamberParams(length_mm=90.0, chamber_offset_mm=4.0,
                                                           body="rod"), events)
    state = robot.initial_state()
    with pytest.warns(RuntimeWarning, match="no consistent tip"):
        while state.time_s < 0.2:
            state = robot.step(state, [559.0, 760.0, 216.0], 0.01)
            robot.tip_position_mm(state)
    assert robot.load_point_misses >= 1


def test_stiffness_drift_and_push() -> None:
    events = soft_events(Disturbance("stiffness_drift", 0.0, 100.0, {"drop": 0.1}),
                         Disturbance("push", 12.7, 31.0, {"force_n": [0.0, 0.05, 0.0]}))
    tip = np.zeros(3)
    assert dist.soft_robot_loads(events, 50.0, tip).stiffness_scale == pytest.approx(0.95)
    assert dist.soft_robot_loads(events, 200.0, tip).stiffness_scale == pytest.approx(0.9)
    assert dist.soft_robot_loads(events, 20.0, tip).tip_force_n[1] == pytest.approx(0.05)
    assert not np.any(dist.soft_robot_loads(events, 40.0, tip).tip_force_n)


def test_disturbance_errors() -> None:
    with pytest.raises(HilError, match="unknown parameter 'mass'"):
        soft_events(Disturbance("tip_mass", 0.0, 1.0, {"mass": 3.0}))
    with pytest.raises(HilError, match="3 numbers"):
        soft_events(Disturbance("push", 0.0, 1.0, {"force_n": [1.0]}))
    table = {"tip_mass": [Disturbance("tip_mass", 0.0, 1.0, {"mass_g": 3.0})]}
    with pytest.raises(HilError, match='body = "rod"'):
        Pneumatic3ChamberPlant.create("plant", Pneumatic3ChamberParams(), 1000.0, table)
    node, _ = Pneumatic3ChamberPlant.create("plant", Pneumatic3ChamberParams(body="rod"),
                                            1000.0, table)
    assert node.name == "plant"


def test_contact_matches_the_vector_formulas_of_the_wall_model() -> None:
    ph = la_phantom.PhantomParams()
    rng = np.random.default_rng(5)
    center, d = np.asarray(ph.center_mm), np.asarray(ph.ostium_direction)
    hits = 0
    for tip in center + rng.uniform(-50.0, 50.0, (300, 3)):
        rel = tip - center
        r = np.linalg.norm(rel)
        angle = np.arccos(np.clip(rel @ d / (r * np.linalg.norm(d)), -1.0, 1.0))
        touching = r > ph.radius_mm and angle * ph.radius_mm >= ph.ostium_radius_mm
        c = la_phantom.contact(ph, tip)
        assert c.in_contact == touching
        if touching:
            hits += 1
            kc, kt = ph.catheter_stiffness_n_mm, ph.tissue_stiffness_n_mm
            force = kc * kt / (kc + kt) * (r - ph.radius_mm)
            assert c.force_n == pytest.approx(force, rel=1e-12)
            np.testing.assert_allclose(c.normal, rel / r, atol=1e-12)
            np.testing.assert_allclose(c.correction_mm, -(r - ph.radius_mm - force / kt)
                                       * rel / r, atol=1e-12)
        else:
            assert c.force_n == 0.0 and not np.any(c.correction_mm)
    assert 20 < hits < 280
