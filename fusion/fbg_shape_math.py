"""Multi-core FBG shape maths (thesis §5.5.1-5.5.2): strains -> curvature -> PCC curve.

Model of one grating i on core c (3 cores, 21 gratings each, the catheter's fiber):

    Δλ[c, i] = λ[c, i] - λ0[c, i] = λ0[c, i] · a_c · (kx_i, ky_i) + τ_i

``a_c`` (2,) is the core's strain-to-curvature gain vector (relative wavelength shift per unit
curvature vector, mm): its length is (1 - p_e)·r_c, its direction the core's angle in the
cross-section. ``τ_i`` (nm) is the common mode of the three cores at grating i (temperature,
axial strain), removed by solving the 3x3 system per grating for (kx, ky, τ). All of λ0, a_c
come from the fixture calibration (``fbg_shape_calib``), never from the emulator.

The curve: each grating's curvature vector holds over its own 3.17 mm (half of it for the
first and last), and the pieces are chained as constant-curvature arcs in a torsion-free
(parallel-transported) frame, base at the origin, tangent +z: the PCC reconstruction of §5.5.1.
Units: mm, nm, rad.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

CORES = 3
PER_CORE = 21
#: Datasheet: 21 gratings per core over 63.4 mm, spatial resolution 3.17 mm.
SECTION_MM = 63.4
SPACING_MM = 3.17
#: Interrogator wiring of the lab (channel map): slot k = core * 21 + i is read on channel
#: k // 16, grating k % 16 of the 4 x 16 peak table.
CHANNELS, GRATINGS_PER_CHANNEL = 4, 16


def core_wavelengths_nm(peaks_nm: ArrayLike) -> FloatArray:
    """Peak table (channels, gratings) nm -> (cores, gratings per core) by the channel map."""
    w = np.asarray(peaks_nm, dtype=float)
    if w.shape != (CHANNELS, GRATINGS_PER_CHANNEL):
        raise ValueError(f"FbgPeaks.wavelength_nm: expected shape ({CHANNELS}, "
                         f"{GRATINGS_PER_CHANNEL}) for the 3x21 multi-core fiber, got {w.shape}")
    k = np.arange(CORES * PER_CORE)
    return w[k // GRATINGS_PER_CHANNEL, k % GRATINGS_PER_CHANNEL].reshape(CORES, PER_CORE)


def nominal_grating_s_mm() -> FloatArray:
    """Datasheet grating centres along the section (21,) mm: 0, 3.17, ..., 63.4."""
    return SPACING_MM * np.arange(PER_CORE)


def nominal_gain_vectors(gain: float, roll_rad: float) -> FloatArray:
    """Gain vectors (3, 2) of three equal cores at 120° (datasheet), core 0 at ``roll_rad``."""
    ang = roll_rad + 2.0 * np.pi * np.arange(CORES) / CORES
    return gain * np.column_stack([np.cos(ang), np.sin(ang)])


# ------------------------------------------------------------------ calibration file


@dataclass(frozen=True)
class ShapeCalibration:
    """What ``hil calibrate fbg-shape`` fitted, and how well (the JSON file's fields)."""

    lambda0_nm: list[list[float]]
    """Straight-fixture wavelengths (3, 21) nm."""
    gain_vectors: list[list[float]]
    """Per-core gain vectors a_c (3, 2): relative shift per unit curvature (mm)."""
    grating_s_mm: list[float]
    """Grating centres along the section (21,) mm (datasheet nominal)."""
    lambda0_std_nm: float
    """Standard error of each λ0 (nm): scan noise over the averaged straight scans."""
    gain_rel_std: float
    """Relative standard error of the fitted gain (1)."""
    residual_curvature_per_mm: float
    """RMS fit residual of the fixture data, as curvature (1/mm): the model error."""
    spacing_rel_std: float = 0.005
    """Relative error of the grating positions (datasheet spacing tolerance, assumed 0.5 %).

    The emulated as-built fiber has this error for real: its grating pitch is drawn with the
    same 0.5 % (the FBG device's ``grating_spacing_rel_std``), plus ±0.1 mm per grating."""
    fixtures_deg: list[float] | None = None
    """The fixture angles the fit used (deg)."""
    scans_per_fixture: int = 0

    def __post_init__(self) -> None:
        lam = np.asarray(self.lambda0_nm, dtype=float)
        gains = np.asarray(self.gain_vectors, dtype=float)
        s = np.asarray(self.grating_s_mm, dtype=float)
        if lam.shape != (CORES, PER_CORE) or not np.all(np.isfinite(lam)):
            raise ValueError(f"lambda0_nm: expected finite ({CORES}, {PER_CORE}) nm, got "
                             f"shape {lam.shape}")
        if gains.shape != (CORES, 2) or not np.all(np.isfinite(gains)):
            raise ValueError(f"gain_vectors: expected finite ({CORES}, 2), got {gains.shape}")
        if s.shape != (PER_CORE,) or not np.all(np.diff(s) > 0):
            raise ValueError(f"grating_s_mm: expected {PER_CORE} increasing positions (mm)")
        for name in ("lambda0_std_nm", "gain_rel_std", "residual_curvature_per_mm",
                     "spacing_rel_std"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and math.isfinite(v) and v >= 0):
                raise ValueError(f"{name}: expected a finite number >= 0, got {v!r}")

    def write(self, path: str | Path) -> None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(asdict(self), indent=2) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> ShapeCalibration:
        """Read a calibration file; ValueError naming the file and the field when invalid."""
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except FileNotFoundError:
            raise ValueError(f"{p}: no such calibration file (write it with "
                             f"`hil calibrate fbg-shape --out {p}`)") from None
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a readable JSON calibration file ({exc})") from None
        if not isinstance(data, dict):
            raise ValueError(f"{p}: expected a JSON object")
        fields = set(cls.__dataclass_fields__)
        unknown = set(data) - fields
        if unknown:
            raise ValueError(f"{p}: unknown field(s) {', '.join(sorted(unknown))}")
        try:
            return cls(**data)
        except TypeError as exc:
            raise ValueError(f"{p}: {exc}") from None
        except ValueError as exc:
            raise ValueError(f"{p}: {exc}") from None


# ------------------------------------------------------------------ curvature per grating


class CurvatureSolver:
    """Per grating, the 3x3 system (kx, ky, τ) from the three cores' shifts, inverted once."""

    def __init__(self, lambda0_nm: ArrayLike, gain_vectors: ArrayLike) -> None:
        self.lambda0_nm = np.asarray(lambda0_nm, dtype=float)
        a = np.asarray(gain_vectors, dtype=float)
        sys = np.empty((PER_CORE, CORES, 3))
        sys[:, :, 0] = (self.lambda0_nm * a[:, 0:1]).T
        sys[:, :, 1] = (self.lambda0_nm * a[:, 1:2]).T
        sys[:, :, 2] = 1.0
        if np.min(np.abs(np.linalg.det(sys))) < 1e-12 * np.max(np.abs(sys[:, :, :2])) ** 2:
            raise ValueError("gain_vectors: the three cores do not span the cross-section")
        self.inverse = np.linalg.inv(sys)  # (21, 3, 3): (kx, ky, tau) = inv @ dlam[:, i]

    def solve(self, wavelengths_nm: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Core wavelengths (..., 3, 21) nm -> curvature vectors (..., 21, 2) 1/mm, τ (..., 21)."""
        d = np.asarray(wavelengths_nm, dtype=float) - self.lambda0_nm
        x = np.einsum("ijc,...ci->...ij", self.inverse, d)
        return x[..., :2], x[..., 2]

    def curvature_cov(self, wavelength_var_nm2: float) -> FloatArray:
        """Covariance (21, 2, 2) of each grating's curvature vector for i.i.d. shifts."""
        m = self.inverse[:, :2, :]
        return wavelength_var_nm2 * np.einsum("ijc,ikc->ijk", m, m)


# ------------------------------------------------------------------ PCC integration


def _pieces(s_mm: FloatArray, length_mm: float) -> tuple[FloatArray, NDArray[np.intp]]:
    """Half-pieces of the section: grating i holds from the mid-points to its neighbours.

    Returns piece lengths (2k,) and the grating of each piece; a grating's centre is the
    end of its first half-piece.
    """
    mids = 0.5 * (s_mm[1:] + s_mm[:-1])
    lo = np.concatenate([[min(0.0, s_mm[0])], mids])
    hi = np.concatenate([mids, [max(length_mm, s_mm[-1])]])
    lengths = np.column_stack([s_mm - lo, hi - s_mm]).ravel()
    return lengths, np.repeat(np.arange(s_mm.size), 2)


def integrate_pcc(curvature: ArrayLike, s_mm: ArrayLike, length_mm: float = SECTION_MM,
                  tip_length_mm: float = 0.0) -> tuple[FloatArray, FloatArray, FloatArray,
                                                       FloatArray]:
    """Chain constant-curvature pieces into a 3D curve, batched.

    ``curvature`` (..., k, 2) per-grating curvature vectors (1/mm) in the transported frame;
    ``s_mm`` (k,) grating centres. Returns the points at the grating centres (..., k, 3),
    their frames (..., k, 3, 3) (column 3 the tangent), the tip of the section extended
    straight by ``tip_length_mm`` (..., 3) and the frame there (..., 3, 3). Base at the
    origin, tangent +z, frame axes x, y.
    """
    kv = np.asarray(curvature, dtype=float)
    s = np.asarray(s_mm, dtype=float)
    lengths, owner = _pieces(s, length_mm)
    batch = kv.shape[:-2]
    pos = np.zeros((*batch, 3))
    rot = np.broadcast_to(np.eye(3), (*batch, 3, 3)).copy()
    pts = np.empty((*batch, s.size, 3))
    frames = np.empty((*batch, s.size, 3, 3))
    for j, (ln, g) in enumerate(zip(lengths, owner, strict=True)):
        kx, ky = kv[..., g, 0], kv[..., g, 1]
        if ln > 0:
            kappa2 = kx * kx + ky * ky
            theta = np.sqrt(kappa2) * ln
            w = 0.5 * ln * ln * np.sinc(theta / (2 * np.pi)) ** 2  # l^2 (1 - cos) / theta^2
            sig = ln * np.sinc(theta / np.pi)  # l sin(theta) / theta
            local = np.stack([w * kx, w * ky, sig], axis=-1)
            r = np.empty((*batch, 3, 3))
            r[..., 0, 0] = 1 - w * kx * kx
            r[..., 0, 1] = r[..., 1, 0] = -w * kx * ky
            r[..., 1, 1] = 1 - w * ky * ky
            r[..., 0, 2], r[..., 1, 2] = sig * kx, sig * ky
            r[..., 2, 0], r[..., 2, 1] = -sig * kx, -sig * ky
            r[..., 2, 2] = 1 - w * kappa2
            pos = pos + np.einsum("...ij,...j->...i", rot, local)
            rot = np.einsum("...ij,...jk->...ik", rot, r)
        if j % 2 == 0:
            pts[..., g, :] = pos
            frames[..., g, :, :] = rot
    tip = pos + tip_length_mm * rot[..., :, 2]
    return pts, frames, tip, rot


def bend_angles_rad(frames: ArrayLike) -> FloatArray:
    """Bend angle (..., k) rad of each frame's tangent from the base tangent +z."""
    return np.arccos(np.clip(np.asarray(frames)[..., 2, 2], -1.0, 1.0))


# ------------------------------------------------------------------ registration (§5.5.2)


def rigid_registration(src: ArrayLike, dst: ArrayLike) -> tuple[FloatArray, FloatArray, float]:
    """Least-squares rigid transform dst ≈ R src + t (Kabsch), and the RMS residual (mm).

    §5.5.2 aligns the FBG-reconstructed points with the tracker's by point-by-point
    optimisation; with points in one bending plane this also aligns the two planes.
    """
    a, b = np.asarray(src, dtype=float), np.asarray(dst, dtype=float)
    if a.shape != b.shape or a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 3:
        raise ValueError(f"registration needs >= 3 point pairs (n, 3), got {a.shape}, {b.shape}")
    ca, cb = a.mean(0), b.mean(0)
    h = (a - ca).T @ (b - cb)
    u, sv, vt = np.linalg.svd(h)
    if sv[1] < 1e-9 * max(sv[0], 1e-30):
        raise ValueError("registration points are collinear: the rotation is not determined")
    d = np.sign(np.linalg.det(vt.T @ u.T))
    r = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    t = cb - r @ ca
    res = float(np.sqrt(np.mean(np.sum((a @ r.T + t - b) ** 2, axis=1))))
    return r, t, res


# ------------------------------------------------------------------ scoring against truth


def _polyline_at(points: FloatArray, s_mm: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Points (k, 3) and bend angles from +z (k,) rad at arc positions of a truth polyline.

    Positions are interpolated along the chords; tangent angles between chord midpoints (a
    chord of an arc is parallel to the arc's tangent at its middle), 0 at the base.
    """
    chords = np.diff(points, axis=0)
    lengths = np.linalg.norm(chords, axis=1)
    s_pts = np.concatenate([[0.0], np.cumsum(lengths)])
    pos = np.column_stack([np.interp(s_mm, s_pts, points[:, i]) for i in range(3)])
    ang = np.arccos(np.clip(chords[:, 2] / lengths, -1.0, 1.0))
    s_mid = 0.5 * (s_pts[1:] + s_pts[:-1])
    bend = np.interp(s_mm, np.concatenate([[0.0], s_mid]), np.concatenate([[0.0], ang]))
    return pos, bend


def shape_errors(t_sample_s: ArrayLike, window_s: ArrayLike, s_mm: ArrayLike,
                 backbone_mm: ArrayLike, bend_angle_deg: ArrayLike, tip_mm: ArrayLike,
                 truth_t_s: ArrayLike, truth_backbone_mm: ArrayLike, truth_tip_mm: ArrayLike,
                 still_mm: float = 0.05) -> dict[str, float]:
    """The three figures of §5.7.2-5.7.3 over the estimates whose window saw a still shape.

    Estimates (n): sample times, averaging windows, grating positions (k,), points (n, k, 3),
    bend angles (n, k) deg, tips (n, 3); truth (m) at its own times, backbones (m, p, 3) base
    first with tangent +z at the base (the plant's frame), tips (m, 3). An estimate is scored
    against the truth sample nearest its sample time, if the truth backbone moved less than
    ``still_mm`` over its window (a groove change inside the window is not a shape error).
    Returns the mean bend-angle error over all gratings (deg), the mean point distance along
    the bend (mm), the mean tip error (mm) and how many estimates were scored.
    """
    t = np.asarray(t_sample_s, dtype=float)
    tt = np.asarray(truth_t_s, dtype=float)
    tb = np.asarray(truth_backbone_mm, dtype=float)
    s = np.asarray(s_mm, dtype=float)
    pts, ang = np.asarray(backbone_mm, dtype=float), np.asarray(bend_angle_deg, dtype=float)
    tips, ttip = np.asarray(tip_mm, dtype=float), np.asarray(truth_tip_mm, dtype=float)
    still = still_mask(t, window_s, tt, tb, still_mm)
    i_mid = _nearest(tt, t)
    angle_err, along_err, tip_err = [], [], []
    for j in np.flatnonzero(still):
        true_pts, true_bend = _polyline_at(tb[i_mid[j]], s)
        angle_err.append(np.abs(ang[j] - np.degrees(true_bend)))
        along_err.append(np.linalg.norm(pts[j] - true_pts, axis=1))
        tip_err.append(float(np.linalg.norm(tips[j] - ttip[i_mid[j]])))
    if not tip_err:
        return {"shape_estimates_scored": 0}
    return {"bend_angle_error_mean_deg": float(np.mean(angle_err)),
            "along_bend_error_mean_mm": float(np.mean(along_err)),
            "tip_error_mean_mm": float(np.mean(tip_err)),
            "tip_error_max_mm": float(np.max(tip_err)),
            "shape_estimates_scored": len(tip_err)}


def _nearest(tt: FloatArray, x: FloatArray) -> NDArray[np.intp]:
    """Index of the truth sample nearest each time (truth times increasing)."""
    i = np.clip(np.searchsorted(tt, x), 1, len(tt) - 1)
    return np.where(np.abs(tt[i - 1] - x) <= np.abs(tt[i] - x), i - 1, i)


def still_mask(t_sample_s: ArrayLike, window_s: ArrayLike, truth_t_s: ArrayLike,
               truth_backbone_mm: ArrayLike, still_mm: float = 0.05) -> NDArray[np.bool_]:
    """Estimates (n,) whose averaging window lies in the truth and saw the backbone move less
    than ``still_mm`` (no groove change inside it)."""
    t = np.asarray(t_sample_s, dtype=float)
    half = 0.5 * np.asarray(window_s, dtype=float)
    tt, tb = np.asarray(truth_t_s, dtype=float), np.asarray(truth_backbone_mm, dtype=float)
    inside = (t - half >= tt[0]) & (t + half <= tt[-1])
    i_mid, i_lo, i_hi = _nearest(tt, t), _nearest(tt, t - half), _nearest(tt, t + half)
    lo = np.max(np.linalg.norm(tb[i_lo] - tb[i_mid], axis=2), axis=1)
    hi = np.max(np.linalg.norm(tb[i_hi] - tb[i_mid], axis=2), axis=1)
    return inside & (np.maximum(lo, hi) <= still_mm)
