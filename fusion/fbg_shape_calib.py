"""``hil calibrate fbg-shape``: fit the multi-core fiber's λ0 and core gains in the CC fixtures.

As in the lab (§5.7.2): the catheter is laid in the straight fixture and in a few of the
constant-curvature grooves; the interrogator's peaks are averaged per fixture; then

* λ0 (3, 21) = the mean straight-fixture wavelengths;
* the gain G and the fiber's roll ψ0 (the core-0 angle from the grooves' bending plane) by
  linear least squares of the common-mode-free relative shifts against the grooves' KNOWN
  curvature (angle / 55 mm arc: the fixture drawing), with the datasheet's three equal cores
  at 120°. The grooves bend in one plane, so one gain per core along that plane is all the
  data holds; its component across the plane is not observable from planar fixtures, and
  the datasheet geometry (equal radius, 120°) supplies it. Gratings whose span is not fully on
  the arc (within ``--arc-margin-mm`` of its ends) are left out of the fit.

The fixtures are run through the FBG device in simulated time (the ``ep_catheter`` plant's
``fixture_schedule_deg``), so the fit sees the wire's noise and code quantisation. By default
it uses 0, ±45 and ±90°; ``ch5-shape`` scores the held-out grooves (15, 30, 60, 75, 105°).
Until ``hil calibrate`` is in main: ``python -m fusion.fbg_shape_calib --out FILE``.
"""

from __future__ import annotations

import argparse
import math
import tomllib
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from fusion.fbg_shape_math import (
    CORES,
    PER_CORE,
    SPACING_MM,
    FloatArray,
    ShapeCalibration,
    core_wavelengths_nm,
    nominal_grating_s_mm,
)
from hil.argtypes import non_negative_float, non_negative_int, number_list, positive_float
from hil.errors import HilError

#: The grooves of the fixture drawing (§5.7.2): a 55 mm constant-curvature arc.
GROOVE_ARC_MM = 55.0
DEFAULT_OUT = "out/fbg_shape_calibration.json"
DEFAULT_FIXTURES = (0.0, 45.0, -45.0, 90.0, -90.0)


def groove_mean_curvature_per_mm(angle_deg: float, s_mm: ArrayLike,
                                 grating_length_mm: float = SPACING_MM) -> FloatArray:
    """Nominal curvature averaged over each grating's span (k,) 1/mm in a groove (drawing)."""
    s = np.asarray(s_mm, dtype=float)
    lo, hi = s - 0.5 * grating_length_mm, s + 0.5 * grating_length_mm
    overlap = np.clip(np.minimum(hi, GROOVE_ARC_MM) - np.maximum(lo, 0.0), 0.0, None)
    return math.radians(angle_deg) / GROOVE_ARC_MM * overlap / grating_length_mm


def fit_calibration(straight_scans_nm: ArrayLike, fixture_scans_nm: dict[float, ArrayLike], *,
                    s_mm: ArrayLike | None = None, arc_margin_mm: float = 4.0,
                    grating_length_mm: float = SPACING_MM) -> ShapeCalibration:
    """Fit λ0, the gain and the roll from core wavelengths (n, 3, 21) per fixture angle (deg).

    ``straight_scans_nm`` are the 0° scans; ``fixture_scans_nm`` maps each groove angle to its
    scans. Scans with a missing peak (NaN) are dropped.
    """
    s = nominal_grating_s_mm() if s_mm is None else np.asarray(s_mm, dtype=float)
    straight = _good_scans(straight_scans_nm, "0°")
    lam0 = straight.mean(axis=0)
    lam0_std = float(np.sqrt(np.mean(straight.var(axis=0, ddof=1)) / straight.shape[0]))
    inside = (s - 0.5 * grating_length_mm >= 0.0) & \
             (s + 0.5 * grating_length_mm <= GROOVE_ARC_MM - arc_margin_mm)
    if not inside.any():
        raise ValueError("no grating lies fully on the groove arc: check arc_margin_mm")
    ang = 2.0 * np.pi * np.arange(CORES) / CORES
    rows, ys, fit = [], [], []
    for angle, scans in sorted(fixture_scans_nm.items()):
        if angle == 0.0:
            continue
        m = _good_scans(scans, f"{angle}°").mean(axis=0)
        y = (m - lam0) / lam0
        y = y - y.mean(axis=0)  # common mode removed (Σ a_c = 0 for cores at 120°)
        kappa = groove_mean_curvature_per_mm(angle, s, grating_length_mm)
        for c in range(CORES):
            rows.append(np.column_stack([kappa * math.cos(ang[c]), -kappa * math.sin(ang[c])]))
            ys.append(y[c])
            fit.append(inside)
    if not rows:
        raise ValueError("calibration needs at least one bent fixture besides 0°")
    x_all, y_all, on_arc = np.vstack(rows), np.concatenate(ys), np.concatenate(fit)
    x, yv = x_all[on_arc], y_all[on_arc]
    pq, *_ = np.linalg.lstsq(x, yv, rcond=None)
    gain, roll = float(np.hypot(*pq)), float(math.atan2(pq[1], pq[0]))
    resid = yv - x @ pq
    sigma2 = float(resid @ resid) / max(yv.size - 2, 1)
    cov = sigma2 * np.linalg.inv(x.T @ x)
    u = pq / gain
    gain_rel_std = float(math.sqrt(u @ cov @ u)) / gain
    # model error: the fit residual on the arc; a relative shift r is a curvature r / G. (Over
    # every grating it would be dominated by the arc ends, where the drawing's step curvature
    # is not what a grating spanning the step sees: far too pessimistic for the others.)
    resid_kappa = float(math.sqrt(sigma2)) / gain
    a = gain * np.column_stack([np.cos(roll + ang), np.sin(roll + ang)])
    return ShapeCalibration(
        lambda0_nm=lam0.tolist(), gain_vectors=a.tolist(), grating_s_mm=s.tolist(),
        lambda0_std_nm=lam0_std, gain_rel_std=gain_rel_std,
        residual_curvature_per_mm=resid_kappa,
        fixtures_deg=[0.0, *sorted(a for a in fixture_scans_nm if a != 0.0)],
        scans_per_fixture=int(straight.shape[0]))


def _good_scans(scans: ArrayLike, what: str) -> FloatArray:
    arr = np.asarray(scans, dtype=float)
    if arr.ndim != 3 or arr.shape[1:] != (CORES, PER_CORE):
        raise ValueError(f"fixture {what}: expected scans (n, {CORES}, {PER_CORE}), got "
                         f"{arr.shape}")
    ok = np.all(np.isfinite(arr), axis=(1, 2))
    if ok.sum() < 2:
        raise ValueError(f"fixture {what}: fewer than 2 complete scans (a grating read no peak)")
    return arr[ok]


# ------------------------------------------------------------------ the recording


def fixture_scenario(fixtures_deg: Sequence[float], dwell_s: float, rate_hz: float,
                     noise_pm: float, seed: int) -> dict[str, object]:
    """The calibration run: the catheter in each groove for ``dwell_s``, FBG at ``rate_hz``."""
    sched = ", ".join(f"{a:.6g}" for a in fixtures_deg)
    text = f"""
name = "fbg-shape-calibration"
seed = {seed}
duration_s = {dwell_s * len(fixtures_deg)}
[plant]
type = "ep_catheter"
phantom_enabled = false
fixture_schedule_deg = [{sched}]
fixture_dwell_s = {dwell_s}
[devices.fbg]
type = "fbg_interrogator"
fiber = "multicore_3x21"
rate_hz = {rate_hz}
noise_pm = {noise_pm}
[controller]
type = "scripted"
waypoints = [[0.0, 0.0, 0.0, 0.0]]
[reference]
path = "circle"
mode = "waypoints"
rate_hz = {min(rate_hz, 100.0)}
[metrics]
tracking_error = false
path_deviation = false
per_cycle = false
"""
    return tomllib.loads(text)


def record_fixtures(fixtures_deg: Sequence[float], dwell_s: float = 1.0,
                    settle_s: float = 0.2, rate_hz: float = 1000.0, noise_pm: float = 1.0,
                    seed: int = 7) -> dict[float, FloatArray]:
    """Run the fixtures through the FBG device; core wavelengths (n, 3, 21) per angle.

    Scans within ``settle_s`` after a groove change are dropped (the catheter being laid in).
    """
    from hil.run import run_scenario
    from hil.scenario.loader import validate

    sc = validate(fixture_scenario(fixtures_deg, dwell_s, rate_hz, noise_pm, seed),
                  "<fbg-shape calibration>")
    table = run_scenario(sc).table
    t = np.asarray(table["t_s"], dtype=float)
    peaks = np.column_stack([np.asarray(table[f"dev.fbg.peaks.wavelength_nm[{k}]"], dtype=float)
                             for k in range(64)]).reshape(-1, 4, 16)
    cores = np.stack([core_wavelengths_nm(p) for p in peaks])
    out: dict[float, FloatArray] = {}
    for j, angle in enumerate(fixtures_deg):
        sel = (t >= j * dwell_s + settle_s) & (t < (j + 1) * dwell_s - 1e-9)
        out[float(angle)] = np.concatenate([out.get(float(angle), np.empty((0, CORES,
                                                                               PER_CORE))),
                                            cores[sel]])
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil calibrate fbg-shape", description=__doc__.split(
        "\n")[0])
    ap.add_argument("--out", default=DEFAULT_OUT, help=f"calibration file (default {DEFAULT_OUT})")
    ap.add_argument("--fixtures", type=number_list, default=DEFAULT_FIXTURES,
                    help="groove angles in deg (the fixture board's grooves), comma separated; "
                         "must include 0 (straight) and a bent one")
    ap.add_argument("--dwell-s", type=positive_float, default=1.0,
                    help="time in each groove (s), > 0.3")
    ap.add_argument("--rate-hz", type=positive_float, default=1000.0,
                    help="interrogator scan rate (Hz), within the interrogator's range")
    ap.add_argument("--noise-pm", type=non_negative_float, default=1.0,
                    help="interrogator noise (pm RMS)")
    ap.add_argument("--seed", type=non_negative_int, default=7)
    args = ap.parse_args(argv)
    angles = list(args.fixtures)
    if 0.0 not in angles:
        ap.error("--fixtures must include 0 (the straight fixture gives λ0)")
    if all(a == 0.0 for a in angles):
        ap.error("--fixtures needs a bent fixture besides 0 (it gives the gain)")
    if not args.dwell_s > 0.3:
        ap.error("--dwell-s must be > 0.3 s (0.2 s settle + scans)")
    from hil.run import check_writable, validate_generated

    try:
        check_writable(args.out, "--out")  # before the recording, so that nothing is lost
        validate_generated(  # the plant's and the interrogator's own rules, by option
            fixture_scenario(angles, args.dwell_s, args.rate_hz, args.noise_pm, args.seed),
            "<fbg-shape calibration>", {"plant.fixture_schedule_deg": "--fixtures",
                                        "devices.fbg": "--rate-hz",
                                        "devices.fbg.noise_pm": "--noise-pm"})
    except HilError as exc:
        ap.exit(2, f"hil calibrate fbg-shape: {exc}\n")
    recs = record_fixtures(angles, args.dwell_s, rate_hz=args.rate_hz, noise_pm=args.noise_pm,
                           seed=args.seed)
    try:
        cal = fit_calibration(recs[0.0], recs)
    except ValueError as exc:  # e.g. no complete scan under a huge --noise-pm
        ap.exit(2, f"hil calibrate fbg-shape: {exc} (--noise-pm {args.noise_pm:g}, --rate-hz "
                   f"{args.rate_hz:g})\n")
    cal.write(args.out)
    g = float(np.hypot(*np.asarray(cal.gain_vectors)[0]))
    roll = math.degrees(math.atan2(cal.gain_vectors[0][1], cal.gain_vectors[0][0]))
    print(f"fbg-shape calibration -> {args.out}: gain {g:.5g} /(1/mm) (±{cal.gain_rel_std:.2%}), "
          f"core-0 roll {roll:.2f}°, λ0 σ {cal.lambda0_std_nm * 1e3:.3f} pm, residual "
          f"{cal.residual_curvature_per_mm:.3g} 1/mm, fixtures {cal.fixtures_deg}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
