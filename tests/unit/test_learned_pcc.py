"""Learned PCC model (Eq. 5.10-5.27) and its controller: maths, backlash term, limits."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from controllers.learned_pcc import LearnedPccNode, LearnedPccParams
from controllers.pcc_model import (
    BendBranches,
    LearnedPccModel,
    PccGeometry,
    direction_signs,
    fit_mlp,
    segment_bends_rad,
    training_targets,
)
from hil import kinematics

pytestmark = pytest.mark.filterwarnings("ignore::sklearn.exceptions.ConvergenceWarning")
GEOM = PccGeometry()
HALF_PLAY_MM = 0.3
RATIO = np.array([0.28, 0.33, 0.39])


def _play_run(n: int = 300) -> tuple[np.ndarray, np.ndarray]:
    """A knob triangle with reversals and a tendon play of ±HALF_PLAY_MM (no other error):
    knob (n,) and the segment bends (n, 3) a perfect FBG would see."""
    turns = [0.4, -0.4, 0.2, -0.1, 0.3, -0.3, 0.0]
    knob = np.interp(np.linspace(0, len(turns), n), np.arange(len(turns) + 1), [0.0, *turns])
    distal, out = 0.0, []
    for dl in GEOM.tendon_mm(knob):
        if dl - distal > HALF_PLAY_MM:
            distal = dl - HALF_PLAY_MM
        elif distal - dl > HALF_PLAY_MM:
            distal = dl + HALF_PLAY_MM
        out.append(distal / GEOM.tendon_spacing_mm * RATIO)
    return knob, np.array(out)


@pytest.fixture(scope="module")
def model() -> LearnedPccModel:
    knob, bends = _play_run()
    sign = direction_signs(knob)
    use = sign != 0
    net = fit_mlp(np.column_stack([knob, sign])[use], training_targets(GEOM, knob[use],
                                                                        bends[use]), (10, 10),
                  max_iter=600)
    return LearnedPccModel(GEOM, net, (float(knob.min()), float(knob.max())))


def test_backlash_term_reverses_sign_with_the_direction(model: LearnedPccModel) -> None:
    # once the play is taken up l_c = -/+ half the play; (u, s) cannot tell the samples
    # just after a reversal (inside the band) from the others, so it is so on average
    u = np.linspace(-0.25, 0.25, 11)
    up, down = model.compensation_mm(u, 1.0), model.compensation_mm(u, -1.0)
    assert np.all(up < 0) and np.all(down > 0)
    assert np.mean(up) == pytest.approx(-HALF_PLAY_MM, abs=0.06)
    assert np.mean(down) == pytest.approx(HALF_PLAY_MM, abs=0.06)
    ratio = model.ratio(0.3, 1.0)
    np.testing.assert_allclose(ratio.sum(), 1.0)
    np.testing.assert_allclose(ratio, RATIO, atol=0.02)


def test_training_targets_are_eq_5_13_and_5_19() -> None:
    knob = np.array([0.1, -0.2, 0.3])
    bends = np.array([[0.1, 0.12, 0.14], [-0.2, -0.25, -0.3], [0.3, 0.3, 0.3]])
    o = training_targets(GEOM, knob, bends)
    theta_a = bends.sum(axis=1)
    theta_p = 2 * GEOM.cam_radius_mm * np.sin(knob) / GEOM.tendon_spacing_mm
    np.testing.assert_allclose(o[:, 3], np.exp(GEOM.tendon_spacing_mm * (theta_a - theta_p)))
    np.testing.assert_allclose(o[:, :3].sum(axis=1), 1.0)
    np.testing.assert_allclose(o[2, :3], 1 / 3)
    assert o[0, 2] > o[0, 1] > o[0, 0] and o[1, 2] > o[1, 1] > o[1, 0]  # sign of the bend out


def test_segment_bends_integrate_the_curvature() -> None:
    s = np.linspace(0.0, GEOM.bendable_length_mm, 21)
    kappa = np.stack([np.full(21, 0.01), 0.02 * s / GEOM.bendable_length_mm])
    th = segment_bends_rad(s, kappa, GEOM.bendable_length_mm, 3)
    seg = GEOM.bendable_length_mm / 3
    np.testing.assert_allclose(th[0], 0.01 * seg)
    np.testing.assert_allclose(th[1], [0.02 / GEOM.bendable_length_mm * 0.5 * seg ** 2 * (
        (k + 1) ** 2 - k ** 2) for k in range(3)], rtol=1e-9)


def test_direction_signs_hold_the_last_direction() -> None:
    np.testing.assert_array_equal(direction_signs([0, 0, 1, 2, 2, 2, 1, 1]),
                                  [0, 0, 1, 1, 1, 1, -1, -1])


def test_eq_5_10_geometry() -> None:
    p = GEOM.tip_position_mm(0.0, RATIO, 0.3, 5.0)
    np.testing.assert_allclose(p, [0, 0, GEOM.bendable_length_mm + GEOM.tip_length_mm + 5.0],
                               atol=1e-12)
    th, alpha = 0.8, 0.4  # uniform ratio = one arc: Eq. 3.x CC plus the straight tip
    p = GEOM.tip_position_mm(th, np.full(3, 1 / 3), alpha, 0.0)
    x_p, z_p = kinematics.pcc_planar_tip([th / GEOM.bendable_length_mm],
                                         [GEOM.bendable_length_mm])
    r = x_p + GEOM.tip_length_mm * math.sin(th)
    np.testing.assert_allclose(p, [r * math.cos(alpha), r * math.sin(alpha),
                                   z_p + GEOM.tip_length_mm * math.cos(th)], atol=1e-9)
    jac = GEOM.config_jacobian(th, RATIO, alpha, 2.0)
    eps = 1e-6
    for k, du in enumerate(np.eye(3) * eps):
        num = (GEOM.tip_position_mm(th + du[0], RATIO, alpha + du[1], 2.0 + du[2])
               - GEOM.tip_position_mm(th, RATIO, alpha, 2.0)) / eps
        np.testing.assert_allclose(jac[:, k], num, atol=1e-4)


def test_branches_are_a_play_and_invert(model: LearnedPccModel) -> None:
    br = BendBranches(model)
    lo, hi = br.band(0.2)
    # A play of about the true size (0.30 rad of bend), smaller rather than larger: (u, s)
    # cannot tell the samples just after a reversal (inside the play) from the others, so the
    # fit averages them in. The figure depends on the BLAS under the L-BFGS fit: 0.23-0.25 over
    # MLP seeds 0-7 on an AMD EPYC (AVX2), >= 0.24 where this test was written.
    true_band = 2 * HALF_PLAY_MM / GEOM.tendon_spacing_mm
    assert 0.6 * true_band < hi - lo < 1.1 * true_band
    mid = 0.5 * (lo + hi)
    assert br.follow(mid, 0.2) == mid  # inside the band the bend stays
    assert br.follow(hi + 0.1, 0.2) == pytest.approx(hi)
    for sign in (1.0, -1.0):
        knob = br.knob_for(mid + 0.05, sign)
        band = br.band(knob)
        assert (band[0] if sign > 0 else band[1]) == pytest.approx(mid + 0.05, abs=1e-4)


def _node(model: LearnedPccModel, **kw: object) -> LearnedPccNode:
    params = LearnedPccParams(model_file="unused", **kw)  # type: ignore[arg-type]
    return LearnedPccNode("controller", params, model, np.zeros(3),
                          np.array([-0.61, -2 * math.pi, -170.0]),
                          np.array([0.61, 2 * math.pi, 170.0]))


def test_controller_respects_rates_and_limits(model: LearnedPccModel) -> None:
    max_step = np.array([0.025, 0.075, 0.5])
    node = _node(model, kp=1.0, max_step=tuple(max_step))
    st = node.initial_state(np.random.default_rng(0))
    u = np.zeros(3)
    hit = []
    for target in ([150.0, 100.0, 0.0], [0.0, 0.0, -400.0], [0.0, 0.0, 400.0]):  # unreachable
        for _ in range(800):
            tip = model.tip_position_mm(u, st.sign or 1.0)
            nxt = node.step(st, u, tip, np.array(target))
            assert np.all(np.abs(nxt - u) <= max_step + 1e-12)
            assert np.all(nxt >= node.lower) and np.all(nxt <= node.upper)
            u = nxt
        hit.append(u[2])
    assert hit[1:] == [node.lower[2], node.upper[2]]  # insertion driven into both limits


def test_reversal_crosses_the_band_at_once(model: LearnedPccModel) -> None:
    """After bending up, a small step down: with compensation the knob jumps back across the
    learned band; without it, it moves by the linearised step only."""
    moves = {}
    for comp in (True, False):
        node = _node(model, kp=1.0, compensate_backlash=comp, reversal_deadband_rad=0.0)
        st = node.initial_state(np.random.default_rng(0))
        u = np.array([0.3, 0.0, 0.0])
        st.theta_rad, st.sign = node.branches.follow(0.0, 0.3), 1.0
        tip = model.tip_position_mm(u, 1.0)
        goal = tip + np.array([-0.5, 0.0, 0.0])  # back towards the axis
        moves[comp] = float(node.step(st, u, tip, goal)[0] - 0.3)
        assert st.sign == -1.0
    band_knob = 2 * HALF_PLAY_MM / (2 * GEOM.cam_radius_mm * math.cos(0.3))
    assert moves[True] < -0.7 * band_knob
    assert -0.2 * band_knob < moves[False] < 0


def test_model_file_round_trip_and_errors(model: LearnedPccModel, tmp_path: Path) -> None:
    f = tmp_path / "m.json"
    model.write(f)
    again = LearnedPccModel.load(f)
    np.testing.assert_array_equal(again.tip_bend_rad([0.1, 0.2], 1.0),
                                  model.tip_bend_rad([0.1, 0.2], 1.0))
    with pytest.raises(ValueError, match="hil calibrate catheter-pcc"):
        LearnedPccModel.load(tmp_path / "missing.json")
    f.write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match="not a catheter-pcc model"):
        LearnedPccModel.load(f)
