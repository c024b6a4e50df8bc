"""``hil calibrate fbg-motion``: fit the FBG motion network of Eq. 6.4 (thesis §6.2.2.1).

Runs a training sweep in simulated time through the devices: the soft robot, driven by the
CC model on ground truth, sweeps its workspace slowly along a Lissajous figure while the tip
camera looks at a feature-rich target and the helical fiber streams its peaks. Template
matching (`fusion.template_motion`, the same block size, search window and step as the task
that uses the model) gives the motion labels dz(i), the FBG scans at the same step ends give
(d_lambda(i), lambda(i)) (`fusion.fbg_motion.FbgCameraPairs`). Labels a lab would not trust are
dropped (`usable`: the approach to the sweep's start, matches clipped at the search limit).
An sklearn ``MLPRegressor`` (tanh) is fitted on the first 80 % of the steps, each also walked
back (`reversed_steps`), and its residual on the last 20 % becomes the estimate's covariance.
The model file is JSON (`FbgMotionModel`).

Training view: by default the ``pattern`` card (a printed random-speckle target) at 30 mm, the
liver's working distance, as a lab would place it: template matching is good there AND the
image motion per unit of bend is the one the task sees (it scales with 1/depth, so a network
trained at 150 mm mis-scales motion seen at 30 mm). ``--scene`` / ``--scene-distance-mm``
train elsewhere (the lego texture at 150 mm, the thesis's LEGO set-up; at 30 mm the lego is
magnified into flat bricks and template matching fails). The file's ``info`` records the
settings, and, as a diagnostic never used in the fit, ``label_error_px``: the labels' per-step
RMS error against the true image motion of the centre-ray scene point (what the estimates are
scored on); about 0.7 px on the card at 30 mm, mostly because the tracked block wanders off the
image centre, where a rotation moves the image a little differently.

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
type = "cc_model"
model = "pneumatic_3ch"
length_mm = 90.0
chamber_offset_mm = 4.0
steps_per_mm = [100.0, 100.0, 100.0]
kp = 1.0
beta = 0.1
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
path = "train_path.csv"
plane = "xy"
offset_mm = [0.0, 0.0, 95.0]
mode = "moving"
period_s = {period_s}
cycles = 1
rate_hz = 20.0
"""


def lissajous_mm(amplitude_mm: float, n: int = 800) -> FloatArray:
    """A 3:4 Lissajous figure (n, 2) mm that sweeps a square of +-amplitude: the workspace."""
    s = np.linspace(0.0, 2 * math.pi, n, endpoint=False)
    return amplitude_mm * np.column_stack([np.sin(3 * s + math.pi / 4), np.sin(4 * s)])


@dataclass(frozen=True)
class Sweep:
    """What a training sweep logged: the pairs, and (diagnostic only) the true motion."""

    pairs: list[FbgMotionPair]
    true_dz_px: FloatArray
    """(n, 2) px: the true image motion of the centre-ray scene point over each pair's step
    (the quantity the estimates are scored on; NaN without truth). Reported, never fitted: a
    lab has no such truth, so it only says how good the "ground truth" of §6.2.2.1 was."""

    def label_error_px(self, keep: Sequence[bool]) -> FloatArray:
        """Per-axis RMS (2,) px of label minus true motion over the kept pairs."""
        k = np.asarray(keep, dtype=bool)
        res = np.stack([p.dz_px for p in self.pairs])[k] - self.true_dz_px[k]
        res = res[np.all(np.isfinite(res), axis=1)]
        return np.sqrt(np.mean(res**2, axis=0)) if len(res) else np.full(2, np.nan)


def collect_pairs(duration_s: float, seed: int, scene: str, scene_distance_mm: float,
                  step_s: float, amplitude_mm: float, workdir: Path) -> Sweep:
    """Run the training sweep in simulated time; the (camera step, FBG) pairs it logged."""
    from hil.estimates import EstimateRun
    from hil.runtime import Runtime, make_clock
    from hil.scenario.assemble import ESTIMATE_LOG, assemble
    from hil.scenario.loader import load

    path = lissajous_mm(amplitude_mm)
    (workdir / "train_path.csv").write_text(
        "x_mm,y_mm\n" + "".join(f"{x:.4f},{y:.4f}\n" for x, y in path))
    toml = workdir / "fbg-motion-train.toml"
    toml.write_text(SCENARIO.format(seed=seed, duration_s=duration_s, scene=scene,
                                    scene_distance_mm=scene_distance_mm, step_s=step_s,
                                    period_s=duration_s, length_mm=ROBOT_LENGTH_MM))
    sc = load(str(toml))
    assembly = assemble(sc)
    runtime = Runtime(assembly.graph, make_clock(False), sc.seed)
    runtime.run(sc.duration_s)
    log = runtime.contexts[ESTIMATE_LOG].state
    pairs = [m for m in log.messages["pairs.pairs"] if isinstance(m, FbgMotionPair)]
    run = EstimateRun(log.messages, log.truth, None, {}, {})  # type: ignore[arg-type]
    true = np.full((len(pairs), 2), np.nan)
    if pairs and len(run.truth_t_s) >= 2:
        true = true_step_motion(run.truth_pose_at,
                                np.array([p.t_previous_s for p in pairs]),
                                np.array([p.t_sample_s for p in pairs]),
                                ROBOT_LENGTH_MM + scene_distance_mm, TRUTH_FOCAL_PX)
    return Sweep(pairs, true)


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
    ap.add_argument("--duration-s", type=float, default=240.0, help="training sweep (s)")
    ap.add_argument("--seed", type=int, default=7, help="run seed of the training sweep")
    ap.add_argument("--scene", default="pattern", choices=("pattern", "lego", "liver"),
                    help="training view: the random-speckle card (default), lego or liver")
    ap.add_argument("--scene-distance-mm", type=float, default=30.0,
                    help="camera-to-scene distance of the training view (mm); default the "
                         "liver's working distance")
    ap.add_argument("--step-s", type=float, default=0.598,
                    help="template-matching step (s): as in the task that uses the model")
    ap.add_argument("--settle-s", type=float, default=6.0,
                    help="steps before this time (s), the approach to the sweep's start, are "
                         "not used")
    ap.add_argument("--amplitude-mm", type=float, default=13.0,
                    help="half-width of the swept square of tip positions (mm)")
    args = ap.parse_args(argv)
    if not (math.isfinite(args.scene_distance_mm) and args.scene_distance_mm > 0):
        print(f"error: --scene-distance-mm must be > 0, got {args.scene_distance_mm}",
              file=sys.stderr)
        return 2
    try:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            sweep = collect_pairs(args.duration_s, args.seed, args.scene,
                                  args.scene_distance_mm, args.step_s, args.amplitude_mm,
                                  Path(tmp))
        keep = usable(sweep.pairs, args.settle_s, TemplateMotionParams.search_px)
        pairs = [p for p, k in zip(sweep.pairs, keep, strict=True) if k]
        label_error = sweep.label_error_px(keep)
        d_lam, lam, dz = features(pairs)
        model = fit(d_lam, lam, dz, args.step_s)
        info = dict(model.info) | {"scene": args.scene,
                                   "scene_distance_mm": args.scene_distance_mm,
                                   "duration_s": args.duration_s, "run_seed": args.seed,
                                   "amplitude_mm": args.amplitude_mm,
                                   "settle_s": args.settle_s,
                                   "steps_dropped": len(sweep.pairs) - len(pairs),
                                   "beta_mean": float(np.mean([p.beta for p in pairs])),
                                   "label_step_rms_px": np.sqrt(np.mean(dz**2, axis=0)).tolist(),
                                   "label_error_px": label_error.tolist()}
        model = FbgMotionModel(model.gratings, model.x_mean, model.x_std, model.y_mean,
                               model.y_std, model.weights, model.biases, model.residual_px,
                               model.step_s, info)
        model.save(args.out)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    lab = label_error
    print(f"fbg-motion: {len(pairs)} steps ({args.scene} at {args.scene_distance_mm:g} mm, "
          f"label rms {info['label_step_rms_px'][0]:.1f} / {info['label_step_rms_px'][1]:.1f} px, "
          f"label error vs truth {lab[0]:.2f} / {lab[1]:.2f} px), held-out residual "
          f"{model.residual_px[0]:.2f} / {model.residual_px[1]:.2f} px (du / dv) -> {args.out} "
          f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
