"""Constant-curvature (CC) and piecewise-constant-curvature (PCC) kinematics.

Thesis Chapter 3 (Eq. 3.1-3.21). Units: mm and rad. The base sits at the origin with the
straight backbone along +z; ``phi_rad`` is the angle of the bending plane x'-O-z about z.

Every arc is evaluated through the bend angle ``theta = kappa * length`` with the entire
functions ``sin(t)/t`` and ``(1 - cos(t))/t**2``, so nothing divides by the curvature and a
straight robot (kappa = 0) is an ordinary, smooth case.

Pure maths shared across layers, like the messages: the plants in ``devices.physics`` build
their bodies from it and the model-based controllers evaluate their own (possibly wrong) model
with it, and controllers may not import ``devices.physics``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

# Angular positions of the three chambers about z (Eq. 3.12: phi_i = beta_i - phi).
CHAMBER_ANGLES_RAD: tuple[float, float, float] = (np.pi / 2, 7 * np.pi / 6, 11 * np.pi / 6)
_SQRT3 = float(np.sqrt(3.0))
_SERIES_LIMIT = 1e-2  # below this theta**2 the Taylor series (error < 1e-15) is used


def _sin_over(s: FloatArray) -> FloatArray:
    """H(s) = sin(t)/t with s = t**2 (entire in s)."""
    t = np.sqrt(np.abs(s))
    return np.sinc(t / np.pi)


def _vers_over(s: FloatArray) -> FloatArray:
    """G(s) = (1 - cos t)/t**2 = 0.5*sinc(t/2)**2 with s = t**2 (entire in s)."""
    t = np.sqrt(np.abs(s))
    return 0.5 * np.sinc(t / (2 * np.pi)) ** 2


def _d_sin_over(s: FloatArray) -> FloatArray:
    """dH/ds = (t cos t - sin t)/(2 t**3); Taylor series near s = 0."""
    s = np.asarray(s, dtype=float)
    small = s < _SERIES_LIMIT
    t = np.sqrt(np.where(small, 1.0, s))
    exact = (t * np.cos(t) - np.sin(t)) / (2 * t**3)
    series = -1 / 6 + s / 60 - s**2 / 1680 + s**3 / 90720
    return np.where(small, series, exact)


def _d_vers_over(s: FloatArray) -> FloatArray:
    """dG/ds = (t sin t - 2(1 - cos t))/(2 t**4); Taylor series near s = 0."""
    s = np.asarray(s, dtype=float)
    small = s < _SERIES_LIMIT
    t = np.sqrt(np.where(small, 1.0, s))
    exact = (t * np.sin(t) - 2 * (1 - np.cos(t))) / (2 * t**4)
    series = -1 / 24 + s / 360 - s**2 / 13440 + s**3 / 907200
    return np.where(small, series, exact)


def _planar_arc(theta: ArrayLike, length: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """In-plane arc end point (x', z) in mm, Eq. 3.1 with r = l/theta, signed theta."""
    theta = np.asarray(theta, dtype=float)
    length = np.asarray(length, dtype=float)
    s = theta**2
    return length * theta * _vers_over(s), length * _sin_over(s)


def _rot_z(angle: float) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(angle: float) -> FloatArray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


# --------------------------------------------------------------------------- CC arc


def _sin_over_f(s: float) -> float:
    """H(s) = sin(t)/t with s = t**2, for one float (series near 0)."""
    if s < _SERIES_LIMIT:
        return 1.0 - s / 6.0 + s * s / 120.0 - s * s * s / 5040.0
    t = math.sqrt(s)
    return math.sin(t) / t


def _vers_over_f(s: float) -> float:
    """G(s) = (1 - cos t)/t**2 with s = t**2, for one float (cancellation-free)."""
    if s < _SERIES_LIMIT:
        return 0.5 - s / 24.0 + s * s / 720.0 - s * s * s / 40320.0
    t = math.sqrt(s)
    h = math.sin(0.5 * t) / t
    return 2.0 * h * h


_GRIDS: dict[int, FloatArray] = {}


def _unit_grid(n_points: int) -> FloatArray:
    """Arc-length fractions linspace(0, 1, n) (cached per n)."""
    grid = _GRIDS.get(n_points)
    if grid is None:
        grid = _GRIDS[n_points] = np.linspace(0.0, 1.0, n_points)
    return grid


def cc_tip_position(curvature_per_mm: float, phi_rad: float, length_mm: float) -> FloatArray:
    """Tip position (3,) mm of a CC arc, Eq. 3.1-3.2 with r = 1/kappa, theta = kappa*l.

    Robust as kappa -> 0 (straight arc gives [0, 0, l]); a negative curvature bends
    towards -x' in the bending plane.
    """
    x_p, z = _planar_arc(curvature_per_mm * length_mm, length_mm)
    return np.array([x_p * np.cos(phi_rad), x_p * np.sin(phi_rad), z], dtype=float)


def cc_tip_rotation(curvature_per_mm: float, phi_rad: float, length_mm: float) -> FloatArray:
    """Tip frame (3,3) of a CC arc: R = Rz(phi) Ry(theta) Rz(-phi), theta = kappa*l.

    This is the torsion-free arc frame: rotation by theta about the axis
    [-sin phi, cos phi, 0], perpendicular to the bending plane; column 3 is the tip tangent.
    """
    theta = float(curvature_per_mm) * float(length_mm)
    c, s = math.cos(phi_rad), math.sin(phi_rad)
    ct, st = math.cos(theta), math.sin(theta)
    cs = c * s * (ct - 1.0)
    return np.array([[c * c * ct + s * s, cs, c * st],
                     [cs, s * s * ct + c * c, s * st],
                     [-c * st, -s * st, ct]])


def cc_backbone(
    curvature_per_mm: float, phi_rad: float, length_mm: float, n_points: int
) -> FloatArray:
    """Backbone points (n_points, 3) mm, evenly spaced in arc length from base to tip."""
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    s = _unit_grid(n_points) * length_mm
    theta = curvature_per_mm * s
    half = 0.5 * theta
    chord = s * np.sinc(half / np.pi)  # chord length of the arc up to s
    out = np.empty((n_points, 3))
    x_p = chord * np.sin(half)
    out[:, 0] = x_p * math.cos(phi_rad)
    out[:, 1] = x_p * math.sin(phi_rad)
    out[:, 2] = chord * np.cos(half)
    return out


# ------------------------------------------------------- three-chamber (Eq. 3.11-3.21)


def _check_offset(chamber_offset_mm: float) -> None:
    if not chamber_offset_mm > 0:
        raise ValueError(f"chamber_offset_mm must be > 0, got {chamber_offset_mm}")


def _bend_vector(lengths_mm: ArrayLike, d: float) -> tuple[float, float, float]:
    """(theta cos phi, theta sin phi, l) from chamber lengths; linear in u (Eq. 3.15-3.16)."""
    if isinstance(lengths_mm, list | tuple) and len(lengths_mm) == 3:
        l1, l2, l3 = (float(v) for v in lengths_mm)
    else:
        lengths = np.asarray(lengths_mm, dtype=float)
        if lengths.shape != (3,):
            raise ValueError(f"lengths_mm must have shape (3,), got {lengths.shape}")
        l1, l2, l3 = lengths.tolist()
    a = (l2 - l3) / (_SQRT3 * d)
    b = (l2 + l3 - 2 * l1) / (3 * d)
    return a, b, (l1 + l2 + l3) / 3.0


def chamber_lengths_to_config(
    lengths_mm: ArrayLike, chamber_offset_mm: float
) -> tuple[float, float, float]:
    """Chamber lengths (3,) mm -> (curvature_per_mm, phi_rad, length_mm), Eq. 3.15-3.19.

    l = mean(l_i) (3.15), phi = atan2 form of Eq. 3.16 (quadrant-correct),
    theta = 2*delta/(3d) (3.19). Equal lengths (delta = 0) give curvature 0 and phi 0.
    """
    _check_offset(chamber_offset_mm)
    a, b, length = _bend_vector(lengths_mm, chamber_offset_mm)
    theta = math.hypot(a, b)
    phi = math.atan2(b, a) if theta > 0 else 0.0
    return theta / length, phi, length


def config_to_chamber_lengths(
    curvature_per_mm: float, phi_rad: float, length_mm: float, chamber_offset_mm: float
) -> FloatArray:
    """Chamber lengths (3,) mm for a CC arc: l_i = l - theta d cos(phi_i), Eq. 3.12, 3.14."""
    _check_offset(chamber_offset_mm)
    theta = curvature_per_mm * length_mm
    cos_phi_i = np.cos(np.asarray(CHAMBER_ANGLES_RAD) - phi_rad)
    return length_mm - theta * chamber_offset_mm * cos_phi_i


def chamber_lengths_tip_position(lengths_mm: ArrayLike, chamber_offset_mm: float) -> FloatArray:
    """Tip position (3,) mm from chamber lengths (3,) mm: Eq. 3.19 substituted into Eq. 3.2."""
    _check_offset(chamber_offset_mm)
    a, b, length = _bend_vector(lengths_mm, chamber_offset_mm)
    s = a * a + b * b
    g = _vers_over_f(s)
    return np.array([length * a * g, length * b * g, length * _sin_over_f(s)])


def chamber_lengths_jacobian(lengths_mm: ArrayLike, chamber_offset_mm: float) -> FloatArray:
    """Analytic Jacobian dp/du (3,3) mm/mm, Eq. 3.20-3.21, u = chamber lengths.

    Chain rule through (a, b, l) = (theta cos phi, theta sin phi, l), which are linear in u,
    and p = [l a G, l b G, l H] with G, H entire in theta**2. The result is therefore exact
    and smooth everywhere, including the straight configuration (no phi singularity);
    there it equals the limit from any bending direction.
    """
    _check_offset(chamber_offset_mm)
    d = chamber_offset_mm
    a, b, length = _bend_vector(lengths_mm, d)
    s = np.asarray(a * a + b * b)
    g, h = float(_vers_over(s)), float(_sin_over(s))
    dg, dh = float(_d_vers_over(s)), float(_d_sin_over(s))
    dp_dabl = np.array(
        [
            [length * (g + 2 * a * a * dg), length * 2 * a * b * dg, a * g],
            [length * 2 * a * b * dg, length * (g + 2 * b * b * dg), b * g],
            [length * 2 * a * dh, length * 2 * b * dh, h],
        ]
    )
    dabl_du = np.array(
        [
            [0.0, 1.0 / (_SQRT3 * d), -1.0 / (_SQRT3 * d)],
            [-2.0 / (3 * d), 1.0 / (3 * d), 1.0 / (3 * d)],
            [1.0 / 3, 1.0 / 3, 1.0 / 3],
        ]
    )
    return dp_dabl @ dabl_du


# ------------------------------------------------- two-tendon planar (Sec. 3.2.2.1)


def _tendon_theta(q: ArrayLike, tendon_spacing_mm: float) -> tuple[float, float, float]:
    q = np.asarray(q, dtype=float)
    if q.shape != (3,):
        raise ValueError(
            f"q must have shape (3,) [insertion_mm, rotation_rad, tendon_mm], got {q.shape}"
        )
    if not tendon_spacing_mm > 0:
        raise ValueError(f"tendon_spacing_mm must be > 0, got {tendon_spacing_mm}")
    insertion, phi, tendon_diff = q
    return float(insertion), float(phi), float(tendon_diff / tendon_spacing_mm)


def tendon_tip_position(q: ArrayLike, length_mm: float, tendon_spacing_mm: float) -> FloatArray:
    """Tip position (3,) mm of the 2-tendon robot, q = [insertion_mm, rotation_rad, tendon_mm].

    Signed bend angle theta = dL/dR (Eq. 3.9) in the x'-z plane rotated by phi; the base is
    inserted by d along z. Positive dL bends towards +x'.
    """
    insertion, phi, theta = _tendon_theta(q, tendon_spacing_mm)
    x_p, z = _planar_arc(theta, length_mm)
    return np.array([x_p * np.cos(phi), x_p * np.sin(phi), insertion + z], dtype=float)


def tendon_tip_rotation(q: ArrayLike, length_mm: float, tendon_spacing_mm: float) -> FloatArray:
    """Tip frame (3,3) of the 2-tendon robot: Rz(phi) Ry(theta).

    The whole body is physically rotated by phi, so (unlike cc_tip_rotation) the frame
    carries that twist.
    """
    _, phi, theta = _tendon_theta(q, tendon_spacing_mm)
    return _rot_z(phi) @ _rot_y(theta)


def tendon_jacobian(q: ArrayLike, length_mm: float, tendon_spacing_mm: float) -> FloatArray:
    """Analytic Jacobian dp/dq (3,3), columns [mm/mm, mm/rad, mm/mm], Eq. 3.20 for Eq. 3.9.

    Exact for all q. When straight (dL = 0) the rotation column is zero (rotating a
    straight robot does not move the tip); a pseudo-inverse (Eq. 3.22) handles that.
    """
    _, phi, theta = _tendon_theta(q, tendon_spacing_mm)
    s = np.asarray(theta * theta)
    g, dg, dh = float(_vers_over(s)), float(_d_vers_over(s)), float(_d_sin_over(s))
    x_p = length_mm * theta * g
    dxp_dtheta = length_mm * (g + 2 * theta * theta * dg)
    dz_dtheta = length_mm * 2 * theta * dh
    c, sn = np.cos(phi), np.sin(phi)
    inv_dr = 1.0 / tendon_spacing_mm
    return np.array(
        [
            [0.0, -x_p * sn, dxp_dtheta * c * inv_dr],
            [0.0, x_p * c, dxp_dtheta * sn * inv_dr],
            [1.0, 0.0, dz_dtheta * inv_dr],
        ]
    )


# ----------------------------------------------------------- PCC planar (Eq. 3.3-3.8)


def _pcc_segments(
    curvatures_per_mm: ArrayLike, segment_lengths_mm: ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Per-segment start angle, start point (x', z) and curvature/length arrays."""
    kappa = np.atleast_1d(np.asarray(curvatures_per_mm, dtype=float))
    lengths = np.atleast_1d(np.asarray(segment_lengths_mm, dtype=float))
    if kappa.ndim != 1 or kappa.shape != lengths.shape or kappa.size == 0:
        raise ValueError(
            "curvatures_per_mm and segment_lengths_mm must be equal-length 1-D arrays, "
            f"got {kappa.shape} and {lengths.shape}"
        )
    if np.any(lengths < 0):
        raise ValueError("segment_lengths_mm must be >= 0")
    theta_seg = kappa * lengths
    theta_start = np.concatenate([[0.0], np.cumsum(theta_seg)[:-1]])  # Eq. 3.4
    cx, cz = _planar_arc(theta_seg, lengths)  # local chord of each segment
    dx = np.cos(theta_start) * cx + np.sin(theta_start) * cz
    dz = -np.sin(theta_start) * cx + np.cos(theta_start) * cz
    x0 = np.concatenate([[0.0], np.cumsum(dx)[:-1]])
    z0 = np.concatenate([[0.0], np.cumsum(dz)[:-1]])
    return theta_start, x0, z0, kappa, lengths


def pcc_planar_tip(
    curvatures_per_mm: ArrayLike, segment_lengths_mm: ArrayLike
) -> tuple[float, float]:
    """Tip (x', z) mm in the bending plane of n PCC segments (n,), Eq. 3.3-3.7.

    Sums rotated per-segment chord vectors, which equals Eq. 3.7 but stays finite for
    kappa_i -> 0 (Eq. 3.7 divides by each kappa_i).
    """
    theta0, x0, z0, kappa, lengths = _pcc_segments(curvatures_per_mm, segment_lengths_mm)
    cx, cz = _planar_arc(kappa[-1] * lengths[-1], lengths[-1])
    t = theta0[-1]
    x_p = x0[-1] + np.cos(t) * cx + np.sin(t) * cz
    z = z0[-1] - np.sin(t) * cx + np.cos(t) * cz
    return float(x_p), float(z)


def pcc_tip_angle(curvatures_per_mm: ArrayLike, segment_lengths_mm: ArrayLike) -> float:
    """Tip bend angle rad from z in the bending plane: sum(kappa_i l_i) (Eq. 3.4, 3.10)."""
    _, _, _, kappa, lengths = _pcc_segments(curvatures_per_mm, segment_lengths_mm)
    return float(np.sum(kappa * lengths))


def pcc_tip_position(
    curvatures_per_mm: ArrayLike, segment_lengths_mm: ArrayLike, phi_rad: float
) -> FloatArray:
    """Tip position (3,) mm of a PCC backbone in the plane rotated by phi, Eq. 3.8."""
    x_p, z = pcc_planar_tip(curvatures_per_mm, segment_lengths_mm)
    return np.array([x_p * np.cos(phi_rad), x_p * np.sin(phi_rad), z])


def pcc_backbone(
    curvatures_per_mm: ArrayLike,
    segment_lengths_mm: ArrayLike,
    phi_rad: float,
    n_points: int = 50,
) -> FloatArray:
    """Backbone points (n_points, 3) mm, evenly spaced in total arc length, Eq. 3.3-3.8."""
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    theta0, x0, z0, kappa, lengths = _pcc_segments(curvatures_per_mm, segment_lengths_mm)
    starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])  # a_i of Eq. 3.6
    s = np.linspace(0.0, float(np.sum(lengths)), n_points)
    idx = np.clip(np.searchsorted(starts, s, side="right") - 1, 0, kappa.size - 1)
    local = np.clip(s - starts[idx], 0.0, lengths[idx])
    cx, cz = _planar_arc(kappa[idx] * local, local)
    t = theta0[idx]
    x_p = x0[idx] + np.cos(t) * cx + np.sin(t) * cz
    z = z0[idx] - np.sin(t) * cx + np.cos(t) * cz
    return np.column_stack([x_p * np.cos(phi_rad), x_p * np.sin(phi_rad), z])
