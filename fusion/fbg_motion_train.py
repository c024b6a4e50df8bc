"""``hil calibrate fbg-motion``: fit the FBG motion network of Eq. 6.4 (thesis §6.2.2.1).

Runs a training sweep in simulated time through the devices: the soft robot plays a predefined
actuation sequence U (Eq. 6.1; the ``scripted`` controller, open loop, no feedback) while the
tip camera looks at a feature-rich target and the helical fiber streams its peaks. Template
matching (`fusion.template_motion`, the same block size, search window and step as the task
that uses the model) gives the motion labels dz(i), the FBG scans at the same step ends give
(d_lambda(i), lambda(i)) (`fusion.fbg_motion.FbgCameraPairs`). Labels a lab would not trust are
dropped (`usable`: the approach to the sweep's start, matches clipped at the search limit).
An sklearn ``MLPRegressor`` (tanh) is fitted on the first 80 % of the steps, each also walked
back (`reversed_steps`), and its residual on the last 20 % becomes the estimate's covariance.
The model file is JSON (`FbgMotionModel`).

The sweep (`ActuationSweep`). The thesis predefines U "to cover the whole workspace", and the
network's input (d_lambda, lambda) is where the robot is AND how far and which way it moves in
one step, so the sweep must cover both. Measured on ch6-liver (seed 1, from the path's start,
template-only and FBG-enhanced closed loops, and the estimation half): tip within 10.6 mm of
the axis (bend <= 16.7 deg), differential actuation within 279 steps of the common mode,
common mode 499-581 steps; true image steps 1.7-17.6 px per 0.598 s step (median 7.9-8.8 px,
up to 19.5 px in the lead-in), in every direction. The earlier sweep, a 3:4 Lissajous of
+-13 mm tip positions at constant speed (240 s), covered the places (tip radius up to 17.9 mm)
but one step size only (12.0-13.1 px, 10-99 %) and few headings per place: the network read
every step as ~12 px (2.2x the true motion below 4 px, 1.3x at 7-9 px; per-step error
1.9 / 2.4 px rms on the closed loop against its 0.80 / 1.00 px held out). Now a seeded random
walk in actuation space: a disc of 350 steps of differential actuation (279 + 25 %), common
mode 480-580 steps, speeds uniform in 0-60 steps/s (0 to ~26 px per step), headings uniform,
segments of 1.2-4.8 s; 1200 s (about 2000 steps, five times the Lissajous's, for 32 inputs
over every speed and heading; about 3 minutes here). It covered tip radius <= 13.1 mm and
true steps 2.0-24.6 px (5-95 %); held-out residual 0.90 / 0.86 px. ``info.coverage`` records
that (from truth, a diagnostic never fitted), beside the settings.

Training view: by default the ``pattern`` card (a printed random-speckle target) at 30 mm, the
liver's working distance, as a lab would place it: template matching is good there AND the
image motion per unit of bend is the one the task sees (it scales with 1/depth, so a network
trained at 150 mm mis-scales motion seen at 30 mm). ``--scene`` / ``--scene-distance-mm``
train elsewhere (the lego texture at 150 mm, the thesis's LEGO set-up; at 30 mm the lego is
magnified into flat bricks and template matching fails). The file's ``info`` records the
settings, and, as a diagnostic never used in the fit, ``label_error_px``: the labels' per-step
RMS error against the true image motion of the centre-ray scene point (what the estimates are
scored on); about 0.9 px on the card at 30 mm, mostly because the tracked block follows its
feature off the image centre (and stops by the border), where a rotation moves the image a
little differently (0.55 px when the block was sent back to the centre at the border).

Also runnable as ``python -m fusion.fbg_motion_train``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from fusion.fbg_motion import FbgMotionModel, FbgMotionPair
from fusion.motion_fusion import true_step_motion
from fusion.template_motion import TemplateMotionParams
from hil.argtypes import non_negative_float, non_negative_int, positive_float, size_list
from hil.errors import HilError
from hil.messages import FloatArray

#: The soft robot of the training sweep (and of ch6-liver / ch6-wind), mm.
ROBOT_LENGTH_MM = 90.0
#: Scoring only: focal length of the true camera (px), for the label diagnostic.
TRUTH_FOCAL_PX = TemplateMotionParams.truth_focal_px

SCENARIO = """\
name = "fbg-motion-train"
description = "FBG motion network training sweep (written by hil calibrate fbg-motion)"
seed = {seed}
duration_s = {duration_s}
physics_rate_hz = 1000.0
feedback = "ground_truth"

[plant]
type = "soft_pneumatic_3ch"
length_mm = {length_mm}
chamber_offset_mm = 4.0
body = "rod"

[plant.actuation_map]
steps_per_mm = [100.0, 100.0, 100.0]
law = "linear"

[controller]
type = "scripted"
waypoints = {waypoints}
max_step = [50.0, 50.0, 50.0]

[devices.fbg]
type = "fbg_interrogator"
fiber = "helical_16"
rate_hz = 100.0

[devices.camera]
type = "tip_camera"
scene = "{scene}"
scene_distance_mm = {scene_distance_mm}
rate_hz = 30.0

[estimators.template]
type = "template_motion"
min_interval_s = {step_s}

[estimators.pairs]
type = "fbg_camera_pairs"
camera = "template.motion"

[reference]
path = "circle"
mode = "waypoints"
rate_hz = 20.0

[metrics]
tracking_error = false
path_deviation = false
per_cycle = false
"""


#: Zero-sum plane of the 3 chambers (orthonormal rows): actuation minus its common mode.
DIFFERENTIAL_BASIS = np.array([[1.0, -0.5, -0.5], [0.0, 0.5 * math.sqrt(3), -0.5 * math.sqrt(3)]]
                              ) * math.sqrt(2.0 / 3.0)


@dataclass(frozen=True)
class ActuationSweep:
    """The predefined actuation sequence U of Eq. 6.1: a seeded random walk of set-points.

    From the robot's rest (0 steps) it extends straight to ``start_steps`` by ``settle_s``
    (the task's pre-extension), then walks: every segment (``segment_s`` long, drawn uniformly)
    heads in a random direction of the chambers' zero-sum plane (which bends the robot) at a
    speed drawn uniformly in [0, ``max_speed_steps_s``], inside a disc of ``radius_steps``
    around the common mode, while the common mode walks inside ``common_steps`` at up to
    ``common_speed_steps_s``. A walk that would leave the disc turns back towards its centre.
    Uniform speeds give template steps from rest to the fastest; random headings, every
    direction at every place (a fixed figure crosses each place in only a few directions).
    """

    radius_steps: float = 350.0
    common_steps: tuple[float, float] = (480.0, 580.0)
    max_speed_steps_s: float = 60.0
    common_speed_steps_s: float = 15.0
    segment_s: tuple[float, float] = (1.2, 4.8)
    start_steps: float = 500.0
    settle_s: float = 6.0

    def waypoints(self, duration_s: float, seed: int) -> FloatArray:
        """Rows [t_s, u_1, u_2, u_3] (s, steps) for the `scripted` controller."""
        rng = np.random.default_rng(seed)
        lo, hi = self.common_steps
        t = self.settle_s - 1.0
        d, c = np.zeros(2), float(np.clip(self.start_steps, lo, hi))
        rows = [[0.0, 0.0, 0.0, 0.0], [t, *(c + d @ DIFFERENTIAL_BASIS)]]
        while t < duration_s:
            dt = float(rng.uniform(*self.segment_s))
            heading = rng.uniform(0.0, 2 * math.pi)
            step = rng.uniform(0.0, self.max_speed_steps_s) * dt * np.array(
                [math.cos(heading), math.sin(heading)])
            if np.linalg.norm(d + step) > self.radius_steps:  # turn back towards the centre
                step = -np.linalg.norm(step) * d / max(float(np.linalg.norm(d)), 1e-9)
            d = d + step
            c = float(np.clip(c + rng.uniform(-1, 1) * self.common_speed_steps_s * dt, lo, hi))
            t += dt
            rows.append([t, *(c + d @ DIFFERENTIAL_BASIS)])
        return np.array(rows)


@dataclass(frozen=True)
class PushSweep:
    """Optional lateral tip loads during the sweep (not the thesis's: its sweep had none).

    A seeded random sequence of force targets: every segment (``segment_s`` long, drawn
    uniformly) a force across the robot axis (base x-y plane) of random heading and magnitude
    uniform in [0, ``max_force_n``], reached from the previous target over ``ramp_s``: slow,
    so that template matching still labels the motion (§6.2.2.1's "slow and smooth
    manipulation"). Written as ``push`` disturbances that each add the change of target (they
    sum in the plant), so the force moves smoothly, with no snap a template could not follow.
    ``max_force_n`` = 0 (the default) gives none. Its own random stream: the actuation walk
    of a seed is the same with or without pushes.
    """

    max_force_n: float = 0.0
    segment_s: tuple[float, float] = (5.0, 10.0)
    ramp_s: float = 4.0
    start_s: float = 6.0

    def pushes(self, duration_s: float, seed: int) -> list[tuple[float, float, float]]:
        """Rows (start_s, fx_n, fy_n): each a change of the lateral force target."""
        if self.max_force_n <= 0:
            return []
        rng = np.random.default_rng([seed, 1])
        t, last, rows = self.start_s, np.zeros(2), []
        while t < duration_s:
            heading = rng.uniform(0.0, 2 * math.pi)
            target = rng.uniform(0.0, self.max_force_n) * np.array(
                [math.cos(heading), math.sin(heading)])
            rows.append((t, *(float(v) for v in target - last)))
            last = target
            t += float(rng.uniform(*self.segment_s))
        return rows

    def toml(self, duration_s: float, seed: int) -> str:
        """The ``[[disturbances]]`` tables of the pushes (empty without)."""
        return "".join(
            f'\n[[disturbances]]\nkind = "push"\nstart_s = {t:.4f}\nend_s = {duration_s + 1.0}\n'
            f"force_n = [{fx:.6f}, {fy:.6f}, 0.0]\nramp_s = {self.ramp_s}\n"
            for t, fx, fy in self.pushes(duration_s, seed))


@dataclass(frozen=True)
class Sweep:
    """What a training sweep logged: the pairs, and (diagnostic only) the true motion."""

    pairs: list[FbgMotionPair]
    true_dz_px: FloatArray
    """(n, 2) px: the true image motion of the centre-ray scene point over each pair's step
    (the quantity the estimates are scored on; NaN without truth). Reported, never fitted: a
    lab has no such truth, so it only says how good the "ground truth" of §6.2.2.1 was."""
    tip_mm: FloatArray
    """(n, 3) mm: the true tip position at each pair's end (NaN without truth); reported as
    the workspace the sweep covered, never fitted."""

    def label_error_px(self, keep: Sequence[bool]) -> FloatArray:
        """Per-axis RMS (2,) px of label minus true motion over the kept pairs."""
        k = np.asarray(keep, dtype=bool)
        res = np.stack([p.dz_px for p in self.pairs])[k] - self.true_dz_px[k]
        res = res[np.all(np.isfinite(res), axis=1)]
        return np.sqrt(np.mean(res**2, axis=0)) if len(res) else np.full(2, np.nan)

    def coverage(self, keep: Sequence[bool]) -> dict[str, float]:
        """Diagnostic: the kept steps' tip radius off the axis (mm) and true image step (px)."""
        k = np.asarray(keep, dtype=bool)
        radius = np.hypot(self.tip_mm[k, 0], self.tip_mm[k, 1])
        step = np.linalg.norm(self.true_dz_px[k], axis=1)
        radius, step = radius[np.isfinite(radius)], step[np.isfinite(step)]
        if not len(radius) or not len(step):
            return {}
        p5, p50, p95 = np.percentile(step, [5, 50, 95])
        return {"tip_radius_max_mm": float(radius.max()),
                "tip_radius_p95_mm": float(np.percentile(radius, 95)),
                "true_step_p5_px": float(p5), "true_step_p50_px": float(p50),
                "true_step_p95_px": float(p95), "true_step_max_px": float(step.max())}


def collect_pairs(duration_s: float, seed: int, scene: str, scene_distance_mm: float,
                  step_s: float, sweep: ActuationSweep, workdir: Path,
                  push: PushSweep | None = None) -> Sweep:
    """Run the training sweep in simulated time; the (camera step, FBG) pairs it logged."""
    from hil.estimates import EstimateRun
    from hil.progress import sim_progress
    from hil.runtime import Runtime, make_clock
    from hil.scenario.assemble import ESTIMATE_LOG, assemble
    from hil.scenario.loader import load

    rows = sweep.waypoints(duration_s, seed)
    waypoints = "[" + ", ".join("[" + ", ".join(f"{v:.4f}" for v in r) + "]" for r in rows) + "]"
    toml = workdir / "fbg-motion-train.toml"
    toml.write_text(SCENARIO.format(seed=seed, duration_s=duration_s, scene=scene,
                                    scene_distance_mm=scene_distance_mm, step_s=step_s,
                                    waypoints=waypoints, length_mm=ROBOT_LENGTH_MM)
                    + (push.toml(duration_s, seed) if push is not None else ""))
    sc = load(str(toml))
    assembly = assemble(sc)
    runtime = Runtime(assembly.graph, make_clock(False), sc.seed)
    with sim_progress("fbg-motion training sweep", sc.duration_s) as progress:
        runtime.run(sc.duration_s, progress)
    log = runtime.contexts[ESTIMATE_LOG].state
    pairs = [m for m in log.messages["pairs.pairs"] if isinstance(m, FbgMotionPair)]
    run = EstimateRun(log.messages, log.truth, None, {}, {})  # type: ignore[arg-type]
    true = np.full((len(pairs), 2), np.nan)
    tip = np.full((len(pairs), 3), np.nan)
    if pairs and len(run.truth_t_s) >= 2:
        t_end = np.array([p.t_sample_s for p in pairs])
        true = true_step_motion(run.truth_pose_at, np.array([p.t_previous_s for p in pairs]),
                                t_end, ROBOT_LENGTH_MM + scene_distance_mm, TRUTH_FOCAL_PX)
        tip = run.truth_pose_at(t_end)[0]
    return Sweep(pairs, true, tip)


def usable(pairs: Sequence[FbgMotionPair], settle_s: float, search_px: int) -> list[bool]:
    """Which pairs a lab would keep as labels (§6.2.2.1, "slow and smooth manipulation"):
    steps after the approach to the sweep's start (``settle_s``), and matches inside the search
    window (a label at the search limit, ``|dz| >= search_px``, is clipped motion, not motion)."""
    return [p.t_previous_s >= settle_s - 1e-9 and float(np.max(np.abs(p.dz_px))) < search_px
            for p in pairs]


def features(pairs: Sequence[FbgMotionPair]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(d_lambda (n, L) pm, lambda (n, L) pm, dz (n, 2) px) of training pairs."""
    lam = np.stack([p.lambda_pm for p in pairs])
    prev = np.stack([p.previous_lambda_pm for p in pairs])
    dz = np.stack([p.dz_px for p in pairs])
    return lam - prev, lam, dz


def reversed_steps(d_lambda_pm: FloatArray, lambda_pm: FloatArray,
                   dz_px: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Each step walked back: from lambda to lambda - d_lambda the image moves by -dz.

    The same measurements read in the other direction (no new data): with them a motion
    model cannot keep an offset M(0, lambda) != 0, which would add up to a drift on every
    closed path (and with the robot at rest)."""
    return -d_lambda_pm, lambda_pm - d_lambda_pm, -dz_px


def fit(d_lambda_pm: FloatArray, lambda_pm: FloatArray, dz_px: FloatArray, step_s: float,
        hidden: tuple[int, ...] = (32, 32), seed: int = 0,
        validation_fraction: float = 0.2, reverse: bool = True) -> FbgMotionModel:
    """Fit M of Eq. 6.4 on standardised inputs; residual RMS on the last steps held out.

    ``reverse``: fit on the steps and on the same steps walked back (`reversed_steps`); the
    held-out steps are never reversed nor fitted."""
    from sklearn.neural_network import MLPRegressor

    x = np.hstack([d_lambda_pm, lambda_pm])
    n = len(x)
    if n < 20:
        raise HilError(f"fbg-motion: only {n} training steps; expected at least 20 "
                       "(a longer --duration-s?)")
    n_fit = max(int(round(n * (1 - validation_fraction))), 10)
    x_fit, y_fit = x[:n_fit], dz_px[:n_fit]
    if reverse:
        back = reversed_steps(d_lambda_pm[:n_fit], lambda_pm[:n_fit], dz_px[:n_fit])
        x_fit = np.vstack([x_fit, np.hstack(back[:2])])
        y_fit = np.vstack([y_fit, back[2]])
    x_mean, x_std = x_fit.mean(axis=0), x_fit.std(axis=0)
    x_std = np.where(x_std > 1e-9, x_std, 1.0)
    y_mean, y_std = y_fit.mean(axis=0), y_fit.std(axis=0)
    y_std = np.where(y_std > 1e-9, y_std, 1.0)
    net = MLPRegressor(hidden_layer_sizes=hidden, activation="tanh", alpha=1e-3,
                       max_iter=3000, tol=1e-6, random_state=seed)
    net.fit((x_fit - x_mean) / x_std, (y_fit - y_mean) / y_std)
    model = FbgMotionModel(
        gratings=d_lambda_pm.shape[1], x_mean=x_mean, x_std=x_std, y_mean=y_mean, y_std=y_std,
        weights=tuple(np.asarray(w) for w in net.coefs_),
        biases=tuple(np.asarray(b) for b in net.intercepts_),
        residual_px=np.ones(2), step_s=step_s)
    held = slice(n_fit, n) if n_fit < n else slice(0, n)
    res = model.predict(d_lambda_pm[held], lambda_pm[held]) - dz_px[held]
    rms = np.sqrt(np.mean(res**2, axis=0))
    return FbgMotionModel(model.gratings, x_mean, x_std, y_mean, y_std, model.weights,
                          model.biases, rms, step_s,
                          {"steps_fit": n_fit, "steps_validation": n - n_fit,
                           "hidden": list(hidden), "seed": seed, "reversed_steps": reverse})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil calibrate fbg-motion", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/fbg-motion.json", help="model file to write (JSON)")
    ap.add_argument("--duration-s", type=positive_float, default=1200.0,
                    help="training sweep (s)")
    ap.add_argument("--seed", type=non_negative_int, default=7,
                    help="run seed of the training sweep")
    ap.add_argument("--scene", default="pattern", choices=("pattern", "lego", "liver"),
                    help="training view: the random-speckle card (default), lego or liver")
    ap.add_argument("--scene-distance-mm", type=positive_float, default=30.0,
                    help="camera-to-scene distance of the training view (mm); default the "
                         "liver's working distance")
    ap.add_argument("--step-s", type=positive_float, default=0.598,
                    help="template-matching step (s): as in the task that uses the model")
    ap.add_argument("--settle-s", type=float, default=6.0,
                    help="steps before this time (s), the approach to the sweep's start, are "
                         "not used")
    default = ActuationSweep()
    ap.add_argument("--radius-steps", type=positive_float, default=default.radius_steps,
                    help="bending: radius of the swept disc of differential actuation (steps)")
    ap.add_argument("--common-steps", type=float, nargs=2, default=default.common_steps,
                    metavar=("LO", "HI"), help="range of the common mode (extension, steps)")
    ap.add_argument("--max-speed-steps-s", type=positive_float,
                    default=default.max_speed_steps_s,
                    help="fastest differential actuation speed of a segment (steps/s)")
    ap.add_argument("--push-max-n", type=non_negative_float, default=0.0,
                    help="lateral tip loads during the sweep: random force targets up to this "
                         "(N), ramped over 4 s, a new one every 5-10 s (default 0: none, as the "
                         "thesis's sweep)")
    ap.add_argument("--hidden", type=size_list, default=(32, 32),
                    help="hidden layer sizes of the network, comma-separated")
    args = ap.parse_args(argv)
    hidden = args.hidden
    if not (math.isfinite(args.settle_s) and args.settle_s > 1.0):  # the approach is 1 s less
        print(f"error: --settle-s must be > 1 s, got {args.settle_s}", file=sys.stderr)
        return 2
    lo, hi = args.common_steps
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi):
        print(f"error: --common-steps must be 0 <= LO <= HI, got {lo:g} {hi:g}", file=sys.stderr)
        return 2
    from hil.run import check_writable

    try:
        check_writable(args.out, "--out")  # before the sweep, so that nothing is lost
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    plan = ActuationSweep(radius_steps=args.radius_steps, common_steps=(lo, hi),
                          max_speed_steps_s=args.max_speed_steps_s, settle_s=args.settle_s)
    try:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            push = PushSweep(args.push_max_n, start_s=args.settle_s)
            sweep = collect_pairs(args.duration_s, args.seed, args.scene,
                                  args.scene_distance_mm, args.step_s, plan, Path(tmp), push)
        keep = usable(sweep.pairs, args.settle_s, TemplateMotionParams.search_px)
        pairs = [p for p, k in zip(sweep.pairs, keep, strict=True) if k]
        label_error = sweep.label_error_px(keep)
        d_lam, lam, dz = features(pairs)
        model = fit(d_lam, lam, dz, args.step_s, hidden=hidden)
        given = list(sys.argv[1:] if argv is None else argv)
        info = dict(model.info) | {"command": " ".join(["hil calibrate fbg-motion", *given]),
                                   "scene": args.scene,
                                   "scene_distance_mm": args.scene_distance_mm,
                                   "duration_s": args.duration_s, "run_seed": args.seed,
                                   "sweep": "actuation random walk",
                                   "radius_steps": plan.radius_steps,
                                   "common_steps": list(plan.common_steps),
                                   "max_speed_steps_s": plan.max_speed_steps_s,
                                   "common_speed_steps_s": plan.common_speed_steps_s,
                                   "segment_s": list(plan.segment_s),
                                   "settle_s": args.settle_s,
                                   "push_max_n": push.max_force_n,
                                   "push_segment_s": list(push.segment_s),
                                   "push_ramp_s": push.ramp_s,
                                   "steps_dropped": len(sweep.pairs) - len(pairs),
                                   "beta_mean": float(np.mean([p.beta for p in pairs])),
                                   "label_step_rms_px": np.sqrt(np.mean(dz**2, axis=0)).tolist(),
                                   "label_error_px": label_error.tolist(),
                                   "coverage": sweep.coverage(keep)}
        model = FbgMotionModel(model.gratings, model.x_mean, model.x_std, model.y_mean,
                               model.y_std, model.weights, model.biases, model.residual_px,
                               model.step_s, info)
        model.save(args.out)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lab, cov = label_error, info["coverage"]
    print(f"fbg-motion: {len(pairs)} steps ({args.scene} at {args.scene_distance_mm:g} mm, "
          f"label rms {info['label_step_rms_px'][0]:.1f} / {info['label_step_rms_px'][1]:.1f} px, "
          f"label error vs truth {lab[0]:.2f} / {lab[1]:.2f} px), held-out residual "
          f"{model.residual_px[0]:.2f} / {model.residual_px[1]:.2f} px (du / dv); covered "
          f"tip radius <= {cov.get('tip_radius_max_mm', math.nan):.1f} mm, true steps "
          f"{cov.get('true_step_p5_px', math.nan):.1f}-{cov.get('true_step_p95_px', math.nan):.1f}"
          f" px (5-95 %) -> {args.out} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
