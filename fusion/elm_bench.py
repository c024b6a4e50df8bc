"""``hil bench estimators.elm``: time per RLS update and per prediction of the FBG ELM.

The sizes of §6.4.2 and of the ``fbg_elm`` estimator: 16 wavelengths in, N = 200 RBF nodes,
7 outputs (position and quaternion), N0 = 450 pairs for the batch initialisation. Prints the
median wall time of each operation; figures only, no pass/fail.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable

import numpy as np

from fusion.elm import RbfLayer, RlsElm
from hil.argtypes import positive_int


def _median_us(fn: Callable[[int], object], repeats: int) -> float:
    times = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn(i)
        times[i] = time.perf_counter() - t0
    return float(np.median(times) * 1e6)


def main(argv: list[str] | None = None) -> int:
    """Run the bench; ``--hidden``, ``--inputs``, ``--repeats`` change the sizes."""
    ap = argparse.ArgumentParser(prog="hil bench estimators.elm",
                                 description="time per RLS update and prediction of the ELM")
    ap.add_argument("--hidden", type=positive_int, default=200, help="hidden RBF nodes N (200)")
    ap.add_argument("--inputs", type=positive_int, default=16, help="wavelengths per scan (16)")
    ap.add_argument("--init", type=positive_int, default=450, help="initialisation pairs N0 (450)")
    ap.add_argument("--repeats", type=positive_int, default=2000, help="timed calls per figure")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(args.init + args.repeats, args.inputs))
    z = rng.normal(size=(len(x), 7))
    elm = RlsElm(RbfLayer.random(args.inputs, args.hidden, rng), forgetting=0.9995, ridge=1e-3)
    t0 = time.perf_counter()
    elm.initialise(x[:args.init], z[:args.init])
    init_ms = (time.perf_counter() - t0) * 1e3
    k = args.init
    update = _median_us(lambda i: elm.update(x[k + i], z[k + i]), args.repeats)
    predict = _median_us(lambda i: elm.predict(x[k + i]), args.repeats)
    phi = elm.layer(x[k])
    leverage = _median_us(lambda i: elm.leverage(phi), args.repeats)
    print(f"ELM N={args.hidden} hidden, {args.inputs} inputs, 7 outputs, N0={args.init}")
    print(f"  batch initialisation:            {init_ms:8.2f} ms")
    print(f"  RLS update (Eq. 6.30, 6.37):     {update:8.1f} us")
    print(f"  prediction (Eq. 6.26):           {predict:8.1f} us")
    print(f"  + covariance leverage phi'P phi: {leverage:8.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
