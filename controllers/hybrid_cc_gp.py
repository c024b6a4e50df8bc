"""Hybrid controller: CC model first, plus an online GP error compensator (thesis §6.5).

Each control step k (triggered by a new target, 20 Hz in §6.6.3):

    dp*(k)   = p_target(k) - p(k)                                   desired displacement
    learn    x = [u(k-1), dz(k)],  y = dp_e(k) = dp*(k-1) - dp_r(k)  (Eq. 6.42, §6.5.2)
    compensate (k > N_c, t >= compensate_from_s):  dp~* = dp* + dp_e_hat * |dp*|  (Eq. 6.43)
    du       = J+ dp~* + (I - J+ J) beta (u0 - u(k))                (Eq. 6.39, ``cc_step``)
    u(k+1)   = u(k) + Kp du,  bounded by ``max_step`` and the limits (Eq. 6.40)

GP inputs and output, as §6.5.2 writes them: input x = [u(k-1)^T, dz(k)^T]^T (the stepper
positions (steps) before the step and the measured tip motion dz(k) = dp_r(k) = p(k) - p(k-1)
(mm) it produced); output y = dp_e(k) (mm), the desired displacement of that step minus the
motion it achieved (Eq. 6.42). At prediction time the motion is not measured yet; as in the LGPR
inverse model of §4.2 (trained on measured dz, queried with the desired dz*), the query uses the
motion the CC step is meant to make, dz* = Kp dp* (Eq. 6.40 in task space). The GP keeps the
newest ``n_max`` samples (N_r^max: the oldest is dropped), is refactorised on every step, and
its kernel hyperparameters are fitted by maximising the log marginal likelihood every
``refit_every`` steps (L-BFGS-B, at most ``refit_max_iter`` iterations: bounded cost). Eq. 6.43
multiplies dp_e by |dp*| (mm): with dp_e in mm that term is in mm^2, so by default
(``per_mm``) the GP learns dp_e per mm of |dp*| and Eq. 6.43 gives mm (``error_gain`` scales it).

Stepper-to-length map (Eq. 6.41 or §6.6.4): ``length_map = "linear"`` is the linear alpha of
Eq. 6.41; ``"spline"`` replaces it, once ``spline_samples`` steps are collected, by a cubic spline
per chamber (scipy ``CubicSpline``) fitted from data this controller collects online: each
feedback tip position is inverted through the nominal CC geometry to chamber elongations, which
are binned against that chamber's stepper position. No calibration file, no plant parameters.

``compensate = false`` gives the pure CC baseline in the same node (same feedback, same limits).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize

from controllers.cc_model import MODEL_ACTUATORS, bounded_step, cc_step
from controllers.lgpr import Hyper, kernel, neg_log_marginal_likelihood, pair_sq_diffs
from hil import kinematics
from hil.cc_models import ChamberCCModel, KinematicModel
from hil.components import AssemblyContext, Controller
from hil.messages import ActuatorCommand, ActuatorState, Target, TipPose
from hil.node import Context, Node

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class HybridParams:
    """Scenario table of the hybrid CC + GP controller (pneumatic 3-chamber robot)."""

    kp: float = 0.1
    """Proportional gain Kp of Eq. 6.40 (§6.6.3 tests 0.04, 0.06, 0.08, 0.10)."""
    beta: float = 0.1
    """Null-space gain beta of Eq. 6.39, pulling u towards its initial value u0."""
    length_mm: float = 90.0
    """Bendable length the CC model assumes (mm), nominal."""
    chamber_offset_mm: float = 4.0
    """Chamber offset d (mm), nominal."""
    steps_per_mm: tuple[float, float, float] = (100.0, 100.0, 100.0)
    """Linear stepper map alpha of Eq. 6.41 (steps/mm), nominal."""
    max_step: tuple[float, ...] = ()
    """Largest change of each stepper per control step (steps); empty = unbounded."""
    compensate: bool = True
    """Add the GP compensator (Eq. 6.43) after N_c samples; false = pure CC control."""
    n_max: int = 200
    """N_r^max: the GP keeps the newest n_max samples (the oldest is dropped)."""
    n_c: int = 100
    """N_c (<= n_max): samples collected under CC control before compensation starts."""
    compensate_from_s: float = 0.0
    """Compensation also waits until this simulated time (s): §6.6.4 runs the whole first cycle
    under CC control while the GP collects data, and compensates from cycle 2 on."""
    refit_every: int = 100
    """Steps between marginal-likelihood fits of the kernel hyperparameters."""
    refit_max_iter: int = 30
    """L-BFGS-B iterations per hyperparameter fit (bounds its cost)."""
    error_gain: float = 1.0
    """Factor on the compensation term dp_e |dp*| of Eq. 6.43 (1 = as printed)."""
    per_mm: bool = True
    """Learn dp_e per mm of |dp*| (dp_e / |dp*|), so that Eq. 6.43's product dp_e |dp*| is in
    mm; false = dp_e in mm as Eq. 6.42 prints it (then Eq. 6.43 is in mm^2)."""
    length_map: Literal["linear", "spline"] = "linear"
    """Eq. 6.41 linear alpha, or the §6.6.4 cubic spline fitted online."""
    spline_samples: int = 200
    """Control steps collected before the spline replaces the linear map."""
    spline_knots: int = 8
    """Knots per chamber of the spline (quantile bins of the collected stepper positions)."""

    def __post_init__(self) -> None:
        if not self.kp > 0:
            raise ValueError(f"kp must be > 0, got {self.kp}")
        if self.beta < 0:
            raise ValueError(f"beta must be >= 0, got {self.beta}")
        if any(s <= 0 for s in self.max_step):
            raise ValueError(f"max_step values must be > 0, got {self.max_step}")
        if self.n_max < 2:
            raise ValueError(f"n_max must be >= 2, got {self.n_max}")
        if not 1 <= self.n_c <= self.n_max:
            raise ValueError(f"n_c must be in [1, n_max={self.n_max}], got {self.n_c}")
        if not (self.compensate_from_s >= 0 and math.isfinite(self.compensate_from_s)):
            raise ValueError(f"compensate_from_s must be a time >= 0 s, got "
                             f"{self.compensate_from_s}")
        if self.refit_every < 1 or self.refit_max_iter < 1:
            raise ValueError("refit_every and refit_max_iter must be >= 1")
        if self.error_gain < 0:
            raise ValueError(f"error_gain must be >= 0, got {self.error_gain}")
        if self.spline_knots < 4 or self.spline_samples < 2 * self.spline_knots:
            raise ValueError("spline_knots must be >= 4 and spline_samples >= 2 * spline_knots")
        ChamberCCModel(self.length_mm, self.chamber_offset_mm, self.steps_per_mm)  # its checks


# ----------------------------------------------------------------------------- online GP
class OnlineGP:
    """GP regression on a sliding window of the newest ``n_max`` samples (§6.5.2).

    The posterior is refactorised after every ``add`` (exact GP on the window, a Cholesky
    factorisation when next asked to predict); the kernel (signal variance x ARD RBF + white
    noise, one kernel for the 3 outputs, outputs standardised) is refitted by maximising the log
    marginal likelihood every ``refit_every`` samples, warm-started from the last fit, with
    ``max_iter`` L-BFGS-B iterations at most (analytic gradient, `lgpr.neg_log_marginal_
    likelihood`). Inputs are divided by ``input_scale`` so that the length-scale bounds fit
    every column. Bounds: signal variance 1e-3..1e3, lengths 1e-2..1e2, noise variance
    1e-5..10 (standardised units).
    """

    def __init__(self, n_inputs: int, n_max: int, refit_every: int, max_iter: int,
                 input_scale: FloatArray) -> None:
        self.n_max, self.refit_every, self.max_iter = n_max, refit_every, max_iter
        self.input_scale = np.asarray(input_scale, dtype=float)
        self.x: deque[FloatArray] = deque(maxlen=n_max)
        self.y: deque[FloatArray] = deque(maxlen=n_max)
        # theta = log(signal std, lengths, noise std): variance 1, lengths 1, noise var 0.1
        self.theta = Hyper(1.0, np.ones(n_inputs), math.sqrt(0.1)).theta()
        self.bounds = ([(0.5 * math.log(1e-3), 0.5 * math.log(1e3))]
                       + [(math.log(1e-2), math.log(1e2))] * n_inputs
                       + [(0.5 * math.log(1e-5), 0.5 * math.log(1e1))])
        self.n_added = 0
        self.n_fits = 0
        self._posterior: tuple[FloatArray, FloatArray, FloatArray, FloatArray] | None = None

    def __len__(self) -> int:
        return len(self.x)

    @property
    def hyper(self) -> Hyper:
        """The kernel's current hyperparameters (standardised outputs, scaled inputs)."""
        return Hyper.from_theta(self.theta)

    def add(self, x: FloatArray, y: FloatArray) -> None:
        """Append one sample (the oldest beyond n_max is dropped); refit the kernel when due."""
        self.x.append(np.asarray(x, dtype=float) / self.input_scale)
        self.y.append(np.asarray(y, dtype=float))
        self.n_added += 1
        self._posterior = None
        if len(self.x) >= 2 and (self.n_fits == 0 or self.n_added % self.refit_every == 0):
            xs, ys = np.array(self.x), self._standardised()[0]
            res = minimize(neg_log_marginal_likelihood, self.theta, args=(xs, ys,
                           pair_sq_diffs(xs)), jac=True, method="L-BFGS-B", bounds=self.bounds,
                           options={"maxiter": self.max_iter})
            if np.all(np.isfinite(res.x)):
                self.theta = np.asarray(res.x, dtype=float)
            self.n_fits += 1

    def _standardised(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The window's outputs standardised per column, with their mean and std."""
        y = np.array(self.y)
        mu, sd = y.mean(axis=0), y.std(axis=0)
        sd = np.where(sd > 0, sd, 1.0)
        return (y - mu) / sd, mu, sd

    def _factorise(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Window inputs, Cholesky-solved weights and the output mean / std."""
        x, h = np.array(self.x), self.hyper
        y, mu, sd = self._standardised()
        k = kernel(x, x, h) + (h.noise_std ** 2 + 1e-10) * np.eye(len(x))
        alpha = cho_solve(cho_factor(k, lower=True), y)
        return x, alpha, mu, sd

    def predict(self, x: FloatArray) -> FloatArray:
        """Posterior mean at one input (n_outputs,) on the current window; zeros before the
        first kernel fit."""
        if self.n_fits == 0:
            return np.zeros(np.asarray(self.y[0]).shape if self.y else 3)
        if self._posterior is None:
            self._posterior = self._factorise()
        xs, alpha, mu, sd = self._posterior
        kq = kernel((np.asarray(x, dtype=float) / self.input_scale)[None], xs, self.hyper)
        return np.asarray(mu + sd * (kq @ alpha)[0])


# --------------------------------------------------- stepper -> length map (§6.6.4)
def tip_to_elongations(p_mm: FloatArray, length_mm: float, chamber_offset_mm: float) -> FloatArray:
    """Chamber elongations (3,) mm of the CC arc through the tip position p (inverse Eq. 3.2).

    For a CC arc in its bending plane, tan(theta/2) = r / z with r the radial distance, and
    the arc length is z theta / sin(theta); Eq. 3.12-3.14 then give the chamber lengths.
    """
    x, y, z = (float(v) for v in p_mm)
    r = math.hypot(x, y)
    theta = 2.0 * math.atan2(r, z)
    arc = z if theta < 1e-9 else z * theta / math.sin(theta)
    phi = math.atan2(y, x) if r > 0 else 0.0
    lengths = kinematics.config_to_chamber_lengths(theta / arc, phi, arc, chamber_offset_mm)
    return lengths - length_mm


def fit_length_splines(steps: FloatArray, elongation_mm: FloatArray,
                       knots: int) -> list[CubicSpline | None]:
    """One cubic spline elongation(steps) per chamber from samples (n, 3), (n, 3).

    The samples are binned at quantiles of each chamber's stepper positions (``knots`` bins),
    averaged per bin and made non-decreasing (a chamber does not shorten as its syringe
    pushes); the spline interpolates the bin means. A chamber whose positions cover fewer
    than 4 distinct bins keeps the linear map (None).
    """
    out: list[CubicSpline | None] = []
    for i in range(steps.shape[1]):
        q, e = steps[:, i], elongation_mm[:, i]
        edges = np.unique(np.quantile(q, np.linspace(0, 1, knots + 1)))
        if len(edges) < 5:
            out.append(None)
            continue
        idx = np.clip(np.searchsorted(edges, q, side="right") - 1, 0, len(edges) - 2)
        qs = np.array([q[idx == b].mean() for b in range(len(edges) - 1) if np.any(idx == b)])
        es = np.array([e[idx == b].mean() for b in range(len(edges) - 1) if np.any(idx == b)])
        order = np.argsort(qs)
        qs, es = qs[order], np.maximum.accumulate(es[order])
        keep = np.concatenate([[True], np.diff(qs) > 1e-6])
        if np.count_nonzero(keep) < 4:
            out.append(None)
            continue
        out.append(CubicSpline(qs[keep], es[keep], bc_type="natural"))
    return out


@dataclass(frozen=True)
class SplineChamberModel:
    """CC model with chamber length l_i = l0 + S_i(q_i) (§6.6.4) instead of Eq. 6.41.

    Outside the fitted range each spline is continued linearly with its end slope; the slope
    is floored at a tenth of the nominal 1/alpha so the Jacobian never loses rank.
    """

    length_mm: float
    chamber_offset_mm: float
    steps_per_mm: tuple[float, float, float]
    splines: tuple[CubicSpline | None, ...]

    def _elong_and_slope(self, q: FloatArray) -> tuple[FloatArray, FloatArray]:
        e, s = np.empty(3), np.empty(3)
        for i, sp in enumerate(self.splines):
            nominal = 1.0 / self.steps_per_mm[i]
            if sp is None:
                e[i], s[i] = q[i] * nominal, nominal
                continue
            lo, hi = float(sp.x[0]), float(sp.x[-1])
            qc = min(max(float(q[i]), lo), hi)
            slope = max(float(sp(qc, 1)), 0.1 * nominal)
            e[i] = float(sp(qc)) + slope * (float(q[i]) - qc)
            s[i] = slope
        return e, s

    def tip_position_mm(self, q: FloatArray) -> FloatArray:
        e, _ = self._elong_and_slope(np.asarray(q, float))
        return kinematics.chamber_lengths_tip_position(self.length_mm + e, self.chamber_offset_mm)

    def jacobian(self, q: FloatArray) -> FloatArray:
        e, slope = self._elong_and_slope(np.asarray(q, float))
        j_len = kinematics.chamber_lengths_jacobian(self.length_mm + e, self.chamber_offset_mm)
        return j_len * slope[None, :]


# ----------------------------------------------------------------------------- the node
class HybridNode(Node):
    """Hybrid CC + GP controller node (Eq. 6.39-6.43, §6.6.4)."""

    def __init__(self, name: str, params: HybridParams, u0: FloatArray, lower: FloatArray,
                 upper: FloatArray) -> None:
        super().__init__(name)
        self.params = params
        self.u0, self.lower, self.upper = u0, lower, upper
        self.max_step = np.asarray(params.max_step) if params.max_step else np.full(len(u0), np.inf)
        self.declare_input("feedback", TipPose)
        self.declare_input("target", Target, on_message=self._on_target)
        self.declare_input("actuator_state", ActuatorState, required=False)
        self.declare_output("command", ActuatorCommand)

    def initial_state(self, rng: np.random.Generator) -> Any:
        p = self.params
        scale = np.concatenate([np.maximum(self.upper - self.lower, 1.0), np.ones(3)])
        model: KinematicModel = ChamberCCModel(p.length_mm, p.chamber_offset_mm, p.steps_per_mm)
        return {"u": self.u0.copy(), "last": None, "model": model, "spline_fitted": False,
                "gp": OnlineGP(6, p.n_max, p.refit_every, p.refit_max_iter, scale),
                "samples_u": [], "samples_e": [], "compensating": False}

    def _maybe_fit_spline(self, st: dict[str, Any], u: FloatArray, p_mm: FloatArray) -> None:
        p = self.params
        if p.length_map != "spline" or st["spline_fitted"]:
            return
        st["samples_u"].append(u.copy())
        st["samples_e"].append(tip_to_elongations(p_mm, p.length_mm, p.chamber_offset_mm))
        if len(st["samples_u"]) >= p.spline_samples:
            splines = fit_length_splines(np.array(st["samples_u"]), np.array(st["samples_e"]),
                                         p.spline_knots)
            st["model"] = SplineChamberModel(p.length_mm, p.chamber_offset_mm, p.steps_per_mm,
                                             tuple(splines))
            st["spline_fitted"] = True

    def _on_target(self, ctx: Context, msg: Any) -> None:
        feedback = ctx.latest("feedback")
        if not isinstance(feedback, TipPose) or not np.all(np.isfinite(feedback.position_mm)):
            return  # no feedback yet: hold
        st, p = ctx.state, self.params
        measured = ctx.latest("actuator_state")
        u = np.asarray(measured.position, dtype=float) if isinstance(measured, ActuatorState) \
            and np.all(np.isfinite(measured.position)) else st["u"]
        pos = np.asarray(feedback.position_mm, dtype=float)
        dp_star = np.asarray(msg.position_mm, dtype=float) - pos
        gp: OnlineGP = st["gp"]
        if st["last"] is not None:  # the sample of the previous step (Eq. 6.42)
            u_prev, p_prev, dp_star_prev = st["last"]
            dz = pos - p_prev
            if p.compensate:
                dp_e = dp_star_prev - dz  # Eq. 6.42
                if p.per_mm:
                    dp_e = dp_e / max(float(np.linalg.norm(dp_star_prev)), 1e-6)
                gp.add(np.concatenate([u_prev, dz]), dp_e)
        self._maybe_fit_spline(st, u, pos)
        st["last"] = (u.copy(), pos, dp_star)
        dp_cmd = dp_star
        st["compensating"] = (p.compensate and gp.n_added >= p.n_c
                              and ctx.time_s >= p.compensate_from_s)
        if st["compensating"]:  # Eq. 6.43, queried with the motion this step is to make
            dp_e = gp.predict(np.concatenate([u, p.kp * dp_star]))
            dp_cmd = dp_star + p.error_gain * dp_e * float(np.linalg.norm(dp_star))
        u_next = bounded_step(u, cc_step(st["model"], u, pos, pos + dp_cmd, self.u0, p.kp, p.beta),
                              self.max_step, self.lower, self.upper)
        st["u"] = u_next
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s, position=u_next))


class HybridCCGPController(Controller):
    """CC model control plus an online GP error compensator (§6.5, Eq. 6.39-6.43)."""

    Params = HybridParams

    @classmethod
    def create(cls, name: str, params: Any, ctx: AssemblyContext) -> Node:
        plant = cls.require_plant(ctx, f"controller {name!r} (hybrid_cc_gp)",
                                  MODEL_ACTUATORS["pneumatic_3ch"])
        cls.check_per_actuator(params.max_step, plant, "controller.max_step")
        return HybridNode(name, params, np.array(plant.initial_position, dtype=float),
                          np.array(plant.lower_limits, dtype=float),
                          np.array(plant.upper_limits, dtype=float))


# ------------------------------------------- Tables 6.1 / 6.2 (``hil bench thesis.ch6-hybrid``)
#: The thesis's figures (§6.6.3): Kp -> (tracking model, hybrid, deviation model, hybrid) mm.
THESIS_TABLES = {
    "ch6-hybrid-pentagram": ("Table 6.1", {0.04: (16.942, 2.305, 3.646, 0.696),
                                           0.06: (9.351, 1.461, 2.252, 0.492),
                                           0.08: (4.541, 1.050, 1.461, 0.384),
                                           0.10: (2.986, 0.929, 1.057, 0.361)}),
    "ch6-hybrid-circle": ("Table 6.2", {0.04: (28.910, 2.864, 22.043, 1.311),
                                        0.06: (24.979, 6.132, 15.101, 2.476),
                                        0.08: (15.868, 4.655, 6.211, 1.294),
                                        0.10: (5.874, 2.803, 2.087, 0.445)}),
}


def kp_rows(runs: dict[str, tuple[Any, dict[str, float]]]) -> list[tuple[float, dict[str, float],
                                                                         dict[str, float]]]:
    """(Kp, CC metrics, hybrid metrics) per Kp, from runs name -> (scenario, metrics).

    Each run's Kp and mode are read from its own controller table (main run and variants
    alike), so a ``--set controller.kp=...`` shows up under its Kp.
    """
    by_kp: dict[float, dict[bool, dict[str, float]]] = {}
    for scen, m in runs.values():
        params = scen.controller.params
        if isinstance(params, HybridParams):
            by_kp.setdefault(round(params.kp, 6), {})[params.compensate] = m
    return [(kp, pair[False], pair[True]) for kp, pair in sorted(by_kp.items())
            if False in pair and True in pair]


def format_table(title: str, rows: list[tuple[float, dict[str, float], dict[str, float]]],
                 thesis: dict[float, tuple[float, float, float, float]] | None = None) -> str:
    """Table 6.1 / 6.2 in the thesis's layout: mean tracking error and path deviation (mm),
    model vs hybrid, improvement = 1 - hybrid / model; the thesis's improvement beside it."""
    lines = [title, "", "Kp    | Tracking error: Model  Hybrid  Improvement (thesis) "
             "| Path deviation: Model  Hybrid  Improvement (thesis)"]
    for kp, cc, hy in rows:
        cells = []
        for j, key in enumerate(("tracking_error_mean_mm", "path_deviation_mean_mm")):
            model, hybrid = cc[key], hy[key]
            ref = thesis.get(kp) if thesis else None
            ref_pct = f"({100 * (1 - ref[2 * j + 1] / ref[2 * j]):.1f} %)" if ref else ""
            cells.append(f"{model:7.3f} {hybrid:7.3f}  {100 * (1 - hybrid / model):6.1f} % "
                         f"{ref_pct:>10}")
        lines.append(f"{kp:.2f}  |                {cells[0]}  |                 {cells[1]}")
    return "\n".join(lines)


def bench_main(argv: list[str]) -> int:
    """Tables 6.1 / 6.2: CC vs hybrid at each Kp, ch6-hybrid-pentagram and -circle."""
    import argparse

    from hil.run import run_with_variants
    from hil.scenario.loader import load

    ap = argparse.ArgumentParser(prog="hil bench thesis.ch6-hybrid", description=__doc__)
    ap.add_argument("--scenario", choices=sorted(THESIS_TABLES), action="append",
                    help="only this scenario (repeatable); default both")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: shorter paths and durations (figures not comparable)")
    ap.add_argument("--set", dest="overrides", action="append", default=[],
                    metavar="KEY=VALUE", help="scenario override, as for hil run")
    args = ap.parse_args(argv)
    quick = ["duration_s=24", "reference.period_s=8", "metrics.start_s=16", "controller.n_c=60",
             "controller.refit_every=60"] if args.quick else []
    for name in args.scenario or sorted(THESIS_TABLES, reverse=True):
        sc = load(name, [*quick, *args.overrides])
        main, variants = run_with_variants(sc)
        runs = {"": (sc, main.metrics)} | {n: (sc.variants[n], r.metrics)
                                           for n, r in variants.items()}
        title, thesis = THESIS_TABLES[name]
        print(format_table(f"{title} ({name}, seed {sc.seed}, feedback {sc.feedback}; mean, mm, "
                           f"from t = {sc.metrics.start_s:g} s)", kp_rows(runs), thesis))
        print()
    return 0
