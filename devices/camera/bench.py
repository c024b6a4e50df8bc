"""``hil bench devices`` (camera): render cost, JPEG size and the sustained HTTP stream rate.

1. Render + encode in this process, per scene and OpenCV thread count (1 and the default):
   render time per frame (median / p95) plain, with the emulator's conditions (noise, blur),
   with every effect on (moving hand over half the view, LED, noise, the ~5 px blur of a fast
   tip) and the same with a long 30 px blur at 45 deg; JPEG encode time and size, ORB features
   per frame. The render target of issue 8 is <= 5 ms per frame on a 2-core 2.0 GHz machine;
   here that is 5 ms / ``--speed-ratio`` (this machine's speed relative to that one, default
   3.4, measured with the same code on both).
2. ``python -m devices.camera.serve --port 0 --fps 30`` as its own process (lego, liver, lego
   with every effect on: moving hand, LED, fast tip; the latter also with 1 and with OpenCV's
   default thread count), read by our driver through `HttpStreamLink` under a `WallClock` for
   ``--seconds``: sustained fps, dropped frames (counter gaps), reconnects, capture-to-driver
   latency (driver time.time() minus the part's X-Timestamp, same host).
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from devices.camera import codec
from devices.camera.emulator import CameraConfig, CameraEmulator
from devices.camera.messages import CameraFrame
from devices.camera.nodes import CameraDriverNode
from devices.camera.serve import DEFAULT_CV_THREADS, circular_pose
from devices.physics.camera_scene import (
    Conditions,
    LedSpot,
    Occluder,
    Pose,
    forget_cached_layers,
    orb_feature_count,
)
from hil.argtypes import positive_float, positive_int
from hil.clock import WallClock
from hil.graph import GraphBuilder
from hil.node import Context, Node
from hil.process import served
from hil.profile import REFERENCE_SPEED_RATIO
from hil.runtime import Runtime

#: Issue 8: render time per 400 x 400 frame on the 2-core 2.0 GHz reference machine (ms).
REFERENCE_TARGET_MS = 5.0
SPEED_RATIO = REFERENCE_SPEED_RATIO
#: The long blur of the last render column: image motion (px) during the exposure, at 45 deg.
LONG_BLUR_PX = 30.0


@dataclass
class _Arrivals:
    latency_s: list[float] = field(default_factory=list)
    wall_s: list[float] = field(default_factory=list)


class _LatencySink(Node):
    """Records capture-to-driver latency of each frame (same host clock)."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("frames", CameraFrame, on_message=self._on_frame)

    def initial_state(self, rng: np.random.Generator) -> _Arrivals:
        return _Arrivals()

    def _on_frame(self, ctx: Context, msg: CameraFrame) -> None:  # type: ignore[override]
        now = time.time()
        ctx.state.latency_s.append(now - msg.t_sample_s)
        ctx.state.wall_s.append(now)


def _pct(samples_ms: list[float]) -> tuple[float, float, float]:
    """(best, median, p95) in ms."""
    return (float(np.min(samples_ms)), float(np.median(samples_ms)),
            float(np.percentile(samples_ms, 95)))


def render_figures(scene: str, n_frames: int) -> dict[str, float]:
    """Render + encode ``n_frames`` along the serve animation; timings in ms, size in kB.

    Four render timings per frame: ``plain`` (no effects), ``emulator`` (the emulator's own
    conditions: sensor noise, motion blur of the animation), ``effects`` (noise, a moving
    hand covering half the view, the external LED and the ~5 px motion blur of a fast tip) and
    ``long`` (the same with a ``LONG_BLUR_PX`` blur at 45 deg: the tip moving sideways).
    """
    emu = CameraEmulator(CameraConfig(scene=scene))
    state = emu.initial_state()
    rng = np.random.default_rng(0)
    rate = emu.config.rate_hz
    length = emu.config.robot_length_mm
    exposure = 0.5
    # Sideways tip shift (mm, tip frame) that moves the scene LONG_BLUR_PX in the exposure.
    shift_mm = (LONG_BLUR_PX / exposure * emu.scene.nominal_distance_mm
                / emu.camera.focal_px / np.sqrt(2))
    keys = ("plain", "emulator", "effects", "long", "encode")
    times: dict[str, list[float]] = {k: [] for k in keys}
    size_kb, feats = [], []
    for k in range(n_frames + 3):
        t = k / rate
        pos, rot = circular_pose(t, length, 15.0, 10.0)
        fast_prev = Pose(*circular_pose(t - 1 / rate, length, 15.0, 2.0))
        fast = circular_pose(t, length, 15.0, 2.0)
        sideways_prev = Pose(fast[0] + fast[1] @ np.array([shift_mm, shift_mm, 0.0]), fast[1])
        effects = Conditions(gain=1.0, led=LedSpot((200 + 120 * np.cos(t), 200 + 120 * np.sin(t))),
                             occluder=Occluder(0.5, 0.6 * np.sin(t), 2 * t),
                             noise_std_dn=emu.config.noise_std_dn, exposure_fraction=exposure)
        t0 = time.perf_counter()
        emu.scene.render(pos, rot, Conditions())
        t1 = time.perf_counter()
        img = emu.scene.render(pos, rot, emu.conditions(t), rng, state.previous)
        t2 = time.perf_counter()
        jpeg = codec.encode_jpeg(img, emu.config.jpeg_quality)
        forget_cached_layers()  # the hand moves every frame: no cache hit from an earlier render
        t3 = time.perf_counter()
        emu.scene.render(*fast, effects, rng, fast_prev)
        t4 = time.perf_counter()
        forget_cached_layers()
        t4_long = time.perf_counter()
        emu.scene.render(*fast, effects, rng, sideways_prev)
        t5 = time.perf_counter()
        state.previous = Pose(np.asarray(pos), np.asarray(rot))
        if k < 3:
            continue  # warm-up (texture mips, caches)
        for key, dt in (("plain", t1 - t0), ("emulator", t2 - t1), ("encode", t3 - t2),
                        ("effects", t4 - t3), ("long", t5 - t4_long)):
            times[key].append(1e3 * dt)
        size_kb.append(len(jpeg) / 1024)
        if k % 10 == 0:
            feats.append(orb_feature_count(img))
    out = {"encode_mean": float(np.mean(times["encode"])), "jpeg_kb": float(np.mean(size_kb)),
           "orb": float(np.mean(feats))}
    for key in ("plain", "emulator", "effects", "long"):
        out[f"{key}_min"], out[f"{key}_med"], out[f"{key}_p95"] = _pct(times[key])
    return out


#: ``hil serve camera`` flags that keep every image effect on for the whole stream: a moving
#: hand over half the view, the LED, and a tip circling every 2 s (a ~5 px motion blur).
EFFECT_FLAGS = ("--occlusion", "0", "1e9", "0.5", "--moving", "--led", "0", "1e9",
                "--period", "2")


@contextlib.contextmanager
def opencv_threads(n: int) -> Iterator[None]:
    """OpenCV worker threads in this process (0 = OpenCV's default, one per core)."""
    before = cv2.getNumThreads()
    cv2.setNumThreads(n if n > 0 else -1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def stream_figures(scene: str, fps: float, seconds: float, extra: tuple[str, ...] = (),
                   cv_threads: int = DEFAULT_CV_THREADS) -> dict[str, float]:
    """Serve in a subprocess (``extra`` serve flags), read with HttpStreamLink + driver."""
    with served("devices.camera.serve", "--port", "0", "--fps", str(fps), "--scene", scene,
                "--cv-threads", str(cv_threads), *extra, what="camera server",
                deadline_s=20.0) as (proc, url):
        if not url.startswith("http://"):
            raise RuntimeError(f"camera server printed {url!r}, expected its URL")
        cpu0, wall0 = _cpu_s(proc.pid), time.perf_counter()
        b = GraphBuilder()
        b.add(CameraDriverNode("camera"))
        b.add(_LatencySink("sink"))
        b.connect("camera.frames", "sink.frames")
        b.external_link("camera.wire", url)
        rt = Runtime(b.build(), WallClock(), 0)
        rt.run(seconds)
        stats = rt.contexts["camera"].state.stats
        arr: _Arrivals = rt.contexts["sink"].state
        cpu_pct = 100 * (_cpu_s(proc.pid) - cpu0) / (time.perf_counter() - wall0)
    wall = arr.wall_s
    span = wall[-1] - wall[0] if len(wall) > 1 else float("nan")
    lat = np.array(arr.latency_s) * 1e3
    return {"frames": stats.frames, "fps": (len(wall) - 1) / span if len(wall) > 1 else 0.0,
            "dropped": stats.dropped, "reconnects": stats.reconnects, "errors": stats.errors,
            "lat_median": float(np.median(lat)) if lat.size else float("nan"),
            "lat_p95": float(np.percentile(lat, 95)) if lat.size else float("nan"),
            "mbit_s": stats.bytes_received * 8 / 1e6 / seconds, "cpu_pct": cpu_pct}


def _cpu_s(pid: int) -> float:
    """CPU time (user + system, s) of a process from /proc (Linux), NaN elsewhere."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return float("nan")


def _verdict(best_ms: float, median_ms: float, p95_ms: float, target_ms: float) -> str:
    """The cell text coloured against the target: green p95 within, yellow median, else red."""
    colour = "green" if p95_ms <= target_ms else "yellow" if median_ms <= target_ms else "red"
    return f"[{colour}]{best_ms:.2f} {median_ms:.2f} / {p95_ms:.2f}[/]"


def main(argv: list[str]) -> int:
    """Print the camera figures as rich tables; 0 on success."""
    p = argparse.ArgumentParser(prog="hil bench devices.camera")
    p.add_argument("--frames", type=positive_int, default=60, help="frames rendered per scene")
    p.add_argument("--seconds", type=positive_float, default=5.0, help="stream duration (s)")
    p.add_argument("--fps", type=positive_float, default=30.0, help="stream frame rate (Hz)")
    p.add_argument("--speed-ratio", type=positive_float, default=SPEED_RATIO,
                   help=f"this machine's speed over the 2-core 2.0 GHz reference machine's "
                        f"(default {SPEED_RATIO:g})")
    args = p.parse_args(argv)
    console = Console(width=max(Console().width, 120))
    target_ms = REFERENCE_TARGET_MS / args.speed_ratio

    default_threads = cv2.getNumThreads()
    t = Table(title="tip camera: render 400x400, 90 deg diagonal FOV (this process), ms per "
                    "frame: best median / p95 (wall clock)")
    for col in ("scene", "cv thr.", "plain", "emulator", "all effects",
                f"all, {LONG_BLUR_PX:g} px blur", "JPEG ms", "kB", "ORB"):
        t.add_column(col, justify="right", no_wrap=col not in ("JPEG ms", "kB", "ORB"))
    for scene in ("lego", "liver"):
        for threads in sorted({1, default_threads}):
            with opencv_threads(threads):
                f = render_figures(scene, args.frames)
            t.add_row(scene, str(threads),
                      *(_verdict(f[k + "_min"], f[k + "_med"], f[k + "_p95"], target_ms)
                        for k in ("plain", "emulator", "effects", "long")),
                      f"{f['encode_mean']:.1f}", f"{f['jpeg_kb']:.1f}", f"{f['orb']:.0f}")
    console.print(t)
    console.print("emulator: its own conditions (noise, the animation's blur); all effects: "
                  "noise, moving hand over half the view, LED, ~5 px blur of a fast tip; the "
                  f"last column with a {LONG_BLUR_PX:g} px blur at 45 deg instead.", markup=False)
    console.print(f"render target (issue 8): <= {REFERENCE_TARGET_MS:g} ms per frame on the "
                  f"2-core 2.0 GHz reference machine = <= {target_ms:.2f} ms here, assuming this "
                  f"machine is {args.speed_ratio:g}x faster (--speed-ratio); green: p95 within, "
                  f"yellow: median within, red: over. Load now: {_load()}.", markup=False)

    s = Table(title=f"tip camera: MJPEG over HTTP at {args.fps:g} fps -> HttpStreamLink -> "
                    f"driver ({args.seconds:g} s, loopback)")
    for col in ("scene", "effects", "cv thr.", "frames", "fps", "lost", "reconn.", "errors",
                "lat. med ms", "lat. p95 ms", "Mbit/s", "server CPU %"):
        s.add_column(col, justify="right")
    runs = (("lego", False, DEFAULT_CV_THREADS), ("liver", False, DEFAULT_CV_THREADS),
            ("lego", True, DEFAULT_CV_THREADS), ("liver", True, DEFAULT_CV_THREADS),
            ("lego", True, 1 if DEFAULT_CV_THREADS != 1 else 0))
    held = []
    for scene, fx, threads in runs:
        f = stream_figures(scene, args.fps, args.seconds, EFFECT_FLAGS if fx else (), threads)
        s.add_row(scene, "all" if fx else "-",
                  str(threads) if threads > 0 else f"0 ({default_threads})",
                  str(f["frames"]), f"{f['fps']:.1f}", str(f["dropped"]), str(f["reconnects"]),
                  str(f["errors"]), f"{f['lat_median']:.1f}", f"{f['lat_p95']:.1f}",
                  f"{f['mbit_s']:.1f}", f"{f['cpu_pct']:.0f}")
        if fx and threads == DEFAULT_CV_THREADS:
            held.append(f["fps"] >= 0.97 * args.fps and f["dropped"] == 0 and f["errors"] == 0)
    console.print(s)
    console.print("effects 'all': moving hand over half the view, LED, tip circling every 2 s "
                  "(~5 px blur); latency = driver arrival (time.time) minus X-Timestamp (capture "
                  "start), it includes the render + JPEG encode in the server.", markup=False)
    console.print(f"stream with every effect on (server default --cv-threads "
                  f"{DEFAULT_CV_THREADS}): "
                  + ("holds" if all(held) else "does NOT hold")
                  + f" {args.fps:g} fps with 0 lost frames", markup=False)
    return 0


def _load() -> str:
    """1-minute load average / cores (other processes share the CPU), or '?'."""
    try:
        return f"{os.getloadavg()[0]:.1f} on {os.cpu_count()} cores"
    except OSError:
        return "?"


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
