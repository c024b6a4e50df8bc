"""Learned PCC model of the EP catheter with backlash compensation (thesis §5.6.2, Eq. 5.10-5.27).

The bendable section is n = 3 PCC segments whose curvature ratios k_c (Eq. 5.13) and the
compensation term f_c (Eq. 5.19) are a small feed-forward network of the knob position u and the
direction of its motion s (Eq. 5.20-5.25)::

    [k_c(k)^T, f_c(k)] = f(u(k), s(k))                     (Eq. 5.25)
    l_c = ln f_c                                           (Eq. 5.26)
    dL  = 2 r_cam sin(phi)                                 (Eq. 5.12)
    dl  = k_c (dL + l_c)  ->  kappa_i l_i = dl_i / dR      (Eq. 5.14-5.15, 5.11)
    p   = Eq. 5.10 (PCC bend, rigid tip d0, rotation alpha, insertion d)

Training targets come from FBG-reconstructed shapes (``fbg_shape`` estimates, never ground
truth): per segment the bend theta_i = integral of the signed curvature over the segment,
k_c = theta_i / sum(theta_i) (Eq. 5.13, 5.18: c(t) normalised), theta_A the measured tip bend and
f_c = exp(dR (theta_A - theta_P)) with theta_P = dL / dR (Eq. 5.11, 5.19). At tiny bends the
ratio is 0/0; it is shrunk towards the uniform 1/3 there (``RATIO_SHRINK_RAD``), where it has no
effect on the shape anyway.

One choice beyond the thesis: s = sign(u(t) - u(t-1)) is 0 while the knob is held, but the
tendon's play remembers the last direction, so s keeps the last non-zero sign (Eq. 5.17 while
moving). The two branches theta(u, +1) and theta(u, -1) bound the band of the backlash; the
model's bend state follows them like a play operator (``BendHysteresis``), and the controller
crosses the band at a reversal by inverting the new direction's branch.

The weights are saved as JSON (plain numbers, no pickle) and evaluated in numpy.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from hil import kinematics

FloatArray = NDArray[np.float64]

#: Shrinkage of the curvature ratio towards uniform at small bends (rad): k_c = (theta_i +
#: eps/n) / (theta + eps) in the bend's sign, so it stays defined through the straight shape.
RATIO_SHRINK_RAD = 0.05
FORMAT = "continuum-hil/catheter-pcc/1"


@dataclass(frozen=True)
class PccGeometry:
    """Nominal catheter geometry (datasheet / drawing values, never the plant's)."""

    bendable_length_mm: float = 63.4
    """Bendable section (mm), the span of the multi-core FBG (§5.7.2)."""
    tip_length_mm: float = 14.0
    """Rigid distal tip d0 (mm), Eq. 5.10."""
    n_segments: int = 3
    """PCC segments of the model (n = 3, §5.7.4)."""
    cam_radius_mm: float = 5.0
    """Knob cam radius r_cam (mm), Eq. 5.12."""
    tendon_spacing_mm: float = 2.0
    """Tendon spacing dR (mm), Eq. 5.11."""

    def __post_init__(self) -> None:
        for name in ("bendable_length_mm", "cam_radius_mm", "tendon_spacing_mm"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.tip_length_mm < 0:
            raise ValueError(f"tip_length_mm must be >= 0, got {self.tip_length_mm}")
        if self.n_segments < 1:
            raise ValueError(f"n_segments must be >= 1, got {self.n_segments}")

    @property
    def segment_lengths_mm(self) -> FloatArray:
        return np.full(self.n_segments, self.bendable_length_mm / self.n_segments)

    def tendon_mm(self, knob_rad: ArrayLike) -> FloatArray:
        """dL = 2 r_cam sin(phi) (Eq. 5.12)."""
        return 2.0 * self.cam_radius_mm * np.sin(np.asarray(knob_rad, dtype=float))

    def tip_position_mm(self, theta_rad: float, ratio: ArrayLike, rotation_rad: float,
                        insertion_mm: float) -> FloatArray:
        """Eq. 5.10: tip (3,) mm of the PCC bend ``theta`` split by ``ratio`` (k_c)."""
        lengths = self.segment_lengths_mm
        kappa = theta_rad * np.asarray(ratio, dtype=float) / lengths
        x_p, z_p = kinematics.pcc_planar_tip(kappa, lengths)
        r = x_p + self.tip_length_mm * math.sin(theta_rad)
        z = z_p + self.tip_length_mm * math.cos(theta_rad) + insertion_mm
        return np.array([r * math.cos(rotation_rad), r * math.sin(rotation_rad), z])

    def config_jacobian(self, theta_rad: float, ratio: ArrayLike, rotation_rad: float,
                        insertion_mm: float, eps: float = 1e-5) -> FloatArray:
        """dp / d[theta, alpha, d] (3, 3) at fixed k_c (theta by central differences)."""
        hi = self.tip_position_mm(theta_rad + eps, ratio, rotation_rad, insertion_mm)
        lo = self.tip_position_mm(theta_rad - eps, ratio, rotation_rad, insertion_mm)
        p = self.tip_position_mm(theta_rad, ratio, rotation_rad, insertion_mm)
        r = math.hypot(p[0], p[1])
        d_alpha = np.array([-r * math.sin(rotation_rad), r * math.cos(rotation_rad), 0.0])
        return np.column_stack([(hi - lo) / (2 * eps), d_alpha, [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------ training targets
def segment_bends_rad(s_mm: ArrayLike, signed_curvature_per_mm: ArrayLike,
                      bendable_length_mm: float, n_segments: int) -> FloatArray:
    """Bend theta_i (.., n) rad of each of n equal segments: the integral of the signed
    curvature (.., k) sampled at the gratings ``s_mm`` (k,), trapezoidal, linear between them."""
    s = np.asarray(s_mm, dtype=float)
    kap = np.asarray(signed_curvature_per_mm, dtype=float)
    edges = np.linspace(0.0, bendable_length_mm, n_segments + 1)
    fine = np.unique(np.concatenate([s, edges]))
    fine = fine[(fine >= edges[0]) & (fine <= edges[-1])]
    k_fine = np.stack([np.interp(fine, s, row) for row in kap.reshape(-1, s.size)])
    cum = np.concatenate([np.zeros((k_fine.shape[0], 1)),
                          np.cumsum(0.5 * (k_fine[:, 1:] + k_fine[:, :-1]) * np.diff(fine),
                                    axis=1)], axis=1)
    at = np.stack([np.interp(edges, fine, row) for row in cum])
    return np.diff(at, axis=1).reshape(*kap.shape[:-1], n_segments)


def direction_signs(u: ArrayLike, min_step: float = 0.0) -> FloatArray:
    """s(t) = sign(u(t) - u(t-1)) (Eq. 5.17), keeping the last non-zero sign while u is held
    (|du| <= ``min_step``); 0 only before the first motion."""
    u = np.asarray(u, dtype=float)
    out = np.zeros_like(u)
    last = 0.0
    for i in range(1, u.size):
        du = u[i] - u[i - 1]
        if abs(du) > min_step:
            last = math.copysign(1.0, du)
        out[i] = last
    return out


def training_targets(geom: PccGeometry, knob_rad: ArrayLike, theta_seg_rad: ArrayLike
                     ) -> FloatArray:
    """Outputs o(t) = [k_c(t)^T, f_c(t)] (N, n + 1) of Eq. 5.22-5.23 from the knob (N,) and the
    FBG segment bends (N, n); theta_A = sum of the segment bends (the measured tip bend)."""
    th = np.asarray(theta_seg_rad, dtype=float)
    theta_a = th.sum(axis=1)
    sign = np.where(theta_a >= 0, 1.0, -1.0)
    n = th.shape[1]
    ratio = (sign[:, None] * th + RATIO_SHRINK_RAD / n) / (np.abs(theta_a)[:, None]
                                                           + RATIO_SHRINK_RAD)
    theta_p = geom.tendon_mm(knob_rad) / geom.tendon_spacing_mm  # Eq. 5.11
    f_c = np.exp(geom.tendon_spacing_mm * (theta_a - theta_p))  # Eq. 5.19
    return np.column_stack([ratio, f_c])


# ------------------------------------------------------------------ the network
@dataclass(frozen=True)
class Mlp:
    """A tanh feed-forward network with standardised inputs and outputs (numpy forward pass)."""

    weights: tuple[FloatArray, ...]
    biases: tuple[FloatArray, ...]
    x_mean: FloatArray
    x_scale: FloatArray
    y_mean: FloatArray
    y_scale: FloatArray

    def __call__(self, x: ArrayLike) -> FloatArray:
        h = (np.atleast_2d(np.asarray(x, dtype=float)) - self.x_mean) / self.x_scale
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w + b
            if i < len(self.weights) - 1:
                h = np.tanh(h)
        return h * self.y_scale + self.y_mean

    def to_dict(self) -> dict[str, Any]:
        return {"weights": [w.tolist() for w in self.weights],
                "biases": [b.tolist() for b in self.biases], "x_mean": self.x_mean.tolist(),
                "x_scale": self.x_scale.tolist(), "y_mean": self.y_mean.tolist(),
                "y_scale": self.y_scale.tolist()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Mlp:
        arr = [np.asarray(w, dtype=float) for w in d["weights"]]
        bia = [np.asarray(b, dtype=float) for b in d["biases"]]
        if not arr or any(w.ndim != 2 for w in arr) or len(bia) != len(arr) or any(
                w.shape[1] != b.shape[0] for w, b in zip(arr, bia, strict=True)):
            raise ValueError("network: weights must be matrices with one bias per layer")
        if arr[0].shape[0] != 2:
            raise ValueError(f"network: expected 2 inputs (u, s), got {arr[0].shape[0]}")
        return cls(tuple(arr), tuple(bia), *(np.asarray(d[k], dtype=float) for k in
                                             ("x_mean", "x_scale", "y_mean", "y_scale")))


def fit_mlp(x: ArrayLike, y: ArrayLike, hidden: tuple[int, ...] = (16, 16),
            seed: int = 0, alpha: float = 1e-4, max_iter: int = 5000) -> Mlp:
    """Train f of Eq. 5.24 with scikit-learn's MLPRegressor (tanh, L-BFGS), standardised."""
    from sklearn.neural_network import MLPRegressor

    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    xm, xs = x.mean(axis=0), np.where(x.std(axis=0) > 0, x.std(axis=0), 1.0)
    ym, ys = y.mean(axis=0), np.where(y.std(axis=0) > 0, y.std(axis=0), 1.0)
    net = MLPRegressor(hidden_layer_sizes=hidden, activation="tanh", solver="lbfgs",
                       alpha=alpha, max_iter=max_iter, tol=1e-9, random_state=seed)
    net.fit((x - xm) / xs, (y - ym) / ys)
    return Mlp(tuple(np.asarray(w) for w in net.coefs_),
               tuple(np.asarray(b) for b in net.intercepts_), xm, xs, ym, ys)


# ------------------------------------------------------------------ the learned model
@dataclass(frozen=True)
class LearnedPccModel:
    """Geometry + network: k_c, l_c and the tip bend as functions of (u, s) (Eq. 5.25-5.26)."""

    geometry: PccGeometry
    net: Mlp
    knob_range_rad: tuple[float, float]
    """The knob range the excitation covered (rad); predictions are clamped into it."""
    info: dict[str, Any] = field(default_factory=dict)
    """What produced it (excitation, sample count, fit residuals), for the record."""

    def outputs(self, knob_rad: ArrayLike, sign: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """(k_c (N, n) normalised to sum 1, f_c (N,) > 0) at knob positions and directions."""
        u = np.atleast_1d(np.asarray(knob_rad, dtype=float))
        s = np.broadcast_to(np.asarray(sign, dtype=float), u.shape)
        o = self.net(np.column_stack([np.clip(u, *self.knob_range_rad), s]))
        n = self.geometry.n_segments
        ratio = np.clip(o[:, :n], 1e-6, None)
        return ratio / ratio.sum(axis=1, keepdims=True), np.clip(o[:, n], 1e-6, None)

    def compensation_mm(self, knob_rad: ArrayLike, sign: ArrayLike) -> FloatArray:
        """l_c = ln f_c (mm), Eq. 5.26: added to dL before it is split among the segments."""
        return np.log(self.outputs(knob_rad, sign)[1])

    def tip_bend_rad(self, knob_rad: ArrayLike, sign: ArrayLike) -> FloatArray:
        """theta_n = sum dl_i / dR = (dL + l_c) / dR (Eq. 5.11, 5.15) on the branch ``sign``."""
        g = self.geometry
        return (g.tendon_mm(knob_rad) + self.compensation_mm(knob_rad, sign)) \
            / g.tendon_spacing_mm

    def ratio(self, knob_rad: float, sign: float) -> FloatArray:
        """k_c (n,) at one knob position and direction."""
        return self.outputs(knob_rad, sign)[0][0]

    def tip_position_mm(self, u: ArrayLike, sign: float) -> FloatArray:
        """Forward kinematics (3,) mm of u = [knob, rotation, insertion] on a branch (Eq. 5.10)."""
        q = np.asarray(u, dtype=float)
        theta = float(self.tip_bend_rad(q[0], sign)[0])
        return self.geometry.tip_position_mm(theta, self.ratio(q[0], sign), q[1], q[2])

    # -- file
    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "geometry": asdict(self.geometry), "net": self.net.to_dict(),
                "knob_range_rad": list(self.knob_range_rad), "info": self.info}

    def write(self, path: str | Path) -> None:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(self.to_dict(), indent=1, sort_keys=True) + "\n")

    @classmethod
    def load(cls, path: str | Path) -> LearnedPccModel:
        """Read a model file; a missing or bad file is a ValueError naming it and the fix."""
        p = Path(path)
        fix = "make it with `hil calibrate catheter-pcc` (after `hil calibrate fbg-shape`)"
        if not p.is_file():
            raise ValueError(f"{p}: no such model file; {fix}")
        try:
            d = json.loads(p.read_text())
            if d.get("format") != FORMAT:
                raise ValueError(f"format {d.get('format')!r}, expected {FORMAT!r}")
            lo, hi = (float(v) for v in d["knob_range_rad"])
            if not lo < hi:
                raise ValueError(f"knob_range_rad must be [low, high], got {[lo, hi]}")
            geom = PccGeometry(**d["geometry"])
            net = Mlp.from_dict(d["net"])
            if net.weights[-1].shape[1] != geom.n_segments + 1:
                raise ValueError(f"network has {net.weights[-1].shape[1]} outputs, expected "
                                 f"k_c ({geom.n_segments}) + f_c")
        except (OSError, KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            raise ValueError(f"{p}: not a catheter-pcc model ({exc}); {fix}") from None
        return cls(geom, net, (lo, hi), dict(d.get("info", {})))


# ------------------------------------------------------------------ the backlash band
class BendBranches:
    """theta(u, +1) and theta(u, -1) tabulated on the knob range, for the play and its inverse.

    Each branch is made monotone non-decreasing in u (the knob bends one way), as its inverse
    must be a function. ``knob_limits_rad`` (default: the excitation's range) may reach beyond
    the trained range: there k_c and l_c stay at their edge values and dL keeps its Eq. 5.12.
    """

    def __init__(self, model: LearnedPccModel, points: int = 2001,
                 knob_limits_rad: tuple[float, float] | None = None) -> None:
        lo, hi = knob_limits_rad or model.knob_range_rad
        self.u = np.linspace(lo, hi, points)
        self.up = np.maximum.accumulate(model.tip_bend_rad(self.u, 1.0))
        self.down = np.maximum.accumulate(model.tip_bend_rad(self.u, -1.0))

    def band(self, knob_rad: float) -> tuple[float, float]:
        """(lowest, highest) model bend at this knob position (rad): the backlash band."""
        a = float(np.interp(knob_rad, self.u, self.up))
        b = float(np.interp(knob_rad, self.u, self.down))
        return min(a, b), max(a, b)

    def follow(self, theta_rad: float, knob_rad: float) -> float:
        """The play: the model bend moves only when the knob pushes the band past it."""
        lo, hi = self.band(knob_rad)
        return min(max(theta_rad, lo), hi)

    def knob_for(self, theta_rad: float, sign: float) -> float:
        """Inverse of the branch ``sign``: the knob (rad) at which moving in that direction
        brings the bend to ``theta_rad`` (clamped to the tabulated range)."""
        branch = self.up if sign > 0 else self.down
        return float(np.interp(theta_rad, branch, self.u))
