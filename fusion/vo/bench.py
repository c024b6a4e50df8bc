"""``hil bench estimators.vo``: time per frame of the monocular VO on rendered 400x400 frames.

Frames are rendered here, not by the emulator (fusion may not import the physics): a
lego-like texture (grey stud grid, random coloured bricks with dark outlines) on a plane 150
mm ahead, warped into a 400x400, 90° diagonal FOV pinhole view by the plane's homography,
with sensor noise and a JPEG round trip as on the camera link. The tip moves on a bending
robot's circle (position and tilt together). Prints the mean / median / p95 / max CPU ms
(process time, so other load on a shared machine counts less) per frame of
``Tracker.process`` (ORB, matching, PnP; a keyframe's local bundle adjustment is counted in
the frame that makes it), the mean share of the ORB extraction in it, and the mean wall ms,
with OpenCV on one thread and on its default
threads (``--cv-threads``): more threads cut the wall time of a frame (what real time at 30 fps
needs) and add to its CPU (what a simulated-time run pays). The target is 15 ms on a 2-core
2.0 GHz machine.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray
from rich.console import Console
from rich.table import Table

from fusion.vo.features import ORB_SCORES, orb_size_error
from fusion.vo.tracker import TRACKING, Tracker, TrackerConfig
from hil.argtypes import int_in, non_negative_int, positive_float, positive_int
from hil.profile import REFERENCE_SPEED_RATIO

F64 = NDArray[np.float64]

#: Issue 9: VO time per 400 x 400 frame on the 2-core 2.0 GHz reference machine (ms).
REFERENCE_TARGET_MS = 15.0

#: Most frames a run renders: they are held in memory (0.5 MB each, 1.4 GB).
MAX_FRAMES = 3000

#: Nominal intrinsics of the 400x400, 90° diagonal FOV tip camera (datasheet).
SIZE_PX = 400
FOCAL_PX = (math.hypot(SIZE_PX, SIZE_PX) / 2) / math.tan(math.radians(45.0))
K_NOMINAL = np.array([[FOCAL_PX, 0, (SIZE_PX - 1) / 2], [0, FOCAL_PX, (SIZE_PX - 1) / 2],
                      [0, 0, 1.0]])


def lego_like_texture(seed: int = 0, size_px: int = 1600, mm_per_px: float = 0.25,
                      ) -> NDArray[np.uint8]:
    """A grey baseplate with an 8 mm stud grid and random coloured bricks (BGR uint8)."""
    rng = np.random.default_rng(seed)
    img = np.full((size_px, size_px, 3), 170, np.uint8)
    pitch = round(8.0 / mm_per_px)
    for y in range(pitch // 2, size_px, pitch):
        for x in range(pitch // 2, size_px, pitch):
            cv2.circle(img, (x, y), pitch // 3, (200, 200, 200), -1, cv2.LINE_AA)
            cv2.circle(img, (x, y), pitch // 3, (120, 120, 120), 1, cv2.LINE_AA)
    for _ in range(size_px * size_px // 9000):
        w, h = rng.integers(1, 5, 2) * pitch
        x, y = rng.integers(0, size_px - pitch, 2)
        colour = tuple(int(c) for c in rng.integers(20, 235, 3))
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), colour, -1)
        cv2.rectangle(img, (int(x), int(y)), (int(x + w), int(y + h)), (30, 30, 30), 2)
    return img


def render_plane(texture: NDArray[np.uint8], centre_mm: F64, rotation: F64,
                 distance_mm: float = 150.0, mm_per_px: float = 0.25) -> NDArray[np.uint8]:
    """View of the texture on the plane z = distance (centred on the origin) from a camera at
    ``centre_mm`` with orientation ``rotation`` (camera -> world)."""
    n = texture.shape[0]
    # texture pixel (a, b) -> world (x, y, distance)
    tex_to_world = np.array([[mm_per_px, 0, -n * mm_per_px / 2],
                             [0, mm_per_px, -n * mm_per_px / 2], [0, 0, 1.0]])
    r_cw = rotation.T
    # x_c = R_cw (X - C) with X = (x, y, d): columns x, y and the constant part
    m = np.column_stack([r_cw[:, 0], r_cw[:, 1], r_cw @ (np.array([0, 0, distance_mm])
                                                          - centre_mm)])
    h = K_NOMINAL @ m @ tex_to_world
    return cv2.warpPerspective(texture, h, (SIZE_PX, SIZE_PX), flags=cv2.INTER_LINEAR,
                               borderValue=(0, 0, 0))


def circle_pose(t_s: float, radius_mm: float = 10.0, period_s: float = 10.0,
                length_mm: float = 90.0) -> tuple[F64, F64]:
    """A bending robot's tip on a circle: lateral position with the matching tilt (2 x / L)."""
    a = 2 * math.pi * t_s / period_s
    r = min(t_s / 2.0, 1.0) * radius_mm
    p = np.array([r * math.cos(a), r * math.sin(a), -0.02 * r * r])
    rx, ry = -2 * p[1] / length_mm, 2 * p[0] / length_mm
    rot = cv2.Rodrigues(np.array([rx, ry, 0.0]))[0]
    return p, rot


def frames(n: int, seed: int = 0, noise_std_dn: float = 2.0, rate_hz: float = 30.0,
           ) -> list[tuple[F64, F64, NDArray[np.uint8]]]:
    """``n`` (position, rotation, JPEG-decoded frame) along `circle_pose`."""
    rng = np.random.default_rng(seed)
    tex = lego_like_texture(seed)
    out = []
    for k in range(n):
        p, rot = circle_pose(k / rate_hz)
        img = render_plane(tex, p, rot).astype(np.float32)
        img += rng.normal(0.0, noise_std_dn, img.shape).astype(np.float32)
        img8 = np.clip(img, 0, 255).astype(np.uint8)
        jpg = cv2.imencode(".jpg", img8, [cv2.IMWRITE_JPEG_QUALITY, 85])[1]
        out.append((p, rot, cv2.imdecode(jpg, cv2.IMREAD_COLOR)))
    return out


@dataclass(frozen=True)
class _Timing:
    """One run's figures: CPU ms per frame (total and its ORB extraction), mean wall ms,
    tracked frames, keyframes."""

    cpu_ms: NDArray[np.float64]
    orb_ms: NDArray[np.float64]
    wall_ms: float
    tracked: int
    keyframes: int


def _run(data: list[tuple[F64, F64, NDArray[np.uint8]]], config: TrackerConfig, repeat: int,
         ) -> _Timing:
    """The best of ``repeat`` runs by mean CPU per frame (``Tracker.process`` timed as its two
    halves: the ORB extraction, then matching, PnP and the map)."""
    best: _Timing | None = None
    for _ in range(repeat):
        tracker = Tracker(K_NOMINAL, SIZE_PX, SIZE_PX, config)
        cpu, orb, wall, tracked, keyframes = [], [], [], 0, 0
        for _, _, img in data:
            c0, t0 = time.process_time(), time.perf_counter()
            feats = tracker.extract(img)
            c1 = time.process_time()
            res = tracker.process_features(feats)
            c2 = time.process_time()
            wall.append(time.perf_counter() - t0)
            cpu.append(c2 - c0)
            orb.append(c1 - c0)
            tracked += res.state == TRACKING
            keyframes += res.keyframe
        run = _Timing(np.array(cpu) * 1e3, np.array(orb) * 1e3, float(np.mean(wall)) * 1e3,
                      tracked, keyframes)
        if best is None or run.cpu_ms.mean() < best.cpu_ms.mean():
            best = run
    assert best is not None
    return best


def main(argv: list[str]) -> int:
    """Print the per-frame time of the VO; returns 0."""
    ap = argparse.ArgumentParser(prog="hil bench estimators.vo", description=__doc__)
    ap.add_argument("--frames", type=int_in(1, MAX_FRAMES), default=300,
                    help=f"frames to run (30 Hz), at most {MAX_FRAMES} (held in memory)")
    ap.add_argument("--repeat", type=positive_int, default=2,
                    help="runs; the best mean is reported")
    ap.add_argument("--features", type=positive_int, default=TrackerConfig.n_features,
                    help="ORB features per frame")
    ap.add_argument("--levels", type=positive_int, default=TrackerConfig.n_levels,
                    help="ORB pyramid levels")
    ap.add_argument("--orb-score", choices=sorted(ORB_SCORES), default=TrackerConfig.orb_score,
                    help="how ORB ranks the FAST corners it keeps")
    ap.add_argument("--cv-threads", type=non_negative_int, nargs="+", default=[1, 0], metavar="N",
                    help="OpenCV thread counts to run with (0: OpenCV's default)")
    ap.add_argument("--speed-ratio", type=positive_float, default=REFERENCE_SPEED_RATIO,
                    help="this machine's speed / the 2-core 2.0 GHz reference "
                    f"(default {REFERENCE_SPEED_RATIO:g})")
    args = ap.parse_args(argv)
    if why := orb_size_error(args.features, args.levels, SIZE_PX, SIZE_PX):
        ap.error(f"{'--features' if why.startswith('n_features') else '--levels'}: {why}")
    config = TrackerConfig(n_features=args.features, n_levels=args.levels,
                           orb_score=args.orb_score)
    data = frames(args.frames)
    table = Table(title=f"mono_slam VO, {SIZE_PX}x{SIZE_PX} frames, {args.features} ORB "
                        f"features on {args.levels} levels ({args.orb_score} score), best of "
                        f"{args.repeat} runs")
    for col in ("cv threads", "frames", "tracked", "keyframes", "mean CPU ms", "of which ORB",
                "median", "p95", "max", "mean wall ms"):
        table.add_column(col, justify="right")
    before = cv2.getNumThreads()
    try:
        for n in args.cv_threads:
            cv2.setNumThreads(n if n > 0 else -1)  # -1: OpenCV's default
            r = _run(data, config, args.repeat)
            ms = r.cpu_ms
            table.add_row(str(n) if n > 0 else f"default ({cv2.getNumThreads()})", str(len(ms)),
                          str(r.tracked), str(r.keyframes), f"{ms.mean():.2f}",
                          f"{r.orb_ms.mean():.2f}", f"{np.median(ms):.2f}",
                          f"{np.percentile(ms, 95):.2f}", f"{ms.max():.2f}", f"{r.wall_ms:.2f}")
    finally:
        cv2.setNumThreads(before)
    console = Console(width=max(Console().width, 120))
    console.print(table)
    console.print(f"target (issue 9): <= {REFERENCE_TARGET_MS:g} ms per frame on the 2-core "
                  f"2.0 GHz reference = <= {REFERENCE_TARGET_MS / args.speed_ratio:.1f} ms here, "
                  f"assuming this machine is {args.speed_ratio:g}x faster (--speed-ratio)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
