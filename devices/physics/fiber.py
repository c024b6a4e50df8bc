"""FBG fiber strain optics: curvature along a backbone -> grating strain -> Bragg wavelength.

Two fibers of the thesis:

* **helical single-core fiber** on the soft robot (§6.3.1, Fig. 6.4, Fig. 6.13): 16 FBGs of
  8 mm each, helically wrapped and glued on the silicone body (Ø19 mm);
* **multi-core fiber** in the catheter (§5.5.1, Fig. 5.12): 3 of its 7 cores used, cores at 120°,
  21 FBGs per core over the 63.4 mm bendable section (spatial resolution 3.17 mm).

Strain of a fiber core at distance ``r`` from the neutral axis, at angle ``psi`` in the
cross-section, on a backbone bent with curvature ``kappa`` towards direction ``phi``:

    eps = -kappa * r * cos(phi - psi)            (pure bending, plane sections stay plane)

(the core on the inside of the bend, ``psi = phi``, is compressed). The thesis gives no equation
for the helical wrap; we use the standard strain transformation to a fiber at helix angle
``alpha`` to the axis, with the hoop strain of a near-incompressible rubber
(``eps_theta = -nu * eps_z``, nu = 0.5) and a bond transfer factor ``eta``:

    eps_fiber = eta * (cos^2 alpha - nu * sin^2 alpha) * eps_z

Bragg wavelength (thesis Fig. 2.4 principle; the usual FBG sensitivity law):

    lambda = lambda0 * (1 + (1 - p_e) * eps) + k_T * dT

with p_e = 0.22 (=> ~1.2 pm/µε at 1550 nm) and k_T = 10 pm/°C (REFERENCE.md device figures).

Curvature input is a `CurvatureProfile`, built from backbone points (n, 3) mm as in
``PlantState.backbone_mm`` (discrete curvature from consecutive points, any plant) or from
analytic curvature/phi arrays. The cross-section frame is parallel-transported from the base
x/y axes (a torsion-free body; the plants' twist is < 5°).

Wavelength range: the SmartScan peak code (devices/fbg/codec.py) can only represent about
1517.7-1568.6 nm, so the λ0 are spread over 1520-1566 nm rather than the full 1510-1590 nm of
the device table; a grating pushed outside the code range reads "no peak", as on the device.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

#: Effective photo-elastic coefficient of silica (dimensionless); (1 - p_e) λ0 = 1.21 pm/µε.
PHOTOELASTIC_PE = 0.22
#: Temperature sensitivity of a bare FBG at 1550 nm (nm/°C): ~10 pm/°C.
K_T_NM_PER_C = 0.010
#: λ0 window used for the gratings of one channel (nm), inside the SmartScan code range.
LAMBDA0_RANGE_NM = (1520.0, 1566.0)
#: Sub-samples across each grating's length (the grating averages the strain it spans).
GRATING_SAMPLES = 5


# ------------------------------------------------------------------------ curvature


@dataclass(frozen=True, eq=False)
class CurvatureProfile:
    """Curvature vector along the backbone in the transported cross-section frame.

    ``s_mm`` (m,) arc positions (increasing), ``kx_per_mm``/``ky_per_mm`` (m,) the curvature
    vector kappa*(cos phi, sin phi) at those positions, ``length_mm`` the backbone length.
    Between samples the components are interpolated linearly; beyond the ends they are held.
    """

    s_mm: FloatArray
    kx_per_mm: FloatArray
    ky_per_mm: FloatArray
    length_mm: float

    @classmethod
    def from_arrays(
        cls, s_mm: ArrayLike, kappa_per_mm: ArrayLike, phi_rad: ArrayLike, length_mm: float
    ) -> CurvatureProfile:
        """Analytic curvature ``kappa`` (m,) 1/mm and bending direction ``phi`` (m,) rad."""
        s = np.atleast_1d(np.asarray(s_mm, dtype=float))
        k = np.broadcast_to(np.asarray(kappa_per_mm, dtype=float), s.shape)
        p = np.broadcast_to(np.asarray(phi_rad, dtype=float), s.shape)
        return cls(s, k * np.cos(p), k * np.sin(p), float(length_mm))

    @classmethod
    def constant(cls, kappa_per_mm: float, phi_rad: float, length_mm: float) -> CurvatureProfile:
        """A constant-curvature (CC) arc of ``length_mm`` bent towards ``phi_rad``."""
        return cls.from_arrays([0.0, length_mm], kappa_per_mm, phi_rad, length_mm)

    @classmethod
    def from_backbone(cls, backbone_mm: ArrayLike) -> CurvatureProfile:
        """Discrete curvature from consecutive backbone points (n, 3) mm, base first.

        At each interior vertex the turning angle beta between the two chords gives
        kappa = 2 sin(beta/2) / mean chord (exact for points on a circle), the direction is
        that of the next chord projected on the cross-section of the previous one.
        """
        pts = np.asarray(backbone_mm, dtype=float)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise ValueError(f"backbone_mm must have shape (n>=2, 3), got {pts.shape}")
        chords = np.diff(pts, axis=0)
        lengths = np.linalg.norm(chords, axis=1)
        if np.any(lengths <= 0):
            raise ValueError("backbone_mm has repeated consecutive points")
        tangents = chords / lengths[:, None]
        if pts.shape[0] == 2:
            return cls.constant(0.0, 0.0, float(lengths[0]))
        cos_turn = np.clip(np.einsum("ij,ij->i", tangents[:-1], tangents[1:]), -1.0, 1.0)
        beta = np.arccos(cos_turn)  # turning angle at each interior vertex
        # arc length of each chord: chord * (b/2)/sin(b/2), b = turning angle next to it
        b_seg = np.concatenate([[beta[0]], 0.5 * (beta[:-1] + beta[1:]), [beta[-1]]])
        arcs = lengths / np.sinc(b_seg / (2 * np.pi))
        s_pts = np.concatenate([[0.0], np.cumsum(arcs)])
        length = float(s_pts[-1])
        e1, e2 = _base_frame(tangents[0])
        kappa = 2.0 * np.sin(0.5 * beta) / (0.5 * (lengths[:-1] + lengths[1:]))
        kx, ky = _transported_components(tangents.tolist(), e1.tolist(), e2.tolist(),
                                         kappa.tolist())
        return cls(s_pts[1:-1].copy(), kx, ky, length)

    def at(self, s_mm: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Curvature components (kx, ky) 1/mm at arc positions ``s_mm`` (any shape)."""
        s = np.asarray(s_mm, dtype=float)
        return (np.interp(s, self.s_mm, self.kx_per_mm), np.interp(s, self.s_mm, self.ky_per_mm))


def _base_frame(t0: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Cross-section axes at the base: base x axis made orthogonal to the first tangent."""
    ref = np.array([1.0, 0.0, 0.0])
    if abs(ref @ t0) > 0.9:
        ref = np.array([0.0, 1.0, 0.0])
    e1 = ref - (ref @ t0) * t0
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(t0, e1)


Vec = list[float]


def _cross(a: Vec, b: Vec) -> Vec:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _dot(a: Vec, b: Vec) -> float:
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _transport(e1: Vec, e2: Vec, t0: Vec, t1: Vec) -> tuple[Vec, Vec]:
    """Rotate the frame by the minimal rotation taking tangent t0 to t1 (Rodrigues).

    Plain floats: the frame is carried vertex by vertex, and 3-vector numpy calls in that loop
    cost ~20x the arithmetic (the FBG emulator does it every scan).
    """
    axis = _cross(t0, t1)
    s = math.sqrt(_dot(axis, axis))
    c = _dot(t0, t1)
    if s < 1e-15:
        return e1, e2
    k = [axis[0] / s, axis[1] / s, axis[2] / s]

    def rot(v: Vec) -> Vec:
        kv = _cross(k, v)
        f = _dot(k, v) * (1.0 - c)
        return [v[i] * c + kv[i] * s + k[i] * f for i in range(3)]

    return rot(e1), rot(e2)


def _transported_components(tangents: list[Vec], e1: Vec, e2: Vec, kappa: list[float]
                            ) -> tuple[FloatArray, FloatArray]:
    """Curvature components (kx, ky) at each interior vertex in the parallel-transported
    cross-section frame: the next chord's direction projected on the current frame."""
    n = len(kappa)
    kx = np.zeros(n)
    ky = np.zeros(n)
    for i in range(n):
        t0, t1 = tangents[i], tangents[i + 1]
        u1, u2 = _dot(t1, e1), _dot(t1, e2)
        norm = math.hypot(u1, u2)
        if norm > 1e-15:
            kx[i], ky[i] = kappa[i] * u1 / norm, kappa[i] * u2 / norm
        e1, e2 = _transport(e1, e2, t0, t1)
    return kx, ky


# ------------------------------------------------------------------------ optics


def bending_strain(
    kx_per_mm: ArrayLike, ky_per_mm: ArrayLike, r_mm: ArrayLike, psi_rad: ArrayLike
) -> FloatArray:
    """Axial strain of a core at radius ``r`` and angle ``psi``: -kappa r cos(phi - psi)."""
    return -np.asarray(r_mm) * (
        np.asarray(kx_per_mm) * np.cos(psi_rad) + np.asarray(ky_per_mm) * np.sin(psi_rad)
    )


def bragg_wavelength_nm(
    lambda0_nm: ArrayLike, strain: ArrayLike, delta_t_c: float | ArrayLike = 0.0
) -> FloatArray:
    """λ = λ0 (1 + (1 - p_e) ε) + k_T ΔT, in nm; strain dimensionless, ΔT in °C."""
    lam0 = np.asarray(lambda0_nm, dtype=float)
    return lam0 * (1.0 + (1.0 - PHOTOELASTIC_PE) * np.asarray(strain)) + K_T_NM_PER_C * np.asarray(
        delta_t_c
    )


def spread_lambda0_nm(n: int, lo_nm: float = LAMBDA0_RANGE_NM[0],
                      hi_nm: float = LAMBDA0_RANGE_NM[1]) -> FloatArray:
    """``n`` nominal wavelengths evenly spread over [lo, hi] nm (one per grating window)."""
    return np.linspace(lo_nm, hi_nm, n) if n > 1 else np.array([0.5 * (lo_nm + hi_nm)])


# ------------------------------------------------------------------------ fibers


@dataclass(frozen=True)
class FiberGeometry:
    """Where each grating samples the backbone: all arrays are (k, GRATING_SAMPLES).

    ``s_mm`` arc positions, ``psi_rad`` angle of the core in the cross-section, ``r_mm`` core
    distance from the neutral axis; ``gain`` (k,) multiplies the averaged bending strain.
    """

    s_mm: FloatArray
    psi_rad: FloatArray
    r_mm: FloatArray
    gain: FloatArray


class Fiber:
    """Common part: strain per grating, then wavelengths in the (channels, gratings) layout."""

    name: str = ""
    channels: int = 1
    gratings_per_channel: int = 16

    @property
    def n_gratings(self) -> int:
        raise NotImplementedError

    def geometry(self, length_mm: float) -> FiberGeometry:
        raise NotImplementedError

    def slots(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """(channel, grating) slot of each physical grating, in physical order."""
        k = np.arange(self.n_gratings)
        return k // self.gratings_per_channel, k % self.gratings_per_channel

    def lambda0_nm(self) -> FloatArray:
        """Nominal wavelengths (channels, gratings) nm; NaN where no grating is connected."""
        out = np.full((self.channels, self.gratings_per_channel), np.nan)
        ch, gr = self.slots()
        out[ch, gr] = spread_lambda0_nm(self.gratings_per_channel)[gr]
        return out

    def strain(self, profile: CurvatureProfile) -> FloatArray:
        """Mean strain over each grating (k,), physical order."""
        s, cos_psi, sin_psi, r, gain = _cached_geometry(self, round(profile.length_mm, 9))
        kx, ky = profile.at(s)
        return gain * (-r * (kx * cos_psi + ky * sin_psi)).mean(axis=1)

    def wavelengths_nm(self, profile: CurvatureProfile, delta_t_c: float = 0.0) -> FloatArray:
        """Noise-free Bragg wavelengths (channels, gratings) nm; NaN in empty slots."""
        out = np.full((self.channels, self.gratings_per_channel), np.nan)
        ch, gr, lam0 = _cached_slots(self)
        out[ch, gr] = bragg_wavelength_nm(lam0, self.strain(profile), delta_t_c)
        return out

    def physical(self, wavelengths_nm: ArrayLike) -> FloatArray:
        """Reorder a (channels, gratings) array to physical order (k,) (cores x gratings)."""
        ch, gr = self.slots()
        return np.asarray(wavelengths_nm)[ch, gr]


@lru_cache(maxsize=64)
def _cached_geometry(
    fiber: Fiber, length_mm: float
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    g = fiber.geometry(length_mm)
    return g.s_mm, np.cos(g.psi_rad), np.sin(g.psi_rad), g.r_mm, g.gain


@lru_cache(maxsize=16)
def _cached_slots(fiber: Fiber) -> tuple[NDArray[np.intp], NDArray[np.intp], FloatArray]:
    ch, gr = fiber.slots()
    return ch, gr, fiber.lambda0_nm()[ch, gr]


def _grating_offsets(length_mm: float) -> FloatArray:
    return np.linspace(-0.5 * length_mm, 0.5 * length_mm, GRATING_SAMPLES)


@dataclass(frozen=True)
class HelicalFiber(Fiber):
    """Single-core fiber helically wrapped on the soft robot (thesis §6.3.1): 1 channel x 16.

    Grating centres are evenly spread over [start_fraction, end_fraction] of the backbone
    length; helix phase psi = phase0 + 2 pi s / pitch. ``strain_transfer`` is an assumption
    (the thesis gives no shift magnitudes): the glass fiber (E ~ 70 GPa) on Ecoflex silicone
    only takes a fraction of the surface strain; 0.025 gives about ±1000 µε (±1.3 nm) at a
    90° bend of a 90 mm body, which keeps 16 gratings in separate ~3 nm windows.
    """

    name: str = "helical_16"
    channels: int = 1
    gratings_per_channel: int = 16
    count: int = 16
    grating_length_mm: float = 8.0
    radius_mm: float = 9.5
    helix_pitch_mm: float = 60.0
    phase0_rad: float = 0.0
    poisson_ratio: float = 0.5
    strain_transfer: float = 0.025
    start_fraction: float = 0.0
    end_fraction: float = 1.0

    @property
    def n_gratings(self) -> int:
        return self.count

    @property
    def helix_angle_rad(self) -> float:
        """Angle between the fiber and the robot axis: tan(alpha) = 2 pi r / pitch."""
        return float(np.arctan2(2 * np.pi * self.radius_mm, self.helix_pitch_mm))

    @property
    def helix_gain(self) -> float:
        """eta (cos^2 alpha - nu sin^2 alpha): fiber strain per unit axial surface strain."""
        a = self.helix_angle_rad
        return self.strain_transfer * (np.cos(a) ** 2 - self.poisson_ratio * np.sin(a) ** 2)

    def centers_mm(self, length_mm: float) -> FloatArray:
        """Axial arc position of each grating centre (k,) mm."""
        span = self.end_fraction - self.start_fraction
        return length_mm * (self.start_fraction + (np.arange(self.count) + 0.5) * span / self.count)

    def geometry(self, length_mm: float) -> FiberGeometry:
        axial = _grating_offsets(self.grating_length_mm) * np.cos(self.helix_angle_rad)
        s = self.centers_mm(length_mm)[:, None] + axial[None, :]
        psi = self.phase0_rad + 2 * np.pi * s / self.helix_pitch_mm
        r = np.full_like(s, self.radius_mm)
        return FiberGeometry(s, psi, r, np.full(self.count, self.helix_gain))


@dataclass(frozen=True)
class MultiCoreFiber(Fiber):
    """Multi-core fiber in the catheter (thesis §5.5.1): 3 cores at 120°, 21 FBGs per core.

    Gratings at s = first_mm + i * spacing_mm (i = 0..20: 0-63.4 mm), each averaging the strain
    over ``grating_length_mm``. Core offset 35 µm from the fiber axis (a Ø0.2 mm 7-core fiber,
    FBGS-type; an assumption, the thesis does not state it). The 63 gratings are reported in the
    common 4 channels x 16 gratings SmartScan format, core-major: slot k = core*21 + i goes to
    channel k // 16, grating k % 16; the last slot is empty (code 0, "no peak").
    """

    name: str = "multicore_3x21"
    channels: int = 4
    gratings_per_channel: int = 16
    cores: int = 3
    per_core: int = 21
    spacing_mm: float = 3.17
    first_mm: float = 0.0
    grating_length_mm: float = 3.17
    core_offset_mm: float = 0.035
    core_angles_rad: tuple[float, ...] = field(
        default_factory=lambda: (0.0, 2 * np.pi / 3, 4 * np.pi / 3))

    @property
    def n_gratings(self) -> int:
        return self.cores * self.per_core

    def geometry(self, length_mm: float) -> FiberGeometry:
        centers = self.first_mm + self.spacing_mm * np.arange(self.per_core)
        s1 = centers[:, None] + _grating_offsets(self.grating_length_mm)[None, :]
        s = np.tile(s1, (self.cores, 1))
        psi = np.repeat(np.asarray(self.core_angles_rad, dtype=float), self.per_core)
        psi = np.broadcast_to(psi[:, None], s.shape).copy()
        r = np.full_like(s, self.core_offset_mm)
        return FiberGeometry(s, psi, r, np.ones(self.n_gratings))

    def per_core_nm(self, wavelengths_nm: ArrayLike) -> FloatArray:
        """(channels, gratings) -> (cores, gratings per core)."""
        return self.physical(wavelengths_nm).reshape(self.cores, self.per_core)


FIBERS: dict[str, Fiber] = {"helical_16": HelicalFiber(), "multicore_3x21": MultiCoreFiber()}


def make_fiber(name: str) -> Fiber:
    """The fiber named ``helical_16`` or ``multicore_3x21``."""
    if name not in FIBERS:
        raise ValueError(f"unknown fiber {name!r}; known: {', '.join(FIBERS)}")
    return FIBERS[name]
