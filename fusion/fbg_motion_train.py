"""``hil calibrate fbg-motion``: fit the FBG motion network of Eq. 6.4 (thesis §6.2.2.1).

Runs a training scenario in simulated time through the devices: the soft robot, driven by the
CC model on ground truth, sweeps its workspace slowly along a Lissajous figure while the tip
camera looks at the feature-rich ``lego`` texture and the helical fiber streams its peaks.
Template matching (`fusion.template_motion`) gives the motion labels dz(i), the FBG scans at
the same step ends give (d_lambda(i), lambda(i)) (`fusion.fbg_motion.FbgCameraPairs`); an
sklearn ``MLPRegressor`` (tanh) is fitted on the first 80 % of the steps and its residual on the
last 20 % becomes the estimate's covariance. The model file is JSON (`FbgMotionModel`).

The training view is the lego texture at its own distance (150 mm, §6.3.2) by default, where
template matching is good. Image motion of a bend depends on the scene depth, so a network
trained at one distance mis-scales motion seen at another (``--scene-distance-mm`` trains at the
working distance instead; in our renderer the lego texture at 30 mm is magnified into flat
bricks and template matching fails there).

Also runnable as ``python -m fusion.fbg_motion_train``.
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from fusion.fbg_motion import FbgMotionModel, FbgMotionPair
from hil.errors import HilError
from hil.messages import FloatArray

SCENARIO = """\
name = "fbg-motion-train"
description = "FBG motion network training sweep (written by hil calibrate fbg-motion)"
seed = {seed}
duration_s = {duration_s}
physics_rate_hz = 1000.0
feedback = "ground_truth"

[plant]
type = "soft_pneumatic_3ch"
length_mm = 90.0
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


def collect_pairs(duration_s: float, seed: int, scene: str, scene_distance_mm: float,
                  step_s: float, amplitude_mm: float, workdir: Path) -> list[FbgMotionPair]:
    """Run the training sweep in simulated time; the (camera step, FBG) pairs it logged."""
    from hil.runtime import Runtime, make_clock
    from hil.scenario.assemble import ESTIMATE_LOG, assemble
    from hil.scenario.loader import load

    path = lissajous_mm(amplitude_mm)
    (workdir / "train_path.csv").write_text(
        "x_mm,y_mm\n" + "".join(f"{x:.4f},{y:.4f}\n" for x, y in path))
    toml = workdir / "fbg-motion-train.toml"
    toml.write_text(SCENARIO.format(seed=seed, duration_s=duration_s, scene=scene,
                                    scene_distance_mm=scene_distance_mm, step_s=step_s,
                                    period_s=duration_s))
    sc = load(str(toml))
    assembly = assemble(sc)
    runtime = Runtime(assembly.graph, make_clock(False), sc.seed)
    runtime.run(sc.duration_s)
    msgs = runtime.contexts[ESTIMATE_LOG].state.messages["pairs.pairs"]
    return [m for m in msgs if isinstance(m, FbgMotionPair)]


def features(pairs: Sequence[FbgMotionPair]) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(d_lambda (n, L) pm, lambda (n, L) pm, dz (n, 2) px) of training pairs."""
    lam = np.stack([p.lambda_pm for p in pairs])
    prev = np.stack([p.previous_lambda_pm for p in pairs])
    dz = np.stack([p.dz_px for p in pairs])
    return lam - prev, lam, dz


def fit(d_lambda_pm: FloatArray, lambda_pm: FloatArray, dz_px: FloatArray, step_s: float,
        hidden: tuple[int, ...] = (32, 32), seed: int = 0,
        validation_fraction: float = 0.2) -> FbgMotionModel:
    """Fit M of Eq. 6.4 on standardised inputs; residual RMS on the last steps held out."""
    from sklearn.neural_network import MLPRegressor

    x = np.hstack([d_lambda_pm, lambda_pm])
    n = len(x)
    if n < 20:
        raise HilError(f"fbg-motion: only {n} training steps; expected at least 20 "
                       "(a longer --duration-s?)")
    n_fit = max(int(round(n * (1 - validation_fraction))), 10)
    x_mean, x_std = x[:n_fit].mean(axis=0), x[:n_fit].std(axis=0)
    x_std = np.where(x_std > 1e-9, x_std, 1.0)
    y_mean, y_std = dz_px[:n_fit].mean(axis=0), dz_px[:n_fit].std(axis=0)
    y_std = np.where(y_std > 1e-9, y_std, 1.0)
    net = MLPRegressor(hidden_layer_sizes=hidden, activation="tanh", alpha=1e-3,
                       max_iter=3000, tol=1e-6, random_state=seed)
    net.fit((x[:n_fit] - x_mean) / x_std, (dz_px[:n_fit] - y_mean) / y_std)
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
                           "hidden": list(hidden), "seed": seed})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil calibrate fbg-motion", description=__doc__.split(
        "\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="out/fbg-motion.json", help="model file to write (JSON)")
    ap.add_argument("--duration-s", type=float, default=240.0, help="training sweep (s)")
    ap.add_argument("--seed", type=int, default=7, help="run seed of the training sweep")
    ap.add_argument("--scene", default="lego", choices=("lego", "liver"))
    ap.add_argument("--scene-distance-mm", type=float, default=150.0,
                    help="camera-to-scene distance of the training view (mm)")
    ap.add_argument("--step-s", type=float, default=0.598,
                    help="template-matching step (s): as in the task that uses the model")
    ap.add_argument("--amplitude-mm", type=float, default=13.0,
                    help="half-width of the swept square of tip positions (mm)")
    args = ap.parse_args(argv)
    try:
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            pairs = collect_pairs(args.duration_s, args.seed, args.scene,
                                  args.scene_distance_mm, args.step_s, args.amplitude_mm,
                                  Path(tmp))
        d_lam, lam, dz = features(pairs)
        model = fit(d_lam, lam, dz, args.step_s)
        info = dict(model.info) | {"scene": args.scene,
                                   "scene_distance_mm": args.scene_distance_mm,
                                   "duration_s": args.duration_s, "run_seed": args.seed,
                                   "beta_mean": float(np.mean([p.beta for p in pairs]))}
        model = FbgMotionModel(model.gratings, model.x_mean, model.x_std, model.y_mean,
                               model.y_std, model.weights, model.biases, model.residual_px,
                               model.step_s, info)
        model.save(args.out)
    except HilError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"fbg-motion: {len(pairs)} steps ({args.scene} at {args.scene_distance_mm:g} mm), "
          f"validation residual {model.residual_px[0]:.2f} / {model.residual_px[1]:.2f} px "
          f"(du / dv) -> {args.out} ({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
