"""``hil calibrate catheter-pcc``: learn the PCC model of §5.6.2 from a scripted excitation run.

The lab procedure of §5.6.2 (Eq. 5.16-5.24), through the devices: the ``scripted`` controller
plays a knob sequence U (Eq. 5.16) with direction reversals at several amplitudes (so that the
backlash on direction change is in the data) as CiA 402 target positions to the drives
(``cia402_drives``); the multi-core FBG is read by the interrogator and reconstructed by the
``fbg_shape`` estimator (which needs ``hil calibrate fbg-shape`` first). Per shape estimate:
u = the knob position the drives report at the estimate's sample time, s = its direction
(Eq. 5.17), the segment bends from the signed FBG curvature (Eq. 5.18) and the tip bend; then
k_c and f_c (Eq. 5.13, 5.19) and the network f (Eq. 5.24). No ground truth is read.

Writes ``out/catheter_pcc_model.json`` (the file ``ch5-infinity`` loads) and prints the fit:
the tip-bend residual per branch and the learned backlash band.
"""

from __future__ import annotations

import argparse
import json
import math
import tomllib
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from controllers.pcc_model import (
    BendBranches,
    FloatArray,
    LearnedPccModel,
    PccGeometry,
    direction_signs,
    fit_mlp,
    segment_bends_rad,
    training_targets,
)
from hil.argtypes import (
    non_negative_float,
    non_negative_int,
    number_list,
    positive_float,
    positive_int,
    size_list,
)
from hil.components import PlantInfo
from hil.errors import HilError

DEFAULT_OUT = "out/catheter_pcc_model.json"
#: The excitation's knob drive: steps per rad and the profile velocity it is set to (steps/s),
#: so the knob turns at most 0.5 rad/s.
KNOB_STEPS_PER_RAD = 10000.0
KNOB_PROFILE_VELOCITY_STEPS_S = 5000
DEFAULT_SHAPE_CAL = "out/fbg_shape_calibration.json"
#: Knob turning points (rad) of the excitation: full sweeps both ways, then smaller loops and
#: reversals away from zero, so that both branches are seen across the knob range.
DEFAULT_TURNS = (0.5, -0.5, 0.3, -0.3, 0.2, -0.2, 0.1, -0.1, 0.25, -0.05, 0.15, -0.25, 0.05,
                 -0.15, 0.4, -0.4, 0.0)
GRATINGS = 21


def excitation_waypoints(turns: Sequence[float], speed_rad_s: float, start_s: float = 1.0
                         ) -> list[list[float]]:
    """Rows [t_s, knob, rotation, insertion] of the knob sequence U (Eq. 5.16), at a constant
    speed between turning points (rotation and insertion held at 0)."""
    rows, t, u = [[0.0, 0.0, 0.0, 0.0], [start_s, 0.0, 0.0, 0.0]], start_s, 0.0
    for v in turns:
        t += abs(v - u) / speed_rad_s
        rows.append([t, float(v), 0.0, 0.0])
        u = v
    return rows


def excitation_scenario(rows: list[list[float]], shape_calibration: str, *, rate_hz: float,
                        average_scans: int, noise_pm: float, seed: int) -> dict[str, object]:
    """The excitation run: catheter in free space, FBG + shape estimator, drives, script."""
    waypoints = ", ".join("[" + ", ".join(f"{v:.9g}" for v in r) + "]" for r in rows)
    text = f"""
name = "catheter-pcc-excitation"
seed = {seed}
duration_s = {rows[-1][0] + 1.0}
physics_rate_hz = 1000.0
[plant]
type = "ep_catheter"
phantom_enabled = false
[devices.fbg]
type = "fbg_interrogator"
fiber = "multicore_3x21"
rate_hz = {rate_hz}
noise_pm = {noise_pm}
[devices.drives]
type = "cia402_drives"
rate_hz = 20.0
steps_per_unit = [{KNOB_STEPS_PER_RAD}, 3333.0, 500.0]
profile_velocity_steps_s = {KNOB_PROFILE_VELOCITY_STEPS_S}
profile_acceleration_steps_s2 = 50000
[estimators.shape]
type = "fbg_shape"
calibration = {json.dumps(shape_calibration)}
peaks = "fbg.peaks"
average_scans = {average_scans}
[controller]
type = "scripted"
waypoints = [{waypoints}]
[reference]
path = "circle"
mode = "waypoints"
rate_hz = 20.0
[metrics]
tracking_error = false
path_deviation = false
per_cycle = false
"""
    return tomllib.loads(text)


def record(rows: list[list[float]], shape_calibration: str, *, rate_hz: float = 1000.0,
           average_scans: int = 100, noise_pm: float = 1.0, seed: int = 11
           ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Run the excitation; (knob (N,) rad as the drives report it, grating s (21,) mm,
    signed curvature (N, 21) 1/mm) at each shape estimate's sample time."""
    from hil.run import run_scenario
    from hil.scenario.loader import validate

    sc = validate(excitation_scenario(rows, shape_calibration, rate_hz=rate_hz,
                                      average_scans=average_scans, noise_pm=noise_pm, seed=seed),
                  "<catheter-pcc excitation>")
    table = run_scenario(sc).table
    pre = "est.shape.shape."
    ts = np.asarray(table[pre + "t_sample_s"], dtype=float)
    ok = np.flatnonzero(np.isfinite(ts))
    _, first = np.unique(ts[ok], return_index=True)
    rows_i = ok[np.sort(first)]
    curv = np.column_stack([table[f"{pre}curvature_per_mm[{i}]"] for i in range(GRATINGS)])
    direc = np.column_stack([table[f"{pre}bend_direction_rad[{i}]"] for i in range(GRATINGS)])
    s_mm = np.array([table[f"{pre}s_mm[{i}]"][rows_i[0]] for i in range(GRATINGS)], dtype=float)
    # the bend plane of the calibrated fiber is direction 0 (+) / pi (-): signed curvature
    signed = (curv * np.cos(direc))[rows_i]
    dt = np.asarray(table["dev.drives.state.t_sample_s"], dtype=float)
    dq = np.asarray(table["dev.drives.state.position[0]"], dtype=float)
    good = np.isfinite(dt) & np.isfinite(dq)
    knob = np.interp(ts[rows_i], dt[good], dq[good])
    return knob, s_mm, signed


def learn(knob: FloatArray, s_mm: FloatArray, signed_curvature: FloatArray,
          geometry: PccGeometry, hidden: tuple[int, ...] = (16, 16), seed: int = 0,
          info: dict[str, object] | None = None) -> LearnedPccModel:
    """Eq. 5.17-5.24 on recorded data: samples before the first knob motion are dropped."""
    sign = direction_signs(knob, min_step=2e-4)
    use = sign != 0
    if use.sum() < 20:
        raise ValueError(f"only {int(use.sum())} shape estimates while the knob moved; "
                         f"the excitation is too short")
    if not (np.any(sign[use] > 0) and np.any(sign[use] < 0)):
        raise ValueError("the excitation must move the knob both ways (direction reversals)")
    theta_seg = segment_bends_rad(s_mm, signed_curvature, geometry.bendable_length_mm,
                                  geometry.n_segments)
    x = np.column_stack([knob, sign])[use]
    y = training_targets(geometry, knob[use], theta_seg[use])
    net = fit_mlp(x, y, hidden, seed)
    rng = (float(knob[use].min()), float(knob[use].max()))
    model = LearnedPccModel(geometry, net, rng, {})
    theta_a = theta_seg[use].sum(axis=1)
    resid = model.tip_bend_rad(x[:, 0], x[:, 1]) - theta_a
    cc_resid = geometry.tendon_mm(x[:, 0]) / geometry.tendon_spacing_mm - theta_a
    facts = {"samples": int(use.sum()), "hidden": list(hidden),
             "tip_bend_rms_rad": float(np.sqrt(np.mean(resid ** 2))),
             "cc_tip_bend_rms_rad": float(np.sqrt(np.mean(cc_resid ** 2))),
             "knob_range_rad": list(rng)}
    return LearnedPccModel(geometry, net, rng, {**(info or {}), **facts})


def knob_range(plant: PlantInfo) -> tuple[float, float]:
    """The knob's limits (rad) as the excitation's plant states them (what a controller may
    know of its plant), not read from the physics. The knob is the first actuator, as in the
    excitation's waypoints and the drives' position[0] that `record` reads."""
    return plant.lower_limits[0], plant.upper_limits[0]


def _excitation_error(turns: Sequence[float], knob_range: tuple[float, float]) -> str:
    """Why the knob sequence 0, ``turns`` (rad) cannot be an excitation of a knob that stops at
    ``knob_range`` (rad), or ""."""
    lo, hi = knob_range
    if not all(lo <= v <= hi for v in turns):
        return f"turning points must be within the knob's range [{lo:g}, {hi:g}] rad"
    steps = np.diff([0.0, *turns])
    if np.any(steps == 0.0):
        return "each turning point must differ from the one before (and the first from 0)"
    if not (np.any(steps > 0) and np.any(steps < 0)):
        return "the knob must move both ways (a direction reversal)"
    return ""


def main(argv: list[str] | None = None) -> int:
    knob_speed = KNOB_PROFILE_VELOCITY_STEPS_S / KNOB_STEPS_PER_RAD  # the drive's, as set below
    ap = argparse.ArgumentParser(prog="hil calibrate catheter-pcc",
                                 description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--out", default=DEFAULT_OUT, help=f"model file (default {DEFAULT_OUT})")
    ap.add_argument("--shape-calibration", default=DEFAULT_SHAPE_CAL,
                    help=f"fbg_shape calibration (default {DEFAULT_SHAPE_CAL}; "
                         f"`hil calibrate fbg-shape` makes it)")
    ap.add_argument("--turns", type=number_list, default=DEFAULT_TURNS,
                    help="knob turning points (rad), comma separated")
    ap.add_argument("--speed-rad-s", type=positive_float, default=0.1,
                    help=f"knob speed (rad/s), <= the knob drive's profile velocity "
                         f"{knob_speed:g} rad/s")
    ap.add_argument("--rate-hz", type=positive_float, default=1000.0,
                    help="interrogator scan rate (Hz), within the interrogator's range")
    ap.add_argument("--average-scans", type=positive_int, default=100,
                    help="scans per shape estimate")
    ap.add_argument("--noise-pm", type=non_negative_float, default=1.0,
                    help="interrogator noise (pm RMS)")
    ap.add_argument("--hidden", type=size_list, default=(16, 16),
                    help="hidden layer sizes, comma separated")
    ap.add_argument("--seed", type=non_negative_int, default=11)
    args = ap.parse_args(argv)
    turns, hidden = list(args.turns), args.hidden
    if len(turns) < 2:
        ap.error("--turns needs at least 2 turning points (a reversal)")
    if args.speed_rad_s > knob_speed:  # else the script outruns the knob: no turning point
        ap.error(f"--speed-rad-s: expected <= {knob_speed:g} rad/s (the knob drive's profile "
                 f"velocity), got {args.speed_rad_s:g}")
    if why := _excitation_error(turns, (-math.inf, math.inf)):  # its shape; the range below
        ap.error(f"--turns: {why}, got {','.join(f'{v:g}' for v in turns)}")
    from hil.run import check_writable, validate_generated

    rows = excitation_waypoints(turns, args.speed_rad_s)
    probe = excitation_scenario(rows, "", rate_hz=args.rate_hz, average_scans=args.average_scans,
                                noise_pm=args.noise_pm, seed=args.seed)
    del probe["estimators"]  # the plant and the devices only: no calibration file needed yet
    try:
        assembly = validate_generated(probe, "<catheter-pcc excitation>", {  # their own rules
            "devices.fbg": "--rate-hz", "devices.fbg.noise_pm": "--noise-pm"})
        if why := _excitation_error(turns, knob_range(assembly.plant)):
            raise HilError(f"--turns: {why}, got {','.join(f'{v:g}' for v in turns)}")
        check_writable(args.out, "--out")  # before the recording, so that nothing is lost
    except HilError as exc:
        ap.exit(2, f"hil calibrate catheter-pcc: {exc}\n")
    cal = Path(args.shape_calibration)
    if not cal.is_file():
        ap.exit(2, f"hil calibrate catheter-pcc: {cal}: no fbg_shape calibration; run "
                   f"`hil calibrate fbg-shape` first (or give --shape-calibration)\n")
    geom = PccGeometry()
    knob, s_mm, signed = record(rows, str(cal.resolve()), rate_hz=args.rate_hz,
                                average_scans=args.average_scans, noise_pm=args.noise_pm,
                                seed=args.seed)
    try:
        model = learn(knob, s_mm, signed, geom, hidden, info={
            "excitation_turns_rad": turns, "excitation_speed_rad_s": args.speed_rad_s,
            "excitation_duration_s": rows[-1][0] + 1.0, "seed": args.seed})
    except ValueError as exc:
        ap.exit(2, f"hil calibrate catheter-pcc: {exc}\n")
    model.write(args.out)
    br = BendBranches(model)
    bands = ", ".join(f"{u:+.2f}: {math.degrees(np.subtract(*br.band(u)[::-1])):.1f}°"
                      for u in (-0.4, -0.2, 0.0, 0.2, 0.4))
    i = model.info
    print(f"catheter-pcc model -> {args.out}: {i['samples']} shapes, tip bend RMS "
          f"{math.degrees(float(i['tip_bend_rms_rad'])):.2f}° (nominal CC "
          f"{math.degrees(float(i['cc_tip_bend_rms_rad'])):.2f}°), backlash band at knob "
          f"{bands}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
