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

As built (`MultiCoreTolerances`, `AS_BUILT`): the catheter's multi-core fiber can carry the
tolerances of a real one, drawn once per ``seed``: core radius and angle, grating positions and
pitch, its roll and twist in the channel, and its play and offset in the Ø1 mm water channel
(thesis §5.5.1, §5.7.2), which move it off the neutral axis (`MultiCoreFiber.strain`).

Wavelength range: the SmartScan peak code (devices/fbg/codec.py) can only represent about
1517.7-1568.6 nm, so the λ0 are spread over 1520-1566 nm rather than the full 1510-1590 nm of
the device table; a grating pushed outside the code range reads "no peak", as on the device.
"""

from __future__ import annotations

import dataclasses
import math
import zlib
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
        chords = pts[1:] - pts[:-1]  # np.diff and np.linalg.norm's sums, without their wrappers
        lengths = np.sqrt(np.add.reduce(chords * chords, axis=1))
        if (lengths <= 0).any():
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
    # t0 x e1 in plain floats: the products and differences np.cross takes, without its
    # ~20 µs of dispatch (the FBG emulator calls this every scan)
    a0, a1, a2 = t0.tolist()
    b0, b1, b2 = e1.tolist()
    return e1, np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])


Vec = list[float]


def _transported_components(tangents: list[Vec], e1: Vec, e2: Vec, kappa: list[float]
                            ) -> tuple[FloatArray, FloatArray]:
    """Curvature components (kx, ky) at each interior vertex in the parallel-transported
    cross-section frame: the next chord's direction projected on the current frame.

    The frame is carried from vertex to vertex by the minimal rotation taking tangent t0 to
    t1 (Rodrigues: v c + (k x v) s + k (k.v)(1 - c), k the unit axis t0 x t1). Plain floats,
    written out: the frame is carried vertex by vertex, and 3-vector numpy calls (or even
    small helper functions) in that loop cost many times the arithmetic (the FBG emulator
    does it every scan).
    """
    n = len(kappa)
    kx = [0.0] * n
    ky = [0.0] * n
    sqrt, hypot = math.sqrt, math.hypot
    p0, p1, p2 = e1
    q0, q1, q2 = e2
    t00, t01, t02 = tangents[0]
    for i in range(n):
        t10, t11, t12 = tangents[i + 1]
        u1 = t10 * p0 + t11 * p1 + t12 * p2
        u2 = t10 * q0 + t11 * q1 + t12 * q2
        norm = hypot(u1, u2)
        if norm > 1e-15:
            kx[i], ky[i] = kappa[i] * u1 / norm, kappa[i] * u2 / norm
        # transport (p, q) by the rotation taking t0 to t1
        a0 = t01 * t12 - t02 * t11
        a1 = t02 * t10 - t00 * t12
        a2 = t00 * t11 - t01 * t10
        s = sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        if not s < 1e-15:  # (as written: a NaN axis still rotates)
            c = t00 * t10 + t01 * t11 + t02 * t12
            k0, k1, k2 = a0 / s, a1 / s, a2 / s
            omc = 1.0 - c
            f = (k0 * p0 + k1 * p1 + k2 * p2) * omc
            p0, p1, p2 = (p0 * c + (k1 * p2 - k2 * p1) * s + k0 * f,
                          p1 * c + (k2 * p0 - k0 * p2) * s + k1 * f,
                          p2 * c + (k0 * p1 - k1 * p0) * s + k2 * f)
            f = (k0 * q0 + k1 * q1 + k2 * q2) * omc
            q0, q1, q2 = (q0 * c + (k1 * q2 - k2 * q1) * s + k0 * f,
                          q1 * c + (k2 * q0 - k0 * q2) * s + k1 * f,
                          q2 * c + (k0 * q1 - k1 * q0) * s + k2 * f)
        t00, t01, t02 = t10, t11, t12
    return np.array(kx), np.array(ky)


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
        return length_mm * _helical_constants(self)[0]

    def geometry(self, length_mm: float) -> FiberGeometry:
        # a soft robot's length changes every scan: only the length-dependent part is computed
        # here (`centers_mm`'s product; the rest is cached per fiber)
        frac, axial, r, gain = _helical_constants(self)
        s = (length_mm * frac)[:, None] + axial[None, :]
        psi = self.phase0_rad + 2 * np.pi * s / self.helix_pitch_mm
        return FiberGeometry(s, psi, r.copy(), gain.copy())


@lru_cache(maxsize=16)
def _helical_constants(fiber: HelicalFiber
                       ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Length-independent parts of `HelicalFiber.geometry`: the centres' fraction of the
    length (k,), the sample offsets along the axis (GRATING_SAMPLES,) mm, r (k, samples) mm and
    the gain (k,)."""
    span = fiber.end_fraction - fiber.start_fraction
    frac = fiber.start_fraction + (np.arange(fiber.count) + 0.5) * span / fiber.count
    axial = _grating_offsets(fiber.grating_length_mm) * np.cos(fiber.helix_angle_rad)
    r = np.full((fiber.count, GRATING_SAMPLES), fiber.radius_mm)
    return frac, axial, r, np.full(fiber.count, fiber.helix_gain)


@dataclass(frozen=True)
class MultiCoreTolerances:
    """How far one as-built multi-core fiber, in its catheter, departs from the datasheet.

    Each figure is a spread (1 sigma unless said otherwise); one fiber is drawn from them per
    seed (`MultiCoreFiber.as_built`). All 0 (the default): the ideal fiber, exactly. The
    figures of a real installation, and where they come from, are `AS_BUILT`.

    * ``core_radius_std_um``: each outer core's distance from the fiber axis (µm);
    * ``core_angle_std_deg``: each core's angle from its nominal 120° slot (deg);
    * ``grating_position_std_mm``: each grating's centre along the fiber (mm); the gratings of
      the three cores are written in one exposure, so the error is common to the cores;
    * ``grating_spacing_rel_std``: one scale error of the whole grating pitch (relative);
    * ``base_roll_range_deg``: roll of the fiber in its channel at the section base, uniform
      in ±range (deg);
    * ``twist_std_deg_per_mm``: a constant twist of the fiber along the section (deg/mm);
    * ``roll_per_bend_std``: roll of the fiber per unit of the catheter's accumulated bend
      angle at that point (deg of roll per rad of bend);
    * ``channel_play_mm``: radial play of the fiber in its channel, (channel Ø - fiber Ø) / 2;
      in a bend the fiber lies against the outer wall (its least-bent path), see `strain`;
    * ``channel_offset_mm``: distance of the channel's axis from the catheter's neutral axis
      (mm), in a direction drawn uniformly;
    * ``axial_bond``: 0 = the fiber slides freely in the channel (no axial strain, its
      gratings move along the catheter), 1 = bonded (it takes the offset's axial strain);
    * ``strain_transfer_std``: per-grating strain transfer eta = 1 - std |N(0, 1)| <= 1.
    """

    core_radius_std_um: float = 0.0
    core_angle_std_deg: float = 0.0
    grating_position_std_mm: float = 0.0
    grating_spacing_rel_std: float = 0.0
    base_roll_range_deg: float = 0.0
    twist_std_deg_per_mm: float = 0.0
    roll_per_bend_std: float = 0.0
    channel_play_mm: float = 0.0
    channel_offset_mm: float = 0.0
    axial_bond: float = 0.0
    strain_transfer_std: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{f.name} must be a finite number >= 0, got {v!r}")
        if self.axial_bond > 1:
            raise ValueError(f"axial_bond must be in [0, 1], got {self.axial_bond}")
        if self.base_roll_range_deg > 180:
            raise ValueError(f"base_roll_range_deg must be <= 180, got {self.base_roll_range_deg}")
        if self.channel_play_mm + self.channel_offset_mm >= 5.0:
            raise ValueError("channel_play_mm + channel_offset_mm must be < 5 mm (the fiber sits "
                             "inside a catheter of a few mm)")

    @property
    def moves_in_channel(self) -> bool:
        """True when the fiber's path or roll depends on the bend (per-shape work in `strain`)."""
        return self.channel_play_mm > 0 or self.channel_offset_mm > 0 or \
            self.roll_per_bend_std > 0


#: The catheter's fiber as installed in the thesis (§5.5.1: an FBGS Ø0.2 mm 7-core fiber
#: through the Ø1 mm water channel of a Thermocool 7.5 Fr catheter, fixed at the channel entrance).
AS_BUILT = MultiCoreTolerances(
    # multi-core fiber geometry tolerances (FBGS / Fibercore 7-core datasheets): core pitch
    # 35 ± 1 µm, so 1 µm is taken as one sigma (~3 %)
    core_radius_std_um=1.0,
    # core angular position of stack-and-draw 7-core fibers, ~±1° (same datasheets)
    core_angle_std_deg=1.0,
    # draw-tower grating positioning along the fiber, ~±0.1 mm
    grating_position_std_mm=0.1,
    # the grating spacing tolerance the shape estimator's covariance already carries (0.5 %)
    grating_spacing_rel_std=0.005,
    # the fiber is pushed into the channel by hand, with no key: any roll is possible
    base_roll_range_deg=180.0,
    # residual twist of an unspun fiber fed through ~1 m of channel; the thesis saw "no
    # significant twist" (§5.7.3), so a few degrees over the section: 0.05°/mm = 3° / 63 mm
    twist_std_deg_per_mm=0.05,
    # roll dragged by wall friction as the fiber slides while the bend forms (assumption, no
    # figure in the thesis; kept small for the same reason): ~2° at a 105° bend
    roll_per_bend_std=1.0,
    # (Ø1 mm channel - Ø0.2 mm fiber) / 2 (§5.5.1, §5.7.2: "the large gap")
    channel_play_mm=0.4,
    # assumption: a Ø1 mm lumen in a Ø2.5 mm (7.5 Fr) shaft that also holds the pull wires,
    # electrode leads and thermocouple is not centred; a third of the 0.75 mm wall margin
    channel_offset_mm=0.25,
    # fixed only at the channel entrance "to prevent sliding" of the whole fiber (§5.5.1):
    # within the section it is loose in the channel, so it slides instead of stretching
    axial_bond=0.0,
    # the cores are inside the glass: the fiber's own bending reaches them fully (no bond
    # layer, no shear lag); a bonded installation would set a few %
    strain_transfer_std=0.0,
)


@dataclass(frozen=True, eq=False)
class AsBuiltFiber:
    """One fiber drawn from `MultiCoreTolerances` (fixed per seed, like a lab's one fiber)."""

    core_radius_mm: FloatArray
    """(cores,) distance of each core from the fiber axis."""
    core_angle_rad: FloatArray
    """(cores,) angle of each core in the fiber's cross-section."""
    centers_mm: FloatArray
    """(per_core,) grating centres along the fiber (common to the cores)."""
    base_roll_rad: float
    twist_rad_per_mm: float
    roll_per_bend: float
    """Roll (rad) per rad of accumulated bend angle."""
    channel_offset_dir_rad: float
    strain_transfer: FloatArray
    """(cores * per_core,) in physical order."""


@dataclass(frozen=True)
class MultiCoreFiber(Fiber):
    """Multi-core fiber in the catheter (thesis §5.5.1): 3 cores at 120°, 21 FBGs per core.

    Gratings at s = first_mm + i * spacing_mm (i = 0..20: 0-63.4 mm), each averaging the strain
    over ``grating_length_mm``. Core offset 35 µm from the fiber axis (a Ø0.2 mm 7-core fiber,
    FBGS-type; an assumption, the thesis does not state it). The 63 gratings are reported in the
    common 4 channels x 16 gratings SmartScan format, core-major: slot k = core*21 + i goes to
    channel k // 16, grating k % 16; the last slot is empty (code 0, "no peak").

    ``tolerances`` and ``seed`` make it one as-built fiber in its channel (`as_built`); the
    default (all 0) is the datasheet fiber at the neutral axis.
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
    tolerances: MultiCoreTolerances = field(default_factory=MultiCoreTolerances)
    seed: int = 0

    @property
    def n_gratings(self) -> int:
        return self.cores * self.per_core

    def as_built(self) -> AsBuiltFiber:
        """The fiber drawn from ``tolerances`` with ``seed`` (cached; the same every call)."""
        return _draw_as_built(self)

    def geometry(self, length_mm: float) -> FiberGeometry:
        """Samples along the FIBER (its own length from the section base) of each grating."""
        ab = self.as_built()
        s1 = ab.centers_mm[:, None] + _grating_offsets(self.grating_length_mm)[None, :]
        s = np.tile(s1, (self.cores, 1))
        psi = np.repeat(ab.core_angle_rad + ab.base_roll_rad, self.per_core)[:, None] \
            + ab.twist_rad_per_mm * s
        r = np.broadcast_to(np.repeat(ab.core_radius_mm, self.per_core)[:, None], s.shape).copy()
        return FiberGeometry(s, psi, r, ab.strain_transfer.copy())

    def strain(self, profile: CurvatureProfile) -> FloatArray:
        """Mean strain over each grating (k,), physical order.

        Fiber at the neutral axis (no play, no offset, no bend-driven roll): the bending strain
        of each core at its fiber position. Otherwise the fiber's axis lies at ``o`` from the
        catheter's neutral axis in the cross-section: the channel offset plus the play, towards
        the outer wall of the bend, ``-play * k / sqrt(|k|^2 + kc^2)`` (k the curvature vector;
        the fiber touches the outer wall once the bend's sagitta over the section exceeds the
        play, kc = 8 play / L^2). With e = k.o, the fiber's path has curvature k / (1 - e)
        (the bending-radius effect) and length ds (1 - e) per catheter ds; a sliding fiber
        (``axial_bond`` 0), anchored at the section base, keeps its length, so its gratings
        sit where that path length reaches their fiber position; a bonded one takes the
        axial strain -e instead (a common mode). The roll adds ``roll_per_bend`` times the
        catheter's bend angle accumulated up to the grating.
        """
        tol = self.tolerances
        if not tol.moves_in_channel:
            return super().strain(profile)
        length = round(profile.length_mm, 9)
        sigma, cos_psi, sin_psi, r, gain = _cached_geometry(self, length)
        ab = self.as_built()
        bond = tol.axial_bond
        play, off = tol.channel_play_mm, tol.channel_offset_mm
        ox0 = off * math.cos(ab.channel_offset_dir_rad)
        oy0 = off * math.sin(ab.channel_offset_dir_rad)
        kc2 = (8.0 * play / self.section_mm ** 2) ** 2

        def offset_dot(kx: FloatArray, ky: FloatArray) -> FloatArray:
            den = np.sqrt(kx * kx + ky * ky + kc2) if play > 0 else 1.0
            return kx * (ox0 - play * kx / den) + ky * (oy0 - play * ky / den)

        # fiber path length and accumulated bend angle on a grid of catheter arc positions
        lo = min(0.0, float(sigma.min())) - 5.0
        hi = max(profile.length_mm, float(sigma.max())) + 5.0
        grid = np.unique(np.concatenate([[lo, 0.0, hi], profile.s_mm]))
        gx, gy = profile.at(grid)
        rate = 1.0 - (1.0 - bond) * offset_dot(gx, gy)
        ds = np.diff(grid)
        path = np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * ds)])
        path -= np.interp(0.0, grid, path)
        s_cat = np.interp(sigma, path, grid)  # where each grating sample sits on the catheter
        kx, ky = profile.at(s_cat)
        e = offset_dot(kx, ky)
        fx, fy = kx / (1.0 - e), ky / (1.0 - e)
        if ab.roll_per_bend != 0.0:
            kap = np.hypot(gx, gy)
            bend = np.concatenate([[0.0], np.cumsum(0.5 * (kap[1:] + kap[:-1]) * ds)])
            bend -= np.interp(0.0, grid, bend)
            roll = ab.roll_per_bend * np.interp(s_cat, grid, bend)
            c, s = np.cos(roll), np.sin(roll)
            cos_psi, sin_psi = cos_psi * c - sin_psi * s, sin_psi * c + cos_psi * s
        eps = -r * (fx * cos_psi + fy * sin_psi) - bond * e
        return gain * eps.mean(axis=1)

    @property
    def section_mm(self) -> float:
        """Nominal sensed section: first to last grating centre (63.4 mm)."""
        return self.spacing_mm * (self.per_core - 1)

    def per_core_nm(self, wavelengths_nm: ArrayLike) -> FloatArray:
        """(channels, gratings) -> (cores, gratings per core)."""
        return self.physical(wavelengths_nm).reshape(self.cores, self.per_core)


@lru_cache(maxsize=16)
def _draw_as_built(fiber: MultiCoreFiber) -> AsBuiltFiber:
    """Draw one fiber: always the same normals in the same order, scaled by the tolerances
    (so a tolerance at 0 removes its effect exactly and leaves the others' draws unchanged)."""
    t, n, k = fiber.tolerances, fiber.cores, fiber.per_core
    rng = np.random.default_rng(np.random.SeedSequence(
        fiber.seed, spawn_key=(zlib.crc32(fiber.name.encode()),)))
    z_radius, z_angle = rng.standard_normal(n), rng.standard_normal(n)
    z_position, z_spacing = rng.standard_normal(k), float(rng.standard_normal())
    u_roll, z_twist, z_bend = float(rng.uniform(-1.0, 1.0)), float(rng.standard_normal()), \
        float(rng.standard_normal())
    u_dir, z_eta = float(rng.uniform(0.0, 2 * np.pi)), rng.standard_normal(n * k)
    spacing = fiber.spacing_mm * (1.0 + t.grating_spacing_rel_std * z_spacing)
    return AsBuiltFiber(
        core_radius_mm=fiber.core_offset_mm + 1e-3 * t.core_radius_std_um * z_radius,
        core_angle_rad=np.asarray(fiber.core_angles_rad, dtype=float)
        + math.radians(t.core_angle_std_deg) * z_angle,
        centers_mm=fiber.first_mm + spacing * np.arange(k) + t.grating_position_std_mm * z_position,
        base_roll_rad=math.radians(t.base_roll_range_deg) * u_roll,
        twist_rad_per_mm=math.radians(t.twist_std_deg_per_mm) * z_twist,
        roll_per_bend=math.radians(t.roll_per_bend_std) * z_bend,
        channel_offset_dir_rad=u_dir,
        strain_transfer=1.0 - t.strain_transfer_std * np.abs(z_eta))


FIBERS: dict[str, Fiber] = {"helical_16": HelicalFiber(), "multicore_3x21": MultiCoreFiber()}


def make_fiber(name: str, tolerances: MultiCoreTolerances | None = None, seed: int = 0) -> Fiber:
    """The fiber named ``helical_16`` or ``multicore_3x21``.

    ``tolerances`` and ``seed`` give the multi-core fiber as built (`MultiCoreTolerances`);
    the helical fiber has none of its own (its bond factor stands for its installation) and
    ignores them.
    """
    if name not in FIBERS:
        raise ValueError(f"unknown fiber {name!r}; known: {', '.join(FIBERS)}")
    fiber = FIBERS[name]
    if isinstance(fiber, MultiCoreFiber) and (tolerances is not None or seed):
        return dataclasses.replace(fiber, tolerances=tolerances or MultiCoreTolerances(),
                                   seed=seed)
    return fiber
