"""Quasi-static discretised soft rod: PCC segments in 3D with bending and torsion under load.

The body of the realistic soft robot (thesis §4.3.1, §6.3.1, §6.6). The backbone is n segments,
each of constant body-frame curvature/twist ``q_j = (kx, ky, tau)`` (1/mm) over length h; a
segment is the exact SE(3) exponential of that twist, so the shape is piecewise constant
curvature (Eq. 3.3-3.8 generalised to 3D with torsion). The free shape ``q0`` comes from the
chamber lengths (the CC arc of Eq. 3.15-3.19 plus a small fibre-induced twist); loads —
distributed weight, a tip mass, an external tip force, any gravity direction — bend and twist it.

Equilibrium (Kirchhoff rod, collocated at segment midpoints c_j):

    K (q_j - q0_j) = R_j^T  sum_{loads k distal to c_j} (x_k - c_j) x F_k,   K = diag(EI, EI, GJ)

solved by damped Newton. The residual is exact; the Jacobian treats each segment's perturbation
as a rotation about its midpoint (accurate to O(segment angle^2)), so iterations converge fast,
and warm-starting from the previous solution usually needs 1-2 of them. Zero load gives back q0
exactly, i.e. the CC arc. Units: mm, N, N mm, g, m/s^2, rad.

The hot path (chain of frames, residual, quasi-Newton loop, predictor, backbone) runs compiled
(``soft_rod_kernels``, numba); the numpy code here is its reference (``solve(reference=True)``,
``_frames_numpy``, ``_sampled_numpy``), which tests compare it with to round-off. The Jacobian
(needed only when Broyden updates stall) stays numpy.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray

from devices.physics import soft_rod_kernels as _kernels
from hil.errors import HilError

FloatArray = NDArray[np.float64]
_EZ = np.array([0.0, 0.0, 1.0])


class RodSolveError(HilError):
    """The static solve did not converge (load far beyond what the rod can carry)."""


@dataclass(frozen=True)
class RodParams:
    """Material, cross-section and mass of the silicone body (Ø13 mm, Ecoflex-class)."""

    n_segments: int = 10
    """PCC segments of the true body (the controllers' model has one)."""
    youngs_modulus_mpa: float = 0.3
    """Effective Young's modulus E (MPa = N/mm^2) of the reinforced body.

    Ecoflex 00-50 alone is ~0.08-0.1 MPa, but the Kevlar-wound chambers, the camera cable in the
    central cavity and the tip fixture stiffen the body; 0.3 MPa is the value for which the
    20 g robot of §4.3.1 (Ø13 x 67 mm, tip cap 12 g) hanging at full stroke of one chamber
    still bends 98°, as the thesis reports (> 90°; ~100° in §6.3.1). Chosen from those figures,
    not tuned to any tracking result.
    """
    poisson_ratio: float = 0.5
    """Silicone is incompressible: G = E / (2 (1 + nu)) = E/3."""
    outer_diameter_mm: float = 13.0
    """Body diameter (mm): 13 (ch. 4) or 19 (ch. 6)."""
    chamber_diameter_mm: float = 3.0
    """Bore of each of the three chambers (mm) (hollow in the cross-section)."""
    cavity_diameter_mm: float = 2.0
    """Central cable cavity (mm)."""
    density_g_mm3: float = 1.07e-3
    """Silicone density (g/mm^3); Ecoflex 00-50 is 1.07 g/cm^3."""
    tip_mass_g: float = 12.0
    """Tip cap + camera + LED module (g): 20 g robot minus ~8 g of 67 mm silicone body."""
    twist_rad_per_mm: float = 1.0e-3
    """Free twist per mm of summed chamber elongation (rad/mm): helical Kevlar winding turns the
    body as chambers extend; ~2.6° at full stroke (thesis: twist < 5°)."""
    tolerance_per_mm: float = 1e-7
    """Newton stops when the curvature update is below this (1/mm)."""
    max_iterations: int = 40
    """Newton iterations per solve (before load continuation is tried)."""

    def __post_init__(self) -> None:
        if self.n_segments < 1:
            raise ValueError(f"n_segments must be >= 1, got {self.n_segments}")
        for name in ("youngs_modulus_mpa", "outer_diameter_mm", "density_g_mm3",
                     "tolerance_per_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("chamber_diameter_mm", "cavity_diameter_mm", "tip_mass_g"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0 <= self.poisson_ratio <= 0.5:
            raise ValueError(f"poisson_ratio must be in [0, 0.5], got {self.poisson_ratio}")
        if self.max_iterations < 1:
            raise ValueError(f"max_iterations must be >= 1, got {self.max_iterations}")

    def section(self, chamber_offset_mm: float) -> tuple[float, float, float]:
        """(EI N mm^2, GJ N mm^2, linear density g/mm) of the hollow cross-section."""
        r_o, r_c, r_v = (self.outer_diameter_mm / 2, self.chamber_diameter_mm / 2,
                         self.cavity_diameter_mm / 2)
        area_c = math.pi * r_c**2
        # three chambers at 120°: sum of d^2 cos^2 = 3 d^2 / 2 (parallel-axis theorem)
        inertia = (math.pi * (r_o**4 - r_v**4) / 4
                   - 3 * (math.pi * r_c**4 / 4) - area_c * 1.5 * chamber_offset_mm**2)
        if inertia <= 0 or r_o <= max(r_v, chamber_offset_mm + r_c):
            raise ValueError("rod cross-section is not valid: chambers/cavity do not fit in "
                             f"outer_diameter_mm = {self.outer_diameter_mm}")
        area = math.pi * (r_o**2 - r_v**2) - 3 * area_c
        e = self.youngs_modulus_mpa
        g = e / (2 * (1 + self.poisson_ratio))
        return e * inertia, g * 2 * inertia, self.density_g_mm3 * area


@dataclass(frozen=True)
class RodLoad:
    """External loads: gravity (m/s^2), extra tip mass (g), tip force (N), all in the base frame."""

    gravity_m_s2: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tip_mass_g: float = 0.0
    tip_force_n: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True, eq=False)
class RodSolution:
    """Equilibrium shape: per-segment curvature q (n,3) 1/mm, midpoints (n,3) mm, tip pose."""

    q: FloatArray
    midpoints_mm: FloatArray
    tip_mm: FloatArray
    tip_rotation: FloatArray
    segment_length_mm: float
    iterations: int
    inverse_jacobian: FloatArray | None = None
    """Last (Broyden-updated) inverse Jacobian (3n,3n), reused by the next warm start."""
    free_q: FloatArray | None = None
    """The free curvature (n,3) this solution was computed for (for the predictor)."""
    inputs: tuple[Any, ...] = ()
    """(params, length, offset, load) it was solved for: an unchanged repeat reuses it."""
    end_frames: FloatArray | None = None
    """Frames (n,3,3) at the segment ends (kept from the solve: the backbone reuses them)."""
    ends_mm: FloatArray | None = None
    """Segment end points (n,3) mm."""
    chain: FloatArray | None = None
    """Homogeneous frames (n+1,4,4) at the base and the segment ends (for the backbone)."""


# --------------------------------------------------------------------------- kinematics


def _coefficients(theta: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A = sin t/t, B = (1-cos t)/t^2, C = (t - sin t)/t^3 (entire; series below t = 1e-2)."""
    t2 = theta * theta
    ts = np.maximum(theta, 1e-2)
    sn, cs = np.sin(ts), np.cos(ts)
    a, b, c = sn / ts, (1 - cs) / ts**2, (ts - sn) / ts**3
    small = theta < 1e-2
    if small.any():
        a = np.where(small, 1 - t2 / 6 + t2 * t2 / 120, a)
        b = np.where(small, 0.5 - t2 / 24 + t2 * t2 / 720, b)
        c = np.where(small, 1 / 6 - t2 / 120 + t2 * t2 / 5040, c)
    return a, b, c


def _skew(v: FloatArray) -> FloatArray:
    """[v]x for v (..., 3) -> (..., 3, 3)."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack([np.stack([z, -w, y], -1), np.stack([w, z, -x], -1),
                     np.stack([-y, x, z], -1)], -2)


# [u]x = u @ _SKEW_BASIS reshaped to (3,3): the Levi-Civita map
_SKEW_BASIS = np.array([[0, 0, 0, 0, 0, -1, 0, 1, 0], [0, 0, 1, 0, 0, 0, -1, 0, 0],
                        [0, -1, 0, 1, 0, 0, 0, 0, 0]], dtype=float)


def segment_transforms(q: FloatArray, length_mm: float) -> tuple[FloatArray, FloatArray]:
    """SE(3) exponential of body twists (q (n,3), e_z) over ``length_mm``: R (n,3,3), p (n,3).

    Rodrigues: R = I + A [u]x + B [u]x^2, p = s (e_z + B [u]x e_z + C [u]x^2 e_z), u = q s,
    with [u]x^2 = u u^T - |u|^2 I.
    """
    h = _homogeneous(q, length_mm)
    return h[:, :3, :3], h[:, :3, 3]


def _homogeneous(q: FloatArray, length_mm: float) -> FloatArray:
    """Segment transforms as homogeneous matrices (n,4,4) (see segment_transforms)."""
    out = _exp_flat(q, False, length_mm)
    out[:, 3:12:4] *= length_mm
    return out.reshape(q.shape[0], 4, 4)


def _exp_flat(u: FloatArray, position_only: bool, scale: float = 1.0) -> FloatArray:
    """Exponentials of twists ``u * scale`` (m,3) as flat 4x4 (m,16) or their positions (m,3),
    per unit length.

    Every entry is a quadratic form w^T Q_o(theta^2) w in w = (1, u), and A, B, C are power
    series in theta^2 = |u|^2, so a whole batch is three matrix products with constant maps
    (a handful of numpy calls for any m). Beyond theta = 1 the closed form of A, B, C is used.
    """
    m = u.shape[0]
    w = np.empty((m, 4))  # (1, u * scale), built in place
    w[:, 0] = 1.0
    np.multiply(u, scale, out=w[:, 1:])
    t2 = (w * w) @ _T2_PICK
    if m and _MAX(t2) > 1.0:
        a, b, c = _coefficients(np.sqrt(t2))
        coef = np.stack([np.ones_like(a), a, b, c], -1)
        maps = _Q_CLOSED
    else:
        coef = np.power(t2[:, None], _SERIES_POWERS)
        maps = _Q_SERIES
    q_map = maps[1] if position_only else maps[0]
    cols = q_map.shape[1] // 16
    wr = w[:, None, :]
    half = (wr @ (coef @ q_map).reshape(m, 4, 4 * cols)).reshape(m, 4, cols)
    return (wr @ half).reshape(m, cols)


def _series_table(n_terms: int) -> FloatArray:
    """(n_terms, 4): coefficients of theta^(2k) in 1, A, B, C."""
    out = np.zeros((n_terms, 4))
    out[0, 0] = 1.0
    for k in range(n_terms):
        sign = -1.0 if k % 2 else 1.0
        out[k, 1:] = [sign / math.factorial(2 * k + j) for j in (1, 2, 3)]
    return out


_N_TERMS = 10  # theta <= 1: the first term left out is theta^20 / 21! < 2e-20
_SERIES = _series_table(_N_TERMS)
_SERIES_POWERS = np.arange(_N_TERMS, dtype=float)
_T2_PICK = np.array([0.0, 1.0, 1.0, 1.0])  # |u|^2 from w * w, w = (1, u)
_MAX = np.maximum.reduce  # ndarray.max without its Python wrapper (hot path)


def _h_map() -> FloatArray:
    """(64, 16) map from the features w_a w_b k_c (index 16a + 4b + c) to the flat 4x4
    transform (positions per unit length): R = I + A [u]x + B (u u^T - |u|^2 I),
    p = e_z + B [u]x e_z + C (u u_z - |u|^2 e_z)."""
    m = np.zeros((4, 4, 4, 16))
    for r in range(3):
        m[0, 0, 0, 4 * r + r] = 1.0
        for c in range(3):
            for i in range(3):
                m[0, 1 + i, 1, 4 * r + c] += _SKEW_BASIS[i, 3 * r + c]      # A [u]x
            m[1 + r, 1 + c, 2, 4 * r + c] += 1.0                            # B u u^T
        for i in range(3):
            m[1 + i, 1 + i, 2, 4 * r + r] -= 1.0                            # -B |u|^2 I
            m[0, 1 + i, 2, 4 * r + 3] += _SKEW_BASIS[i, 3 * r + 2]          # B [u]x e_z
        m[1 + r, 3, 3, 4 * r + 3] += 1.0                                    # C u u_z
    m[0, 0, 0, 11] += 1.0                                                   # e_z
    for i in range(3):
        m[1 + i, 1 + i, 3, 11] -= 1.0                                       # -C |u|^2 e_z
    m[0, 0, 0, 15] = 1.0
    return m.reshape(64, 16)


def _quadratic_maps(coef_map: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(K, 4*4*16) and (K, 4*4*3) maps Q[k, a, b, o] of ``_exp_flat`` (all entries, positions)
    from the feature map (64,16) and the table (K,4) of (1, A, B, C) per coefficient k."""
    h4 = _h_map().reshape(4, 4, 4, 16)  # [a, b, c, o]
    q = np.einsum("kc,abco->kabo", coef_map, h4)
    return (q.reshape(coef_map.shape[0], -1).copy(),
            q[..., 3:12:4].reshape(coef_map.shape[0], -1).copy())


_Q_SERIES = _quadratic_maps(_SERIES)
_Q_CLOSED = _quadratic_maps(np.eye(4))


def _scan(out: FloatArray) -> None:
    """Running products T_0 T_1 ... T_k of homogeneous transforms (m,4,4), in place
    (log-depth scan)."""
    shift = 1
    m = out.shape[0]
    while shift < m:
        out[shift:] = out[:-shift] @ out[shift:]
        shift *= 2


_I4 = np.eye(4)


def _chain(q: FloatArray, segment_length_mm: float, reference: bool = False
           ) -> tuple[FloatArray, FloatArray]:
    """(starts (n+1,4,4): base, end_0, ..., end_{n-1} = tip; midpoints (n,4,4))."""
    n = q.shape[0]
    frames = (_frames_numpy if reference else _frames)(q, segment_length_mm)
    return frames[:n + 1], frames[n + 1:]


def _frames(q: FloatArray, segment_length_mm: float) -> FloatArray:
    """One (2n+1,4,4) buffer: base, end_0, ..., end_{n-1} = tip, then the n midpoint frames
    (so the tip and the midpoints are adjacent, rows n..2n, for the moment map); compiled."""
    q = np.ascontiguousarray(q, dtype=float)
    frames = np.empty((2 * q.shape[0] + 1, 4, 4))
    _kernels.frames_into(frames, q, float(segment_length_mm))
    return frames


def _frames_numpy(q: FloatArray, segment_length_mm: float) -> FloatArray:
    """``_frames`` in numpy (the reference of the compiled kernel)."""
    n = q.shape[0]
    half = _homogeneous(q, segment_length_mm / 2)
    frames = np.empty((2 * n + 1, 4, 4))
    frames[0] = _I4
    ends = frames[1:n + 1]
    np.matmul(half, half, out=ends)  # exp(x h) = exp(x h/2)^2 for a constant twist
    _scan(ends)
    np.matmul(frames[:n], half, out=frames[n + 1:])
    return frames


def forward(q: FloatArray, segment_length_mm: float
            ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Midpoint frames R (n,3,3), midpoints c (n,3), tip position (3,), tip frame (3,3)."""
    chain, mids = _chain(q, segment_length_mm)
    tip = chain[-1]
    return mids[:, :3, :3], mids[:, :3, 3], tip[:3, 3].copy(), tip[:3, :3].copy()


def backbone(q: FloatArray, segment_length_mm: float, n_points: int) -> FloatArray:
    """Backbone points (n_points, 3) mm evenly spaced in arc length, base to tip."""
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    return _sampled(q, segment_length_mm, n_points, _chain(q, segment_length_mm)[0])


def solution_backbone(sol: RodSolution, n_points: int) -> FloatArray:
    """``backbone`` of a solution, reusing the segment frames of its solve."""
    if n_points < 2:
        raise ValueError(f"n_points must be >= 2, got {n_points}")
    if sol.chain is None:
        return backbone(sol.q, sol.segment_length_mm, n_points)
    return _sampled(sol.q, sol.segment_length_mm, n_points, sol.chain)


_PLANS: dict[tuple[int, int], tuple[NDArray[np.intp], FloatArray]] = {}


def _plan(n: int, n_points: int) -> tuple[NDArray[np.intp], FloatArray]:
    """(segment index, fraction into it) of each of ``n_points`` points: independent of h."""
    plan = _PLANS.get((n, n_points))
    if plan is None:
        s = np.linspace(0.0, float(n), n_points)
        idx = np.minimum(s.astype(np.intp), n - 1)
        plan = _PLANS[(n, n_points)] = (idx, s - idx)
    return plan


def _sampled(q: FloatArray, h: float, n_points: int, chain: FloatArray) -> FloatArray:
    """Points evenly spaced in arc length from the segment start frames ``chain`` (>=n,4,4);
    compiled."""
    idx, frac = _plan(q.shape[0], n_points)
    return _kernels.sample_backbone(np.ascontiguousarray(q, dtype=float), float(h), idx, frac,
                                    np.ascontiguousarray(chain, dtype=float))


def _sampled_numpy(q: FloatArray, h: float, n_points: int, chain: FloatArray) -> FloatArray:
    """``_sampled`` in numpy (the reference of the compiled kernel)."""
    idx, frac = _plan(q.shape[0], n_points)
    pos = np.concatenate((_unit_positions(q[idx], frac * h), np.ones((n_points, 1))), axis=1)
    return (chain[idx, :3] @ pos[:, :, None])[:, :, 0]


def _unit_positions(q: FloatArray, length: FloatArray) -> FloatArray:
    """Position (m,3) after arc length ``length`` (m,) of twist q (m,3) (per-row lengths)."""
    return _exp_flat(q * length[:, None], True) * length[:, None]


# ----------------------------------------------------------------------------- statics


def _loads(n: int, h: float, rho: float, tip_mass_g: float, load: RodLoad
           ) -> tuple[FloatArray, FloatArray]:
    """Point forces (N): one per segment midpoint (n,3) and the tip (3,)."""
    g = [v * 1e-3 for v in load.gravity_m_s2]  # N per g
    seg = np.empty((n, 3))
    seg[:] = [rho * h * v for v in g]
    mass = tip_mass_g + load.tip_mass_g
    tip = np.array([mass * v + f for v, f in zip(g, load.tip_force_n, strict=True)])
    return seg, tip


def _uniform_forces(h: float, rho: float, tip_mass_g: float, load: RodLoad) -> FloatArray:
    """(6,) N: the weight of each segment (as every row of ``_loads``), then the tip force."""
    gx, gy, gz = (v * 1e-3 for v in load.gravity_m_s2)  # N per g
    fx, fy, fz = load.tip_force_n
    mass, w = tip_mass_g + load.tip_mass_g, rho * h
    return np.array((w * gx, w * gy, w * gz, mass * gx + fx, mass * gy + fy, mass * gz + fz))


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """Row-wise cross product of (m,3) arrays (faster than np.cross for small m)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


class _SuffixMasks(dict):  # n -> (n, n+1) matrix U with U[j, k] = 1 for k > j
    def __missing__(self, n: int) -> FloatArray:
        self[n] = np.triu(np.ones((n, n + 1)), k=1)
        return self[n]


_SUFFIX = _SuffixMasks()


def _moments(mids: FloatArray, tip: FloatArray, f_seg: FloatArray, f_tip: FloatArray
             ) -> FloatArray:
    """World moments M (n,3) about each midpoint c_j of the loads strictly distal to it."""
    n = mids.shape[0]
    pts = np.concatenate([mids, tip[None]])
    forces = np.concatenate([f_seg, f_tip[None]])
    upper = _SUFFIX[n]
    return upper @ _cross(pts, forces) - _cross(mids, upper @ forces)


def _moment_map(f_seg: FloatArray, f_tip: FloatArray, tip_first: bool = False) -> FloatArray:
    """(3n, 3n+3) matrix L with M.ravel() = L @ [c_0, ..., c_{n-1}, tip].ravel() (``_moments``
    for these fixed forces: M_j = sum_{k>j} x_k x F_k - c_j x sum_{k>j} F_k); with
    ``tip_first`` its columns are for [tip, c_0, ..., c_{n-1}] (the order of ``_frames``)."""
    n = f_seg.shape[0]
    basis = _MOMENT_BASIS[n]
    if (f_seg == f_seg[0]).all():  # uniform weight (as _loads makes): 6 force components
        return (np.concatenate((f_seg[0], f_tip)) @ basis[3 if tip_first else 1]).reshape(
            3 * n, 3 * (n + 1))
    forces = np.concatenate([f_seg, f_tip[None]]).ravel()
    return (forces @ basis[2 if tip_first else 0]).reshape(3 * n, 3 * (n + 1))


class _MomentBasis(dict):
    """n -> (basis (3(n+1), 3n * 3(n+1)), the same for uniform segment forces (6, ...), then
    both with the tip's columns first): ``_moment_map`` is linear in the forces (per point
    and component)."""

    def __missing__(self, n: int) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        eps = np.zeros((3, 3, 3))  # Levi-Civita: (x x e_a)_r = eps[r, s, a] x_s
        for r, s_, a in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
            eps[r, s_, a], eps[s_, r, a] = 1.0, -1.0
        basis = np.zeros((n + 1, 3, n, 3, n + 1, 3))
        for k in range(n + 1):  # load point k (the tip is k = n), force component a
            for j in range(min(k, n)):
                for a in range(3):
                    basis[k, a, j, :, k, :] += eps[:, :, a]
                    basis[k, a, j, :, j, :] -= eps[:, :, a]
        flat = basis.reshape(n + 1, 3, -1)
        pair = (flat.reshape(3 * (n + 1), -1), np.concatenate([flat[:n].sum(0), flat[n]]))

        def tip_first(b: FloatArray) -> FloatArray:
            cols = b.reshape(b.shape[0], 3 * n, 3 * (n + 1))
            return np.roll(cols, 3, axis=2).reshape(b.shape[0], -1).copy()

        self[n] = (*pair, tip_first(pair[0]), tip_first(pair[1]))
        return self[n]


_MOMENT_BASIS = _MomentBasis()


class _Eval(NamedTuple):
    """Residual (n,3) at q and the geometry it came from."""

    q: FloatArray
    resid: FloatArray
    err: float
    """max |resid / stiffness| (1/mm): the convergence measure."""
    chain: FloatArray
    """(n+1,4,4): base and segment end frames."""
    mid_frames: FloatArray
    """(n,4,4) midpoint frames."""
    moments: FloatArray

    @property
    def frames(self) -> FloatArray:
        return self.mid_frames[:, :3, :3]

    @property
    def mids(self) -> FloatArray:
        return self.mid_frames[:, :3, 3]

    @property
    def tip(self) -> FloatArray:
        return self.chain[-1, :3, 3]

    @property
    def tip_rotation(self) -> FloatArray:
        return self.chain[-1, :3, :3]

    @property
    def end_frames(self) -> FloatArray:
        return self.chain[1:, :3, :3]

    @property
    def ends(self) -> FloatArray:
        return self.chain[1:, :3, 3]


def _evaluate(q: FloatArray, q0: FloatArray, h: float, stiff: FloatArray, forces: FloatArray
              ) -> _Eval:
    """Residual K (q - q0) - R_j^T M_j at q, compiled; ``forces`` (6,) as ``_uniform_forces``."""
    n = q.shape[0]
    frames, moments, resid, err = _kernels.evaluate(q, q0, h, stiff, forces)
    return _Eval(q, resid, err, frames[:n + 1], frames[n + 1:], moments)


def _evaluate_numpy(q: FloatArray, q0: FloatArray, h: float, stiff: FloatArray,
                    moment_map: FloatArray) -> _Eval:
    """``_evaluate`` in numpy; ``moment_map`` from ``_moment_map(tip_first)`` (reference)."""
    n = q.shape[0]
    frames = _frames_numpy(q, h)
    chain, mid = frames[:n + 1], frames[n + 1:]
    moments = (moment_map @ frames[n:, :3, 3].reshape(-1)).reshape(n, 3)  # tip, c_0, ...
    m_body = (moments[:, None, :] @ mid[:, :3, :3]).reshape(n, 3)  # R_j^T M_j
    resid = stiff * (q - q0) - m_body
    err = float(_MAX(np.abs(resid / stiff), axis=None))
    return _Eval(q, resid, err, chain, mid, moments)


def _jacobian(ev: _Eval, h: float, stiff: FloatArray, f_seg: FloatArray, f_tip: FloatArray
              ) -> FloatArray:
    """d(resid)/dq (3n,3n) from world twists of each half segment (exact but for a 1e-7 FD of
    the half-segment exponential).

    Perturbing q_i moves everything after each of segment i's halves by a world twist (w, v).
    For a midpoint j after the twist, the moment arm x_k - c_j turns with it:
    dM_j = (G_j + [M_j]x) w in the frame of c_j; for a twist after c_j, the distal loads D move:
    dM_j = (G'_D w - [W_D]x v), G' = sum x F^T - tr(.) I, W = sum F (absolute positions).
    """
    n = ev.q.shape[0]
    frames, mids, moments = ev.frames, ev.mids, ev.moments
    eps = 1e-7
    rh, ph = segment_transforms(ev.q, h / 2)
    pert = (ev.q[:, None, :] + eps * np.eye(3)[None]).reshape(3 * n, 3)
    rp, pp = segment_transforms(pert, h / 2)
    d_r = (rp.reshape(n, 3, 3, 3) - rh[:, None]) / eps          # (n, k, 3, 3)
    d_p = (pp.reshape(n, 3, 3) - ph[:, None]) / eps             # (n, k, 3)
    w_skew = d_r @ np.transpose(rh, (0, 2, 1))[:, None]         # dR R^T
    w_loc = np.stack([w_skew[..., 2, 1], w_skew[..., 0, 2], w_skew[..., 1, 0]], -1)  # (n,k,3)
    v_loc = d_p - _cross(w_loc, ph[:, None, :])
    # frames before each half: segment start (ia) and midpoint (ib)
    r_start = np.concatenate([np.eye(3)[None], ev.end_frames[:-1]])
    x_start = np.concatenate([np.zeros((1, 3)), ev.ends[:-1]])

    def world(rot: FloatArray, x: FloatArray) -> tuple[FloatArray, FloatArray]:
        w = np.einsum("iab,ikb->ika", rot, w_loc)
        v = np.einsum("iab,ikb->ika", rot, v_loc) + _cross(x[:, None, :], w)
        return w, v                                             # (n, k, 3)

    w_a, v_a = world(r_start, x_start)
    w_b, v_b = world(frames, mids)
    pts = np.vstack([mids, ev.tip[None]])
    forces = np.vstack([f_seg, f_tip[None]])
    outer = pts[:, :, None] * forces[:, None, :]
    suf_outer = np.cumsum(outer[::-1], axis=0)[::-1]            # loads k >= index
    suf_f = np.cumsum(forces[::-1], axis=0)[::-1]
    eye = np.eye(3)

    def twist_effect(idx0: int, w: FloatArray, v: FloatArray) -> FloatArray:
        so = suf_outer[idx0:idx0 + n]
        gp = so - np.trace(so, axis1=1, axis2=2)[:, None, None] * eye
        wf = suf_f[idx0:idx0 + n]
        # (G' w - W x v) for every segment i, direction k -> (n, 3(out), 3(k))
        return (np.einsum("iab,ikb->iak", gp, w) - _cross(wf[:, None, :], v).transpose(0, 2, 1))

    y_a = twist_effect(0, w_a, v_a)     # half a of segment i affects loads k >= i
    y_b = twist_effect(1, w_b, v_b)     # half b affects loads k > i
    # G_j from sum_{k > j} (x_k - c_j) F_k^T
    s = suf_outer[1:] - mids[:, :, None] * suf_f[1:, None, :]
    g = s - np.trace(s, axis1=1, axis2=2)[:, None, None] * eye
    rt = np.transpose(frames, (0, 2, 1))
    a_mat = rt @ (g + _skew(moments))                            # (n,3,3)
    w_ab = np.transpose(w_a + w_b, (0, 2, 1))                    # (n, 3(out), k)
    lower = np.einsum("jab,ibc->jiac", a_mat, w_ab)
    upper = np.einsum("jab,ibc->jiac", rt, y_a + y_b)
    blocks = np.where(_LOWER_MASK[n], lower, upper)
    blocks[np.arange(n), np.arange(n)] = a_mat @ np.transpose(w_a, (0, 2, 1)) + rt @ y_b
    jac = -blocks.transpose(0, 2, 1, 3).reshape(3 * n, 3 * n)
    jac[np.diag_indices(3 * n)] += np.tile(stiff, n)
    return jac


class _Masks(dict):  # n -> (n,n,1,1) mask of i < j, built on first use
    def __missing__(self, n: int) -> NDArray[np.bool_]:
        jj, ii = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
        self[n] = (ii < jj)[:, :, None, None]
        return self[n]


_LOWER_MASK = _Masks()


_NO_JACOBIAN = np.empty((0, 0))
_NO_FRAMES = np.empty((0, 4, 4))
_NO_ROWS = np.empty((0, 3))


def _newton(start: FloatArray, q0: FloatArray, h: float, stiff: FloatArray,
            forces: FloatArray, params: RodParams, inv_jac: FloatArray | None,
            q0_prev: FloatArray | None = None) -> tuple[_Eval, int, bool, FloatArray | None]:
    """``_newton_numpy`` compiled (``soft_rod_kernels.newton``); with ``q0_prev`` (and
    ``inv_jac``) the start is first moved by the predictor (``_newton_numpy``). The Jacobian, when
    one is needed, is computed here in numpy and handed back to the loop."""
    n = q0.shape[0]
    q, first = np.ascontiguousarray(start, dtype=float), 1
    frames, moments, resid, err = _NO_FRAMES, _NO_ROWS, _NO_ROWS, -1.0  # not evaluated yet
    prev = _NO_ROWS if q0_prev is None else q0_prev
    jac = _NO_JACOBIAN if inv_jac is None else inv_jac
    while True:
        status, its, err, q, frames, moments, resid, jac = _kernels.newton(
            q, frames, moments, resid, err, prev, q0, h, stiff, forces, jac,
            params.tolerance_per_mm, first, params.max_iterations)
        ev = _Eval(q, resid, err, frames[:n + 1], frames[n + 1:], moments)
        if status != _kernels.NEED_JACOBIAN:
            ok = status == _kernels.CONVERGED or err <= params.tolerance_per_mm
            return ev, its, ok, (jac if jac.shape[0] else None)
        f_seg = np.broadcast_to(forces[:3], (n, 3))
        jac = np.linalg.inv(_jacobian(ev, h, stiff, f_seg, forces[3:]))
        first = its


def _newton_numpy(start: FloatArray | _Eval, q0: FloatArray, h: float, stiff: FloatArray,
                  forces: FloatArray, params: RodParams, inv_jac: FloatArray | None,
                  q0_prev: FloatArray | None = None
                  ) -> tuple[_Eval, int, bool, FloatArray | None]:
    """Damped quasi-Newton from ``start`` (q or its evaluation) with an inverse Jacobian.

    A given ``inv_jac`` (3n,3n) is reused and kept current by Broyden rank-1 updates along
    the steps taken (Sherman-Morrison form); it is recomputed when progress slows.
    ``forces`` (6,) N: the weight of every segment, then the tip force (``_uniform_forces``).
    With ``q0_prev`` (the free shape ``start`` solved, and ``inv_jac``) the start is first
    moved by the predictor: r(q_prev; q0) = -K (q0 - q0_prev), one step with the old Jacobian.
    """
    n = q0.shape[0]
    if q0_prev is not None and inv_jac is not None and not isinstance(start, _Eval):
        start = start + (inv_jac @ (stiff * (q0 - q0_prev)).reshape(-1)).reshape(n, 3)
    tol = params.tolerance_per_mm
    # _moment_map(f_seg, f_tip, tip_first=True) for the uniform weight, in one product
    lmat = (forces @ _MOMENT_BASIS[n][3]).reshape(3 * n, 3 * (n + 1))
    ev = start if isinstance(start, _Eval) else _evaluate_numpy(start, q0, h, stiff, lmat)
    err = ev.err
    for it in range(1, params.max_iterations + 1):
        if err <= tol:
            return ev, it - 1, True, inv_jac
        if inv_jac is None:
            f_seg = np.broadcast_to(forces[:3], (n, 3))
            inv_jac = np.linalg.inv(_jacobian(ev, h, stiff, f_seg, forces[3:]))
        step = (inv_jac @ ev.resid.reshape(-1)).reshape(n, 3)
        lam = 1.0
        while True:  # backtracking on the scaled residual
            trial = _evaluate_numpy(ev.q - (lam * step if lam != 1.0 else step), q0, h,
                                    stiff, lmat)
            err_t = trial.err
            if err_t < err or lam < 1e-3:
                break
            lam *= 0.5
        if lam < 1.0 or err_t > 0.2 * err:
            inv_jac = None  # slow progress: recompute the Jacobian at the new point
        else:  # "good" Broyden update of J, applied to J^-1 by Sherman-Morrison
            dq = (trial.q - ev.q).reshape(-1)
            dr = (trial.resid - ev.resid).reshape(-1)
            dq_inv = dq @ inv_jac
            denom = float(dq_inv @ dr)
            if abs(denom) > 1e-300:  # a new matrix: the guess's own stays as it was
                u = dq - inv_jac @ dr
                u /= denom
                update = u[:, None] * dq_inv
                update += inv_jac
                inv_jac = update
        ev, err = trial, err_t
    return ev, params.max_iterations, err <= tol, inv_jac


def free_curvature(free_q: ArrayLike, n_segments: int) -> FloatArray:
    """Broadcast a free curvature (3,) or (n,3) to (n,3)."""
    arr = np.asarray(free_q, dtype=float)
    if arr.shape == (3,):
        out = np.empty((n_segments, 3))
        out[:] = arr
        return out
    if arr.shape != (n_segments, 3):
        raise ValueError(f"free curvature must have shape (3,) or ({n_segments}, 3), "
                         f"got {arr.shape}")
    return arr


def solve(params: RodParams, free_q: ArrayLike, length_mm: float, chamber_offset_mm: float,
          load: RodLoad, guess: RodSolution | None = None, *, reference: bool = False
          ) -> RodSolution:
    """Static equilibrium of the rod of total ``length_mm`` with free curvature ``free_q``.

    ``guess`` (the previous solution) warm-starts Newton, reusing its inverse Jacobian; without
    it, or if the warm start fails, the load is applied in increments (continuation) from the
    free shape. ``reference`` runs the numpy reference implementation instead of the compiled
    kernels (slower; for tests that compare the two).
    """
    n = params.n_segments
    q0 = free_curvature(free_q, n)
    if not length_mm > 0:
        raise ValueError(f"length_mm must be > 0, got {length_mm}")
    inputs = (params, length_mm, chamber_offset_mm, load)
    if (guess is not None and guess.inputs == inputs and guess.free_q is not None
            and _kernels.max_abs_diff(q0, guess.free_q) <= 0.1 * params.tolerance_per_mm):
        return guess  # same loads and a free shape within a tenth of the tolerance
    h = length_mm / n
    stiff, rho = _stiffness(params, chamber_offset_mm)
    forces = _uniform_forces(h, rho, params.tip_mass_g, load)  # (6,): segment, tip
    if not (any(load.gravity_m_s2) or any(load.tip_force_n)):  # rho > 0: else f_seg != 0
        chain, mid = _chain(q0, h, reference)
        return RodSolution(q0, mid[:, :3, 3], _own_read_only(chain[-1, :3, 3]),
                           _own_read_only(chain[-1, :3, :3]), h, 0, None, q0, inputs,
                           chain[1:, :3, :3], chain[1:, :3, 3], chain)
    ok = False
    total = 0
    newton = _newton_numpy if reference else _newton
    if guess is not None and guess.q.shape == q0.shape:
        # the predictor from the previous free shape runs when its inverse Jacobian is kept
        prev = guess.free_q if guess.inverse_jacobian is not None else None
        ev, total, ok, jac = newton(guess.q, q0, h, stiff, forces, params,
                                    guess.inverse_jacobian, prev)
    if not ok:  # continuation in load from the free shape
        q = q0
        for frac in (0.25, 0.5, 0.75, 1.0):
            ev, its, ok, jac = newton(q, q0, h, stiff, frac * forces, params, None)
            q = ev.q
            total += its
        if not ok:
            raise RodSolveError(f"soft rod static solve did not converge in {total} Newton "
                                f"iterations (tip load {np.linalg.norm(forces[3:]):.3g} N is "
                                "beyond what the body can carry)")
    chain = ev.chain
    return RodSolution(ev.q, ev.mids, _own_read_only(chain[-1, :3, 3]),
                       _own_read_only(chain[-1, :3, :3]), h, total, jac, q0, inputs,
                       ev.end_frames, ev.ends, chain)


def _own_read_only(view: FloatArray) -> FloatArray:
    """A read-only copy of ``view``: the tip pose is shared by every read of a body tick."""
    out = view.copy()
    out.setflags(write=False)
    return out


@functools.lru_cache(maxsize=64)
def _stiffness(params: RodParams, chamber_offset_mm: float) -> tuple[FloatArray, float]:
    """(K = (EI, EI, GJ) read-only (3,), linear density g/mm) of the section."""
    ei, gj, rho = params.section(chamber_offset_mm)
    stiff = np.array([ei, ei, gj])
    stiff.setflags(write=False)
    return stiff, rho


def potential_energy_mj(params: RodParams, sol: RodSolution, free_q: ArrayLike,
                        chamber_offset_mm: float, load: RodLoad) -> tuple[float, float]:
    """(elastic energy >= 0, load potential) in mJ (N mm) of a shape, for energy tests."""
    n = params.n_segments
    ei, gj, rho = params.section(chamber_offset_mm)
    dq = sol.q - free_curvature(free_q, n)
    elastic = 0.5 * sol.segment_length_mm * float(np.sum(dq * dq * np.array([ei, ei, gj])))
    f_seg, f_tip = _loads(n, sol.segment_length_mm, rho, params.tip_mass_g, load)
    work = float(np.sum(f_seg * sol.midpoints_mm) + f_tip @ sol.tip_mm)
    return elastic, -work
