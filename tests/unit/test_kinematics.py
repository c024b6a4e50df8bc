"""Tests for hil.kinematics (thesis Eq. 3.1-3.21)."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from numpy.typing import NDArray
from scipy.integrate import quad

from hil import kinematics as km

L = 65.0
D = 4.0
phis = st.floats(-np.pi, np.pi)
curvatures = st.floats(-0.03, 0.03)


def central_diff(
    f: Callable[[NDArray[np.float64]], NDArray[np.float64]], x: NDArray[np.float64], h: float
) -> NDArray[np.float64]:
    cols = []
    for i in range(x.size):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h))
    return np.column_stack(cols)


# ----------------------------------------------------------------- CC arc


def test_straight_arc_is_along_z() -> None:
    np.testing.assert_allclose(km.cc_tip_position(0.0, 1.3, L), [0, 0, L], atol=1e-12)
    np.testing.assert_allclose(km.cc_tip_position(1e-14, 0.0, L), [0, 0, L], atol=1e-9)
    np.testing.assert_allclose(km.cc_tip_rotation(0.0, 0.7, L), np.eye(3), atol=1e-15)


@given(phi=phis)
def test_quarter_circle(phi: float) -> None:
    r = 2 * L / np.pi
    expected = [r * np.cos(phi), r * np.sin(phi), r]
    np.testing.assert_allclose(km.cc_tip_position(np.pi / (2 * L), phi, L), expected, atol=1e-9)
    tangent = km.cc_tip_rotation(np.pi / (2 * L), phi, L)[:, 2]
    np.testing.assert_allclose(tangent, [np.cos(phi), np.sin(phi), 0.0], atol=1e-12)


@given(kappa=curvatures, phi=phis)
def test_matches_eq_3_2_away_from_straight(kappa: float, phi: float) -> None:
    if abs(kappa) < 1e-4:
        return
    r, theta = 1 / kappa, kappa * L
    expected = [
        r * (1 - np.cos(theta)) * np.cos(phi),
        r * (1 - np.cos(theta)) * np.sin(phi),
        r * np.sin(theta),
    ]
    np.testing.assert_allclose(km.cc_tip_position(kappa, phi, L), expected, atol=1e-9)


@given(kappa=curvatures, phi=phis)
def test_tip_rotation_is_rotation_with_tangent(kappa: float, phi: float) -> None:
    rot = km.cc_tip_rotation(kappa, phi, L)
    np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(rot), 1.0)
    h = 1e-4
    tangent = (km.cc_tip_position(kappa, phi, L + h) - km.cc_tip_position(kappa, phi, L - h)) / (
        2 * h
    )
    np.testing.assert_allclose(rot[:, 2], tangent, atol=1e-7)
    # axis of rotation is perpendicular to the bending plane
    axis = np.array([-np.sin(phi), np.cos(phi), 0.0])
    np.testing.assert_allclose(rot @ axis, axis, atol=1e-12)


def test_backbone_ends_and_spacing() -> None:
    pts = km.cc_backbone(0.02, 0.4, L, 30)
    assert pts.shape == (30, 3)
    np.testing.assert_allclose(pts[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(pts[-1], km.cc_tip_position(0.02, 0.4, L))
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    np.testing.assert_allclose(seg, seg[0])
    assert seg.sum() < L
    with pytest.raises(ValueError, match="n_points"):
        km.cc_backbone(0.0, 0.0, L, 1)


def test_series_branch_is_continuous() -> None:
    s = np.array([km._SERIES_LIMIT * (1 - 1e-13), km._SERIES_LIMIT * (1 + 1e-13)])
    for f in (km._d_sin_over, km._d_vers_over):
        a, b = f(s)
        assert abs(a - b) < 1e-13


# ----------------------------------------------------------- three chambers

chamber_config = st.tuples(st.floats(0.0, 0.02), phis, st.floats(60.0, 120.0))


@given(cfg=chamber_config)
def test_config_chamber_round_trip(cfg: tuple[float, float, float]) -> None:
    kappa, phi, length = cfg
    lengths = km.config_to_chamber_lengths(kappa, phi, length, D)
    k2, p2, l2 = km.chamber_lengths_to_config(lengths, D)
    assert np.isclose(l2, length)
    assert np.isclose(k2, kappa, atol=1e-12)
    if kappa * length > 1e-6:
        assert np.isclose(np.cos(p2 - phi), 1.0)
    np.testing.assert_allclose(km.config_to_chamber_lengths(k2, p2, l2, D), lengths, atol=1e-9)


@given(st.lists(st.floats(80.0, 100.0), min_size=3, max_size=3))
def test_matches_eq_3_16_and_3_19(lengths: list[float]) -> None:
    l1, l2, l3 = lengths
    kappa, phi, length = km.chamber_lengths_to_config(lengths, D)
    # delta of Eq. 3.19, written as 0.5*sum of squared differences (same value, no cancellation)
    delta = np.sqrt(0.5 * ((l1 - l2) ** 2 + (l2 - l3) ** 2 + (l3 - l1) ** 2))
    assert np.isclose(kappa * length, 2 * delta / (3 * D), atol=1e-9)
    if abs(l2 - l3) > 1e-6:
        tan_phi = np.sqrt(3) * (l2 + l3 - 2 * l1) / (3 * (l2 - l3))
        assert np.isclose(np.tan(phi), tan_phi, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(
        km.chamber_lengths_tip_position(lengths, D),
        km.cc_tip_position(kappa, phi, length),
        atol=1e-9,
    )


def test_equal_chambers_are_straight() -> None:
    assert km.chamber_lengths_to_config([90.0, 90.0, 90.0], D) == (0.0, 0.0, 90.0)
    np.testing.assert_allclose(km.chamber_lengths_tip_position([90.0] * 3, D), [0, 0, 90.0])
    with pytest.raises(ValueError, match="chamber_offset_mm"):
        km.chamber_lengths_to_config([90.0] * 3, 0.0)
    with pytest.raises(ValueError, match="lengths_mm"):
        km.chamber_lengths_tip_position([90.0] * 2, D)


@settings(max_examples=200)
@given(st.lists(st.floats(85.0, 100.0), min_size=3, max_size=3))
def test_chamber_jacobian_matches_finite_differences(lengths: list[float]) -> None:
    u = np.asarray(lengths)
    numeric = central_diff(lambda x: km.chamber_lengths_tip_position(x, D), u, 1e-5)
    np.testing.assert_allclose(km.chamber_lengths_jacobian(u, D), numeric, atol=2e-6)


@pytest.mark.parametrize("offset", [0.0, 1e-9, 1e-6, 1e-3])
def test_chamber_jacobian_near_and_at_straight(offset: float) -> None:
    u = np.array([90.0, 90.0 + offset, 90.0 - 0.5 * offset])
    numeric = central_diff(lambda x: km.chamber_lengths_tip_position(x, D), u, 1e-4)
    jac = km.chamber_lengths_jacobian(u, D)
    assert np.all(np.isfinite(jac))
    np.testing.assert_allclose(jac, numeric, atol=1e-6)
    assert np.linalg.matrix_rank(jac) == 3


# ------------------------------------------------------------------- tendon


@settings(max_examples=200)
@given(st.floats(0.0, 50.0), phis, st.floats(-3.0, 3.0))
def test_tendon_jacobian_matches_finite_differences(d: float, phi: float, dl: float) -> None:
    q = np.array([d, phi, dl])
    numeric = central_diff(lambda x: km.tendon_tip_position(x, L, 2.0), q, 1e-6)
    np.testing.assert_allclose(km.tendon_jacobian(q, L, 2.0), numeric, atol=1e-5)


def test_tendon_geometry() -> None:
    np.testing.assert_allclose(km.tendon_tip_position([5.0, 0.3, 0.0], L, 2.0), [0, 0, L + 5])
    q = np.array([5.0, 0.3, 2.0])
    expected = km.cc_tip_position(1.0 / L, 0.3, L) + [0, 0, 5.0]
    np.testing.assert_allclose(km.tendon_tip_position(q, L, 2.0), expected)
    # negative tendon difference bends the other way in the same plane
    mirrored = km.tendon_tip_position([5.0, 0.3, -2.0], L, 2.0)
    np.testing.assert_allclose(mirrored, expected * [-1, -1, 1])
    rot = km.tendon_tip_rotation(q, L, 2.0)
    np.testing.assert_allclose(rot[:, 2], km.cc_tip_rotation(1.0 / L, 0.3, L)[:, 2])
    with pytest.raises(ValueError, match="tendon_spacing_mm"):
        km.tendon_tip_position(q, L, 0.0)


# ---------------------------------------------------------------------- PCC


def eq_3_7(kappa: NDArray[np.float64], lengths: NDArray[np.float64]) -> tuple[float, float]:
    """Literal Eq. 3.7 (valid only for all kappa_i != 0)."""
    cum = np.cumsum(kappa * lengths)
    n = kappa.size
    x = sum(np.cos(cum[j]) * (1 / kappa[j + 1] - 1 / kappa[j]) for j in range(n - 1))
    z = sum(np.sin(cum[j]) * (1 / kappa[j] - 1 / kappa[j + 1]) for j in range(n - 1))
    x += 1 / kappa[0] - np.cos(cum[-1]) / kappa[-1]
    z += np.sin(cum[-1]) / kappa[-1]
    return float(x), float(z)


@given(st.floats(-0.03, 0.03), phis, st.integers(1, 6))
def test_pcc_equal_curvatures_is_cc(kappa: float, phi: float, n: int) -> None:
    lengths = np.full(n, L / n)
    np.testing.assert_allclose(
        km.pcc_tip_position(np.full(n, kappa), lengths, phi),
        km.cc_tip_position(kappa, phi, L),
        atol=1e-9,
    )
    assert np.isclose(km.pcc_tip_angle(np.full(n, kappa), lengths), kappa * L)


def test_pcc_zero_curvature_is_straight() -> None:
    np.testing.assert_allclose(km.pcc_tip_position(np.zeros(4), [10, 20, 5, 30], 0.5), [0, 0, 65])
    pts = km.pcc_backbone(np.zeros(3), [10, 20, 35], 0.5, 14)
    np.testing.assert_allclose(pts[:, :2], 0.0, atol=1e-15)
    np.testing.assert_allclose(pts[:, 2], np.linspace(0, 65, 14))


@given(st.lists(st.floats(0.005, 0.04), min_size=2, max_size=5))
def test_pcc_matches_eq_3_7_and_eq_3_3(kappas: list[float]) -> None:
    kappa = np.asarray(kappas) * np.where(np.arange(len(kappas)) % 2, -1, 1)
    lengths = np.linspace(10.0, 20.0, kappa.size)
    x_p, z = km.pcc_planar_tip(kappa, lengths)
    x_ref, z_ref = eq_3_7(kappa, lengths)
    assert np.isclose(x_p, x_ref, atol=1e-7) and np.isclose(z, z_ref, atol=1e-7)

    starts = np.concatenate([[0.0], np.cumsum(lengths)])

    def theta(s: float) -> float:  # Eq. 3.4
        i = min(int(np.searchsorted(starts, s, side="right")) - 1, kappa.size - 1)
        return float(np.sum(kappa[:i] * lengths[:i]) + kappa[i] * (s - starts[i]))

    pts = list(starts)
    x_int = quad(lambda s: np.sin(theta(s)), 0, starts[-1], points=pts[1:-1])[0]
    z_int = quad(lambda s: np.cos(theta(s)), 0, starts[-1], points=pts[1:-1])[0]
    assert np.isclose(x_p, x_int, atol=1e-7) and np.isclose(z, z_int, atol=1e-7)


def test_pcc_backbone_hits_joints_and_tip() -> None:
    kappa, lengths, phi = np.array([0.02, 0.0, -0.03]), np.array([20.0, 20.0, 20.0]), 1.1
    pts = km.pcc_backbone(kappa, lengths, phi, 61)
    assert pts.shape == (61, 3)
    np.testing.assert_allclose(pts[0], 0.0, atol=1e-15)
    np.testing.assert_allclose(pts[-1], km.pcc_tip_position(kappa, lengths, phi), atol=1e-12)
    np.testing.assert_allclose(pts[20], km.pcc_tip_position(kappa[:1], lengths[:1], phi))
    np.testing.assert_allclose(pts[40], km.pcc_tip_position(kappa[:2], lengths[:2], phi))
    with pytest.raises(ValueError, match="equal-length"):
        km.pcc_tip_position([0.1, 0.2], [10.0], 0.0)
