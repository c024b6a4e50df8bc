"""``fbg_elm``: the tip pose from the helical FBG wavelengths, by an online ELM (§6.4.2).

An RBF extreme learning machine (``fusion.elm``) maps the wavelength vector of one
interrogator scan to the tip pose ``z = [p, q]`` (position in mm and the unit quaternion, the
thesis's 7-vector of Eq. 6.17). It learns against a reference pose stream (the EM tip estimate
or a SLAM pose, never ground truth):

* each reference pose is paired with the wavelengths at its own sample time, interpolated
  between the two FBG scans around it (every scan is kept in a short ring buffer);
* the first ``n_init`` pairs (N0 = 450) fix the input normalisation (mean and standard
  deviation per grating: there is no λ0 from the emulator, and centring on the mean is the
  same affine shift as λ - λ0) and the initial output weights by batch least squares;
* every later pair is one RLS step with forgetting weight ``w`` (Eq. 6.30-6.37), as long as
  ``train = "online"`` and its sample time is before ``train_until_s``; ``"frozen"`` keeps
  the initial weights (a pure predictor);
* the first N0 pairs span only the first ~11 s of motion. Where the robot then goes further
  (a larger path, a load), its inputs lie many of those standard deviations out, where every
  random RBF unit is ~0: the ELM holds the initial region's mean and RLS has nothing to learn
  with (ch6-elephant: 18 mm RMSE after three cycles of EM references). So, online, once
  ``refit_after`` training inputs since the last fit lay beyond ``refit_sigma`` normalised
  units, the network is fitted again as at initialisation, on the last ``refit_pairs`` pairs:
  their normalisation, a new random layer, batch least squares. The thesis does not say how it
  normalises; this keeps its N0 start and RLS between refits;
* RBF units fade away from the data, so neither the running residual nor the RLS leverage
  grows where the ELM extrapolates; a closed loop on a fused estimate can then drive the robot
  off its trained path while the ELM says all is well (ch6-occlusion, EM out of its volume
  for 5 s: 13 mm off at a stated 0.5 mm). So the covariance gets the novelty of the input:
  its distance ``d`` (normalised units) to the nearest kept training input, times the
  inputs' sensitivity ``g`` (mm of tip motion per normalised unit, the ratio of the kept
  positions' spread to the kept inputs'): ``(g d)² / 3`` per axis, a move off the data the
  ELM cannot vouch for. On the trained path ``d`` is the sampling and noise spacing.

Predictions run on the FBG stream decimated to ``update_rate_hz`` (one scan per period), so
the cost is bounded whatever the interrogator's rate. Each estimate has the scan's sample time
and is emitted ``latency_s`` later. Its covariance comes from the running residual: the
prediction errors against the reference, each taken *before* the update that uses it (out of
sample), are low-passed (time constant ``residual_smoothing_s``, so that the reference's own
white noise, which the ELM averages out, does not count as ELM error) and their exponentially
weighted covariance (weight ``residual_forgetting`` per reference), less the share of the
reference's stated covariance that the low-pass lets through (``subtract_reference_noise``,
floored there), is ``S``; it is inflated by the RLS parameter uncertainty at this input, plus
the input's novelty (above): ``C = (S + min_std² I) (1 + phi^T P phi) + (g d)² / 3 I``.
``S`` starts from the leave-one-out errors of the batch fit (`fusion.residual`).
Nothing is emitted before initialisation.
A grating without a peak (NaN) holds its last valid wavelength; a scan before any valid value
of every grating is skipped.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np
from scipy.spatial.transform import Rotation

from devices.fbg.messages import FbgPeaks
from fusion.elm import FloatArray, RbfLayer, RlsElm
from fusion.error_share import share_metrics
from fusion.residual import RunningResidual
from hil.components import AssemblyContext, Estimator
from hil.estimates import EstimateRun
from hil.messages import Message, PoseEstimate, frozen_array
from hil.node import Context, Node

#: FBG scans kept for pairing a reference with the wavelengths at its sample time.
RING_SCANS = 2048


@dataclass(frozen=True)
class FbgElmParams:
    """Inputs, network size, training schedule and output rate of the FBG ELM."""

    peaks: str = "fbg.peaks"
    """The FBG output (FbgPeaks) by scenario name."""
    reference: str = "em_tip.pose"
    """The reference pose stream it learns from (PoseEstimate): EM tip or SLAM, never truth."""
    n_hidden: int = 200
    """Hidden RBF nodes N (thesis: 200)."""
    n_init: int = 450
    """Pairs N0 for normalisation and the batch initialisation (thesis: 450)."""
    forgetting: float = 0.9995
    """Forgetting weight w of the RLS update (Eq. 6.35-6.37), in (0, 1]; 1 = no forgetting."""
    ridge: float = 1e-3
    """Tikhonov term of the initial batch fit (stands in for the pseudo-inverse of Eq. 6.25)."""
    centre_spread: float = 1.0
    """Std of the random RBF centres, in units of the normalised input."""
    width_scale: float = 1.0
    """RBF widths b_i = l * width_scale * U(0.5, 2) for l inputs (normalised units)."""
    learn_orientation: bool = True
    """Learn the quaternion too (the thesis's 7-vector); False: position only, identity R."""
    update_rate_hz: float = 50.0
    """Predictions per second: the FBG stream decimated to this rate (Hz)."""
    latency_s: float = 0.001
    """Declared processing latency: an estimate is emitted this long after its scan (s)."""
    residual_forgetting: float = 0.98
    """Weight of the running residual covariance per reference (memory ~ 1/(1 - x) pairs)."""
    max_pair_gap_s: float = 0.02
    """A reference is paired only if FBG scans lie within this of its sample time (s)."""
    residual_smoothing_s: float = 0.15
    """Time constant of the low-pass on the residuals before their covariance (s): the
    reference's white noise averages out, the ELM's own error (steady over ~1 mm of travel)
    stays. 0.15 s is ~6 EM poses at 40 Hz."""
    max_white_gap_s: float = 0.1
    """A gap longer than this between references (s) restarts the residual smoothing."""
    subtract_reference_noise: bool = True
    """Take the reference's stated covariance, as much of it as the low-pass lets through,
    off the running residual (`fusion.residual`); False: the residual's whole moment."""
    reference_error_correlation_s: float = 0.0
    """1/e time (s) of the reference's error this estimator does not share, for that share
    (`fusion.residual`); 0: white, as an EM sensor's jitter at its frame rate."""
    min_std_mm: float = 0.05
    """Floor of the reported position std per principal axis (mm)."""
    train: Literal["online", "frozen"] = "online"
    """online: RLS on every reference after initialisation; frozen: initial weights only."""
    train_until_s: float = math.inf
    """No training on references sampled after this time (s); inf = never stop."""
    refit_sigma: float = 4.0
    """A training input with any grating beyond this many normalisation std of its mean is
    outside the fitted range (inf = never refit)."""
    refit_after: int = 40
    """Refit once this many training inputs since the last fit were outside (~1 s of EM)."""
    refit_pairs: int = 2000
    """The most recent pairs kept for a refit (2000: the RLS memory 1 / (1 - w))."""

    def __post_init__(self) -> None:
        if self.n_hidden < 1:
            raise ValueError(f"n_hidden must be >= 1, got {self.n_hidden}")
        if self.n_init < 2:
            raise ValueError(f"n_init must be >= 2, got {self.n_init}")
        if not self.refit_sigma > 0:  # inf allowed: never refit
            raise ValueError(f"refit_sigma must be > 0 (or inf), got {self.refit_sigma}")
        if self.refit_after < 1 or self.refit_pairs < self.n_init:
            raise ValueError(f"refit_after must be >= 1 and refit_pairs >= n_init "
                             f"({self.n_init}), got {self.refit_after}, {self.refit_pairs}")
        if not (0.0 < self.forgetting <= 1.0):
            raise ValueError(f"forgetting must be in (0, 1], got {self.forgetting}")
        if not (0.0 < self.residual_forgetting < 1.0):
            raise ValueError(f"residual_forgetting must be in (0, 1), got "
                             f"{self.residual_forgetting}")
        for name in ("ridge", "centre_spread", "width_scale", "max_pair_gap_s",
                     "residual_smoothing_s",
                     "max_white_gap_s", "min_std_mm"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")
        if not (math.isfinite(self.latency_s) and self.latency_s >= 0):
            raise ValueError(f"latency_s must be finite and >= 0, got {self.latency_s}")
        v = self.reference_error_correlation_s
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"reference_error_correlation_s must be finite and >= 0, got {v}")
        if self.train not in ("online", "frozen"):
            raise ValueError(f"train must be 'online' or 'frozen', got {self.train!r}")
        if math.isnan(self.train_until_s):
            raise ValueError("train_until_s must be a time in s (or inf), got nan")


@dataclass
class ElmState:
    """Run-time state: scan ring, pending references, initial pairs, model and residuals."""

    rng: np.random.Generator
    ring_t: FloatArray = field(default_factory=lambda: np.full(RING_SCANS, -math.inf))
    ring_x: FloatArray | None = None
    ring_n: int = 0
    hold: FloatArray | None = None
    next_update_s: float = -math.inf
    pending: deque[PoseEstimate] = field(default_factory=deque)
    recent: deque[tuple[FloatArray, FloatArray]] = field(default_factory=deque)
    """The latest training pairs (wavelengths, target), for the first fit and refits."""
    outside: int = 0
    refits: int = 0
    kept_xn: FloatArray | None = None
    """The kept training inputs, normalised as now (ring of ``refit_pairs`` rows)."""
    kept_n: int = 0
    gain_mm: float = 0.0
    """Sensitivity g: mm of tip position per normalised input unit (`_fit`)."""
    mean: FloatArray | None = None
    std: FloatArray | None = None
    z_mean: FloatArray | None = None
    elm: RlsElm | None = None
    residual: RunningResidual | None = None
    reference_cov: FloatArray | None = None
    """The latest reference's stated position covariance (mm²), for a (re)fit's residual."""
    q_prev: FloatArray | None = None
    pairs: int = 0
    dropped_refs: int = 0
    residual_cov: tuple[Any, ...] | None = None
    """(moment, reference moment, cov) of the running residual at the last prediction: its
    cov (an eigen-decomposition) is only redone once a reference has changed the moments."""


def _quat_wxyz(rot: FloatArray) -> FloatArray:
    """Unit quaternion [w, x, y, z] of a rotation matrix, on the w >= 0 hemisphere."""
    x, y, z, w = Rotation.from_matrix(rot).as_quat()
    q = np.array([w, x, y, z])
    return -q if w < 0 else q


class FbgElmNode(Node):
    """Inputs ``peaks`` (FbgPeaks) and ``reference`` (PoseEstimate); output ``pose``."""

    def __init__(self, name: str, params: FbgElmParams) -> None:
        super().__init__(name)
        self.p = params
        self.period_s = 1.0 / params.update_rate_hz
        self.n_out = 7 if params.learn_orientation else 3
        self._floor = params.min_std_mm ** 2 * np.eye(3)
        self._eye3 = np.eye(3)
        self.declare_input("peaks", FbgPeaks, on_message=self._on_peaks)
        self.declare_input("reference", PoseEstimate, on_message=self._on_reference,
                           feedthrough=False)
        self.declare_output("pose", PoseEstimate)

    def initial_state(self, rng: np.random.Generator) -> ElmState:
        return ElmState(rng=rng)

    # -- FBG scans -------------------------------------------------------------------------
    def _on_peaks(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, FbgPeaks)
        s: ElmState = ctx.state
        lam = np.asarray(msg.wavelength_nm, dtype=float).reshape(-1)
        if s.hold is None:
            s.hold = np.full(lam.size, np.nan)
            s.ring_x = np.zeros((RING_SCANS, lam.size))
        elif lam.size != s.hold.size:
            raise ValueError(f"{self.name}: FbgPeaks wavelength_nm has {lam.size} values, "
                             f"expected {s.hold.size} as in the first scan")
        ok = np.isfinite(lam)
        s.hold[ok] = lam[ok]
        if not np.all(np.isfinite(s.hold)):
            return
        assert s.ring_x is not None
        i = s.ring_n % RING_SCANS
        s.ring_t[i], s.ring_x[i] = msg.t_sample_s, s.hold
        s.ring_n += 1
        while s.pending and s.pending[0].t_sample_s <= msg.t_sample_s:
            self._train(ctx, s, s.pending.popleft())
        if msg.t_sample_s >= s.next_update_s:
            s.next_update_s = max(s.next_update_s + self.period_s, msg.t_sample_s)
            if s.elm is not None:
                self._predict(ctx, s, msg.t_sample_s, s.hold)

    def _predict(self, ctx: Context, s: ElmState, t_s: float, lam: FloatArray) -> None:
        assert s.elm is not None and s.residual is not None and s.z_mean is not None
        xn = (lam - s.mean) / s.std
        phi = s.elm.layer(xn)
        z = s.elm.predict_phi(phi) + s.z_mean
        cov = (self._residual_cov(s) + self._floor) * (1.0 + s.elm.leverage(phi))
        cov = cov + self._eye3 * (s.gain_mm * self._novelty(s, xn)) ** 2 / 3
        if self.p.learn_orientation:
            q = z[3:7] / max(float(np.linalg.norm(z[3:7])), 1e-9)
            rot = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()
        else:
            rot = np.eye(3)
        est = PoseEstimate(t_sample_s=t_s, position_mm=frozen_array(z[:3]),
                           rotation=frozen_array(rot),
                           position_cov_mm2=frozen_array(0.5 * (cov + cov.T)))
        ctx.schedule(self.p.latency_s, lambda c: c.emit("pose", est))

    @staticmethod
    def _residual_cov(s: ElmState) -> FloatArray:
        """``s.residual.cov``, reused while its moments are the same objects (`RunningResidual`
        replaces them, never changes them in place, on every ``add`` and ``restart``)."""
        res = s.residual
        assert res is not None
        c = s.residual_cov
        if c is None or c[0] is not res.moment or c[1] is not res.reference_moment:
            c = s.residual_cov = (res.moment, res.reference_moment, res.cov)
        return c[2]

    def _novelty(self, s: ElmState, xn: FloatArray) -> float:
        """Distance (normalised units) of ``xn`` to the nearest kept training input."""
        assert s.kept_xn is not None
        kept = s.kept_xn[:min(s.kept_n, len(s.kept_xn))]
        d = kept - xn
        return float(np.sqrt(np.min(np.einsum("ij,ij->i", d, d))))

    def _keep(self, s: ElmState, xn: FloatArray) -> None:
        assert s.kept_xn is not None
        s.kept_xn[s.kept_n % len(s.kept_xn)] = xn
        s.kept_n += 1

    # -- reference poses -------------------------------------------------------------------
    def _on_reference(self, ctx: Context, msg: Message) -> None:
        assert isinstance(msg, PoseEstimate)
        s: ElmState = ctx.state
        if not np.all(np.isfinite(msg.position_mm)):
            return
        newest = s.ring_t[(s.ring_n - 1) % RING_SCANS] if s.ring_n else -math.inf
        if msg.t_sample_s > newest:
            s.pending.append(msg)  # the scans of its time have not arrived yet
            if len(s.pending) > 64:
                s.pending.popleft()
                s.dropped_refs += 1
            return
        self._train(ctx, s, msg)

    def _interp(self, s: ElmState, t_s: float) -> FloatArray | None:
        """Wavelengths at ``t_s``, linear between the scans around it; None if none close."""
        assert s.ring_x is not None
        n = min(s.ring_n, RING_SCANS)
        order = (np.arange(s.ring_n - n, s.ring_n)) % RING_SCANS
        ts = s.ring_t[order]
        k = int(np.searchsorted(ts, t_s))
        gap = self.p.max_pair_gap_s
        if k == 0 or k >= n:
            j = order[min(k, n - 1)]
            return s.ring_x[j].copy() if abs(s.ring_t[j] - t_s) <= gap else None
        t0, t1 = ts[k - 1], ts[k]
        if t_s - t0 > gap and t1 - t_s > gap:
            return None
        a = 0.0 if t1 == t0 else (t_s - t0) / (t1 - t0)
        return (1 - a) * s.ring_x[order[k - 1]] + a * s.ring_x[order[k]]

    def _target(self, s: ElmState, msg: PoseEstimate) -> FloatArray:
        pos = np.asarray(msg.position_mm, dtype=float)
        if not self.p.learn_orientation:
            return pos
        q = _quat_wxyz(np.asarray(msg.rotation, dtype=float))
        return np.concatenate([pos, q])

    def _train(self, ctx: Context, s: ElmState, msg: PoseEstimate) -> None:
        lam = self._interp(s, msg.t_sample_s)
        if lam is None:
            s.dropped_refs += 1
            return
        z = self._target(s, msg)
        ref_cov = np.asarray(msg.position_cov_mm2, dtype=float)
        s.reference_cov = ref_cov if np.all(np.isfinite(ref_cov)) else None
        s.pairs += 1
        training = self.p.train == "online" and msg.t_sample_s <= self.p.train_until_s
        if s.elm is None or training:
            s.recent.append((lam, z))
            if len(s.recent) > self.p.refit_pairs:
                s.recent.popleft()
        if s.elm is None:
            if len(s.recent) >= self.p.n_init:
                self._fit(s)
            return
        xn = (lam - s.mean) / s.std
        if not training:
            err = z - s.z_mean - s.elm.predict(xn)
        else:
            s.outside += int(np.max(np.abs(xn)) > self.p.refit_sigma)
            if s.outside >= self.p.refit_after:
                self._fit(s)
                s.refits += 1
                return
            err = s.elm.update(xn, z - s.z_mean)
            self._keep(s, xn)
        assert s.residual is not None
        s.residual.add(msg.t_sample_s, err[:3], s.reference_cov)

    def _fit(self, s: ElmState) -> None:
        """Normalisation, random RBF layer and batch LS (Eq. 6.25) on the kept pairs: the first
        N0 at initialisation, the last ``refit_pairs`` at a refit."""
        x = np.asarray([p[0] for p in s.recent])
        z = np.asarray([p[1] for p in s.recent])
        s.mean = x.mean(axis=0)
        std = x.std(axis=0)
        s.std = np.where(std > 1e-9, std, 1.0)  # a grating that never moved: no information
        s.z_mean = z.mean(axis=0)
        layer = RbfLayer.random(x.shape[1], self.p.n_hidden, s.rng, self.p.centre_spread,
                                self.p.width_scale)
        s.elm = RlsElm(layer, forgetting=self.p.forgetting, ridge=self.p.ridge)
        xn = (x - s.mean) / s.std
        s.elm.initialise(xn, z - s.z_mean)
        # Start the running residual from the leave-one-out errors of the batch fit (exact for
        # a ridge fit: e_i / (1 - h_ii), h_ii = phi_i^T P phi_i): the in-sample residual alone
        # would start over-confident. They are not low-passed: the reference's whole stated
        # covariance is their share of it.
        phi = layer(xn)
        h = np.einsum("ij,jk,ik->i", phi, s.elm.p, phi)
        e = (z[:, :3] - s.z_mean[:3] - phi @ s.elm.beta[:, :3]) / (1.0 - h)[:, None]
        ref = np.zeros((3, 3)) if s.reference_cov is None else s.reference_cov
        if s.residual is None:
            s.residual = RunningResidual(e.T @ e / len(e), self.p.residual_smoothing_s,
                                         self.p.residual_forgetting, self.p.max_white_gap_s,
                                         self.p.subtract_reference_noise, ref,
                                         self.p.reference_error_correlation_s)
        else:  # a refit: the low-pass goes on
            s.residual.restart(e.T @ e / len(e), ref)
        s.outside = 0
        s.kept_xn = np.zeros((self.p.refit_pairs, xn.shape[1]))
        s.kept_xn[:len(xn)] = xn
        s.kept_n = len(xn)
        spread_x = float(np.sqrt(np.sum(np.var(xn, axis=0))))
        spread_z = float(np.sqrt(np.sum(np.var(z[:, :3], axis=0))))
        s.gain_mm = spread_z / max(spread_x, 1e-12)


class FbgElm(Estimator):
    """Tip pose from helical FBG wavelengths by an online RBF ELM (registered as ``fbg_elm``)."""

    Params: ClassVar[type] = FbgElmParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        ctx.builder.add(FbgElmNode(name, params))
        ctx.builder.connect(ctx.output(params.peaks, f"estimators.{name}.peaks"),
                            f"{name}.peaks")
        ctx.builder.connect(ctx.output(params.reference, f"estimators.{name}.reference"),
                            f"{name}.reference")
        return {"pose": f"{name}.pose"}

    @classmethod
    def metrics(cls, name: str, params: Any, run: EstimateRun) -> dict[str, Any]:
        """The default scores (vs truth, after init), plus: vs the reference, a trivial
        baseline, the orientation error, when the ELM was initialised and how often it was
        refitted, and the truth-free slow share of its error (`fusion.error_share`)."""
        out = dict(super().metrics(name, params, run))
        pose_path = run.ports.get(name, {}).get("pose", f"{name}.pose")
        ref_name, _, ref_port = params.reference.rpartition(".")
        ref_path = run.ports.get(ref_name, {}).get(ref_port, params.reference)
        est = [m for m in run.messages(pose_path) if isinstance(m, PoseEstimate)]
        try:
            ref = [m for m in run.messages(ref_path) if isinstance(m, PoseEstimate)]
        except KeyError:
            ref = []
        out |= score(est, ref, run, run.start_s)
        out |= share_metrics(est, ref, run.start_s)
        st = run.states.get(name)
        if isinstance(st, ElmState):
            out["refits"] = float(st.refits)
        return out


def score(est: list[PoseEstimate], ref: list[PoseEstimate], run: EstimateRun,
          start_s: float) -> dict[str, float]:
    """ELM figures over estimates sampled after ``start_s`` (and after initialisation).

    ``init_t_s``: sample time of the first estimate; ``rmse_vs_reference_mm``: against the
    reference interpolated at the estimates' sample times; ``reference_rmse_mm``: the
    reference against truth (same times); ``baseline_mean_rmse_mm``: holding the mean true
    position (the trivial predictor it must beat); ``orientation_rmse_deg``.
    """
    out: dict[str, float] = {}
    if not est:
        return out
    out["init_t_s"] = float(est[0].t_sample_s)
    t = np.array([m.t_sample_s for m in est])
    keep = (t >= start_s) & run.covered(t)
    if not np.any(keep):
        return out
    t = t[keep]
    pos = np.stack([m.position_mm for m, k in zip(est, keep, strict=True) if k])
    rot = np.stack([m.rotation for m, k in zip(est, keep, strict=True) if k])
    true_pos, true_rot = run.truth_pose_at(t)
    rms = lambda e: float(np.sqrt(np.mean(np.sum(e ** 2, axis=1))))  # noqa: E731
    out["baseline_mean_rmse_mm"] = rms(true_pos - true_pos.mean(axis=0))
    dr = Rotation.from_matrix(np.einsum("nji,njk->nik", rot, true_rot)).magnitude()
    out["orientation_rmse_deg"] = float(np.degrees(np.sqrt(np.mean(dr ** 2))))
    if len(ref) >= 2:
        tr = np.array([m.t_sample_s for m in ref])
        pr = np.stack([m.position_mm for m in ref])
        inside = (t >= tr[0]) & (t <= tr[-1])
        if np.any(inside):
            at = np.column_stack([np.interp(t[inside], tr, pr[:, i]) for i in range(3)])
            out["rmse_vs_reference_mm"] = rms(pos[inside] - at)
            out["reference_rmse_mm"] = rms(at - true_pos[inside])
    return out
