"""``hil bench devices`` (camera): render cost, JPEG size and the sustained HTTP stream rate.

1. Render + encode in this process, per scene and OpenCV thread count (1 and the default):
   render time per frame (median / p95) plain, with the emulator's conditions (noise, blur)
   and with every effect on (moving hand, LED, fast-motion blur); JPEG encode time and size,
   ORB features per frame.
2. ``python -m devices.camera.serve --port 0 --fps 30`` as its own process (lego, liver, lego
   with hand + LED, the latter also with single-threaded OpenCV), read by our driver through
   `HttpStreamLink` under a `WallClock` for ``--seconds``: sustained fps, dropped frames
   (counter gaps), reconnects, capture-to-driver latency (driver time.time() minus the part's
   X-Timestamp, same host).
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
from devices.camera.serve import circular_pose
from devices.physics.camera_scene import Conditions, LedSpot, Occluder, Pose, orb_feature_count
from hil.clock import WallClock
from hil.graph import GraphBuilder
from hil.node import Context, Node
from hil.process import served
from hil.runtime import Runtime

#: Environment variable OpenCV reads for its worker-thread count at start-up.
CV_THREADS_ENV = "OPENCV_FOR_THREADS_NUM"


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


def _pct(samples_ms: list[float]) -> tuple[float, float]:
    """(median, p95) in ms."""
    return float(np.median(samples_ms)), float(np.percentile(samples_ms, 95))


def render_figures(scene: str, n_frames: int) -> dict[str, float]:
    """Render + encode ``n_frames`` along the serve animation; timings in ms, size in kB.

    Three render timings per frame: ``plain`` (no effects), ``emulator`` (the emulator's own
    conditions: sensor noise, motion blur of the animation) and ``effects`` (noise, a moving
    hand covering half the view, the external LED and a ~4 px motion blur of a fast tip).
    """
    emu = CameraEmulator(CameraConfig(scene=scene))
    state = emu.initial_state()
    rng = np.random.default_rng(0)
    rate = emu.config.rate_hz
    length = emu.config.robot_length_mm
    times: dict[str, list[float]] = {"plain": [], "emulator": [], "effects": [], "encode": []}
    size_kb, feats = [], []
    for k in range(n_frames + 3):
        t = k / rate
        pos, rot = circular_pose(t, length, 15.0, 10.0)
        fast_prev = Pose(*circular_pose(t - 1 / rate, length, 15.0, 2.0))
        fast = circular_pose(t, length, 15.0, 2.0)
        effects = Conditions(gain=1.0, led=LedSpot((200 + 120 * np.cos(t), 200 + 120 * np.sin(t))),
                             occluder=Occluder(0.5, 0.6 * np.sin(t), 2 * t),
                             noise_std_dn=emu.config.noise_std_dn, exposure_fraction=0.5)
        t0 = time.perf_counter()
        emu.scene.render(pos, rot, Conditions())
        t1 = time.perf_counter()
        img = emu.scene.render(pos, rot, emu.conditions(t), rng, state.previous)
        t2 = time.perf_counter()
        jpeg = codec.encode_jpeg(img, emu.config.jpeg_quality)
        t3 = time.perf_counter()
        emu.scene.render(*fast, effects, rng, fast_prev)
        t4 = time.perf_counter()
        state.previous = Pose(np.asarray(pos), np.asarray(rot))
        if k < 3:
            continue  # warm-up (texture mips, caches)
        for key, dt in (("plain", t1 - t0), ("emulator", t2 - t1), ("encode", t3 - t2),
                        ("effects", t4 - t3)):
            times[key].append(1e3 * dt)
        size_kb.append(len(jpeg) / 1024)
        if k % 10 == 0:
            feats.append(orb_feature_count(img))
    out = {"encode_mean": float(np.mean(times["encode"])), "jpeg_kb": float(np.mean(size_kb)),
           "orb": float(np.mean(feats))}
    for key in ("plain", "emulator", "effects"):
        out[f"{key}_med"], out[f"{key}_p95"] = _pct(times[key])
    return out


#: ``hil serve camera`` flags that keep every image effect on for the whole stream.
EFFECT_FLAGS = ("--occlusion", "0", "1e9", "0.5", "--moving", "--led", "0", "1e9")


@contextlib.contextmanager
def opencv_threads(n: int | None) -> Iterator[None]:
    """OpenCV worker threads in this process and in the servers it starts (None = default)."""
    before_env, before = os.environ.get(CV_THREADS_ENV), cv2.getNumThreads()
    if n is not None:
        os.environ[CV_THREADS_ENV] = str(n)
        cv2.setNumThreads(n)
    try:
        yield
    finally:
        cv2.setNumThreads(before)
        if before_env is None:
            os.environ.pop(CV_THREADS_ENV, None)
        else:
            os.environ[CV_THREADS_ENV] = before_env


def stream_figures(scene: str, fps: float, seconds: float,
                   extra: tuple[str, ...] = ()) -> dict[str, float]:
    """Serve in a subprocess (``extra`` serve flags), read with HttpStreamLink + driver."""
    with served("devices.camera.serve", "--port", "0", "--fps", str(fps), "--scene", scene,
                *extra, what="camera server", deadline_s=20.0) as (_, url):
        if not url.startswith("http://"):
            raise RuntimeError(f"camera server printed {url!r}, expected its URL")
        b = GraphBuilder()
        b.add(CameraDriverNode("camera"))
        b.add(_LatencySink("sink"))
        b.connect("camera.frames", "sink.frames")
        b.external_link("camera.wire", url)
        rt = Runtime(b.build(), WallClock(), 0)
        rt.run(seconds)
        stats = rt.contexts["camera"].state.stats
        arr: _Arrivals = rt.contexts["sink"].state
    wall = arr.wall_s
    span = wall[-1] - wall[0] if len(wall) > 1 else float("nan")
    lat = np.array(arr.latency_s) * 1e3
    return {"frames": stats.frames, "fps": (len(wall) - 1) / span if len(wall) > 1 else 0.0,
            "dropped": stats.dropped, "reconnects": stats.reconnects, "errors": stats.errors,
            "lat_median": float(np.median(lat)) if lat.size else float("nan"),
            "lat_p95": float(np.percentile(lat, 95)) if lat.size else float("nan"),
            "mbit_s": stats.bytes_received * 8 / 1e6 / seconds}


def main(argv: list[str]) -> int:
    """Print the camera figures as rich tables; 0 on success."""
    p = argparse.ArgumentParser(prog="hil bench devices.camera")
    p.add_argument("--frames", type=int, default=60, help="frames rendered per scene")
    p.add_argument("--seconds", type=float, default=5.0, help="stream duration (s)")
    p.add_argument("--fps", type=float, default=30.0)
    args = p.parse_args(argv)
    console = Console(width=max(Console().width, 100))

    default_threads = cv2.getNumThreads()
    t = Table(title="tip camera: render 400x400, 90 deg diagonal FOV (this process), ms per "
                    "frame, median / p95")
    for col in ("scene", "cv threads", "plain", "emulator (noise, blur)",
                "+ hand, LED, fast blur", "JPEG enc.", "JPEG kB", "ORB feats"):
        t.add_column(col, justify="right")
    for scene in ("lego", "liver"):
        for threads in (1, default_threads):
            with opencv_threads(threads):
                f = render_figures(scene, args.frames)
            t.add_row(scene, str(threads), *(f"{f[k + '_med']:.2f} / {f[k + '_p95']:.2f}"
                                              for k in ("plain", "emulator", "effects")),
                      f"{f['encode_mean']:.1f}", f"{f['jpeg_kb']:.1f}", f"{f['orb']:.0f}")
    console.print(t)

    s = Table(title=f"tip camera: MJPEG over HTTP at {args.fps:g} fps -> HttpStreamLink -> "
                    f"driver ({args.seconds:g} s, loopback)")
    for col in ("scene", "effects", "cv threads", "frames", "fps", "lost", "reconn.", "errors",
                "lat. med ms", "lat. p95 ms", "Mbit/s"):
        s.add_column(col, justify="right")
    runs = (("lego", False, None), ("liver", False, None), ("lego", True, None),
            ("lego", True, 1))
    for scene, fx, threads in runs:
        with opencv_threads(threads):
            f = stream_figures(scene, args.fps, args.seconds, EFFECT_FLAGS if fx else ())
        s.add_row(scene, "hand+LED" if fx else "-",
                  str(threads if threads is not None else default_threads), str(f["frames"]),
                  f"{f['fps']:.1f}", str(f["dropped"]), str(f["reconnects"]), str(f["errors"]),
                  f"{f['lat_median']:.1f}", f"{f['lat_p95']:.1f}", f"{f['mbit_s']:.1f}")
    console.print(s)
    console.print("latency = driver arrival (time.time) minus X-Timestamp (capture start); it "
                  "includes the render + JPEG encode in the server.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
