"""CatheterCCModel (§5.4.2.1, Eq. 5.1-5.2, 5.11-5.12) and the cc_model controller on it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from controllers.cc_model import CCModelParams, cc_step
from hil.cc_models import CatheterCCModel, NominalModelParams

MODEL = CatheterCCModel(bendable_length_mm=63.4, tip_length_mm=14.0, cam_radius_mm=5.0,
                        tendon_spacing_mm=2.0)


def _eq_5_2(model: CatheterCCModel, q: np.ndarray) -> np.ndarray:
    """Eq. 5.2 written out as in the thesis, with 2 M phi replaced by the bend of Eq. 5.11."""
    phi, alpha, d = q
    theta = 2 * model.cam_radius_mm * math.sin(phi) / model.tendon_spacing_mm
    half = theta / 2
    el, d0, k = model.bendable_length_mm, model.tip_length_mm, model.torsion_k
    r = el / half * math.sin(half) ** 2 + d0 * math.sin(theta)
    return np.array([math.cos(k * alpha) * r, math.sin(k * alpha) * r,
                     d + el / theta * math.sin(theta) + d0 * math.cos(theta)])


def test_straight_catheter_points_along_the_sheath() -> None:
    tip = MODEL.tip_position_mm(np.array([0.0, 1.2, 7.0]))
    np.testing.assert_allclose(tip, [0.0, 0.0, 63.4 + 14.0 + 7.0], atol=1e-12)


@pytest.mark.parametrize("phi", [0.05, 0.2, -0.3, 0.61])
def test_tip_matches_eq_5_2_for_known_knob_angles(phi: float) -> None:
    q = np.array([phi, 0.7, -12.0])
    np.testing.assert_allclose(MODEL.tip_position_mm(q), _eq_5_2(MODEL, q), atol=1e-10)


def test_quarter_bend_by_hand() -> None:
    # theta = pi/2: dL = dR pi/2 -> sin(phi) = dR pi / (4 r_cam); arc end (l 2/pi, l 2/pi),
    # rigid tip horizontal: x = 2 l / pi + d0, z = 2 l / pi
    phi = math.asin(2.0 * math.pi / (4 * 5.0))
    tip = MODEL.tip_position_mm(np.array([phi, 0.0, 0.0]))
    np.testing.assert_allclose(tip, [2 * 63.4 / math.pi + 14.0, 0.0, 2 * 63.4 / math.pi],
                               atol=1e-10)
    # handle rotation turns the bending plane about the sheath axis
    tip_rot = MODEL.tip_position_mm(np.array([phi, math.pi / 2, 0.0]))
    np.testing.assert_allclose(tip_rot, [0.0, 2 * 63.4 / math.pi + 14.0, 2 * 63.4 / math.pi],
                               atol=1e-10)


@pytest.mark.parametrize("q", [[0.0, 0.0, 0.0], [1e-7, 0.3, 2.0], [0.25, -1.1, 30.0],
                               [-0.5, 2.5, -40.0], [0.61, 6.0, 100.0]])
@pytest.mark.parametrize("torsion_k", [1.0, 0.9])
def test_jacobian_matches_finite_differences(q: list[float], torsion_k: float) -> None:
    model = CatheterCCModel(torsion_k=torsion_k)
    q0 = np.array(q)
    h = 1e-6
    fd = np.column_stack([(model.tip_position_mm(q0 + h * e) - model.tip_position_mm(q0 - h * e))
                          / (2 * h) for e in np.eye(3)])
    np.testing.assert_allclose(model.jacobian(q0), fd, atol=1e-6)


def test_bad_parameters_and_shapes_are_refused() -> None:
    with pytest.raises(ValueError, match="cam_radius_mm"):
        CatheterCCModel(cam_radius_mm=0.0)
    with pytest.raises(ValueError, match="tip_length_mm"):
        CatheterCCModel(tip_length_mm=-1.0)
    with pytest.raises(ValueError, match="knob_rad"):
        MODEL.tip_position_mm(np.zeros(2))
    with pytest.raises(ValueError, match="tendon_spacing_mm"):
        CCModelParams(model="catheter_cc", tendon_spacing_mm=-2.0)


def test_cc_model_params_build_the_catheter_model() -> None:
    p = CCModelParams(model="catheter_cc", length_mm=63.4, cam_radius_mm=5.0, tip_length_mm=14.0)
    assert p.kinematic_model() == MODEL
    nominal = NominalModelParams(model="catheter_cc", length_mm=63.4)
    assert nominal.build() == MODEL


def test_cc_step_converges_on_the_model_itself() -> None:
    # the controller's own model as plant: Eq. 6.39-6.40 with Kp = 1 converges to a target
    target = MODEL.tip_position_mm(np.array([0.3, 0.8, 5.0]))
    u = np.array([0.05, 0.0, 0.0])
    for _ in range(30):
        u = cc_step(MODEL, u, MODEL.tip_position_mm(u), target, np.zeros(3), 1.0, 0.0)
    np.testing.assert_allclose(MODEL.tip_position_mm(u), target, atol=1e-6)


def test_cc_model_drives_the_catheter_plant_and_refuses_a_wrong_model() -> None:
    from hil.errors import HilError
    from hil.run import run_scenario
    from hil.scenario.loader import validate as validate_scenario

    sc = {"name": "cath-cc", "seed": 1, "duration_s": 4.0, "feedback": "ground_truth",
          "plant": {"type": "ep_catheter", "phantom_enabled": False},
          "controller": {"type": "cc_model", "model": "catheter_cc", "length_mm": 63.4,
                         "kp": 0.5, "max_step": [0.05, 0.1, 1.0]},
          "task": {"type": "lesions", "targets_mm": [[20.0, 5.0, 70.0]], "tolerance_mm": 3.0,
                   "dwell_s": 0.5, "timeout_s": 10.0}}
    result = run_scenario(validate_scenario(sc))
    assert result.metrics["targets_reached"] == 1
    sc["controller"] = {"type": "cc_model", "model": "tendon_planar"}
    with pytest.raises(HilError, match="knob_rad"):
        run_scenario(validate_scenario(sc))
