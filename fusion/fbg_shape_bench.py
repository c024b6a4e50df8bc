"""``hil bench estimators.shape``: time per multi-core FBG shape estimate and its covariance.

The sizes of the catheter's fiber (3 cores x 21 gratings, §5.5.1): one estimate solves each
grating's curvature from the averaged wavelengths and integrates the PCC curve; its tip
covariance linearises that integration. Prints the median wall time of each; figures only.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from fusion import fbg_shape_math as fm
from fusion.fbg_shape import FbgShapeParams, ShapeReconstructor
from hil.argtypes import positive_int


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench estimators.shape",
                                 description="time per FBG shape estimate and covariance")
    ap.add_argument("--repeats", type=positive_int, default=300, help="timed calls per figure")
    args = ap.parse_args(argv)
    lam0 = 1530.0 + np.arange(fm.CORES * fm.PER_CORE, dtype=float).reshape(fm.CORES, -1)
    cal = fm.ShapeCalibration(
        lambda0_nm=lam0.tolist(), gain_vectors=fm.nominal_gain_vectors(0.0273, 0.0).tolist(),
        grating_s_mm=fm.nominal_grating_s_mm().tolist(), lambda0_std_nm=2.5e-4,
        gain_rel_std=1e-3, residual_curvature_per_mm=1e-5)
    rec = ShapeReconstructor(cal, FbgShapeParams(calibration="bench"))
    rng = np.random.default_rng(0)
    scans = lam0 * (1 + 1e-4 * rng.standard_normal((args.repeats, *lam0.shape)))
    t_shape, t_cov = [], []
    for scan in scans:
        t0 = time.perf_counter()
        kv, *_ = rec.shape(scan)
        t1 = time.perf_counter()
        rec.tip_cov(kv, 100)
        t_shape.append(t1 - t0)
        t_cov.append(time.perf_counter() - t1)
    print(f"fbg_shape, {fm.CORES} cores x {fm.PER_CORE} gratings: shape "
          f"{np.median(t_shape) * 1e3:.3f} ms, tip covariance {np.median(t_cov) * 1e3:.3f} ms "
          f"per estimate (median of {args.repeats}); one estimate per 100 scans at 1 kHz = 10 Hz")
    return 0
