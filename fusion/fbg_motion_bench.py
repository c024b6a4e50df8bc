"""``hil bench estimators.motion``: time per update of template matching and the FBG network."""

from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from fusion.fbg_motion import FbgMotionModel
from fusion.template_motion import TemplateMotionParams, match_block, to_gray
from hil.argtypes import positive_int

#: Side of the timed frames (px).
SIZE_PX = 400


def _best_ms(fn, repeat: int, number: int) -> float:  # noqa: ANN001 - any callable
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best * 1e3


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="hil bench estimators.motion", description=__doc__)
    ap.add_argument("--repeat", type=positive_int, default=3, help="best of this many runs")
    ap.add_argument("--template-px", type=int, default=100,
                    help=f"template side (px), 8..{SIZE_PX}")
    ap.add_argument("--search-px", type=int, default=40, help="search margin (px), >= 1")
    args = ap.parse_args(argv)
    try:  # the estimator's own checks, then the bench's frame
        TemplateMotionParams(template_px=args.template_px, search_px=args.search_px)
    except ValueError as exc:
        ap.error(f"--template-px / --search-px: {exc}")
    if args.template_px > SIZE_PX:
        ap.error(f"--template-px: expected at most the {SIZE_PX} px frame, got "
                 f"{args.template_px}")
    rng = np.random.default_rng(0)
    noise = rng.uniform(0, 255, (460, 460, 3)).astype(np.float32)
    tex = cv2.GaussianBlur(noise, (0, 0), 2.0).astype(np.uint8)
    a, b = tex[:SIZE_PX, :SIZE_PX], tex[7:SIZE_PX + 7, 5:SIZE_PX + 5]
    top_left = ((SIZE_PX - args.template_px) // 2,) * 2

    def tm_update() -> None:
        match_block(to_gray(a), to_gray(b), top_left, args.template_px, args.search_px)

    n, h = 16, 32
    model = FbgMotionModel(n, np.zeros(2 * n), np.ones(2 * n), np.zeros(2), np.ones(2),
                           (rng.normal(size=(2 * n, h)), rng.normal(size=(h, h)),
                            rng.normal(size=(h, 2))),
                           (np.zeros(h), np.zeros(h), np.zeros(2)), np.ones(2), 0.6)
    dlam, lam = rng.normal(size=(1, n)), rng.normal(size=(1, n))
    tm = _best_ms(tm_update, args.repeat, 200)
    nn = _best_ms(lambda: model.predict(dlam, lam), args.repeat, 2000)
    print(f"template_motion: {tm:.3f} ms per update (400x400 BGR frame, "
          f"{args.template_px} px template, +-{args.search_px} px search)")
    print(f"fbg_motion network: {nn * 1e3:.1f} us per update (16 gratings, 2 x {h} tanh)")
    return 0
