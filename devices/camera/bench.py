"""``hil bench devices`` (camera): render cost, JPEG size and the sustained HTTP stream rate.

1. Render + encode in this process, per scene: render time per frame (mean / p95), JPEG encode
   time and size, ORB features per frame.
2. ``python -m devices.camera.serve --port 0 --fps 30`` as its own process, read by our driver
   through `HttpStreamLink` under a `WallClock` for ``--seconds``: sustained fps, dropped
   frames (counter gaps), reconnects, capture-to-driver latency (driver time.time() minus the
   part's X-Timestamp, same host).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from rich.console import Console
from rich.table import Table

from devices.camera import codec
from devices.camera.emulator import CameraConfig, CameraEmulator
from devices.camera.messages import CameraFrame
from devices.camera.nodes import CameraDriverNode
from devices.camera.serve import circular_pose
from devices.physics.camera_scene import Pose, orb_feature_count
from hil.clock import WallClock
from hil.graph import GraphBuilder
from hil.node import Context, Node
from hil.process import served
from hil.runtime import Runtime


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


def render_figures(scene: str, n_frames: int) -> dict[str, float]:
    """Render + encode ``n_frames`` along the serve animation; timings in ms, size in kB."""
    emu = CameraEmulator(CameraConfig(scene=scene))
    state = emu.initial_state()
    rng = np.random.default_rng(0)
    render_ms, encode_ms, size_kb, feats = [], [], [], []
    for k in range(n_frames + 3):
        t = k / emu.config.rate_hz
        pos, rot = circular_pose(t, emu.config.robot_length_mm, 15.0, 10.0)
        t0 = time.perf_counter()
        img = emu.scene.render(pos, rot, emu.conditions(t), rng, state.previous)
        t1 = time.perf_counter()
        jpeg = codec.encode_jpeg(img, emu.config.jpeg_quality)
        t2 = time.perf_counter()
        state.previous = Pose(np.asarray(pos), np.asarray(rot))
        if k < 3:
            continue  # warm-up (texture mips, caches)
        render_ms.append(1e3 * (t1 - t0))
        encode_ms.append(1e3 * (t2 - t1))
        size_kb.append(len(jpeg) / 1024)
        if k % 10 == 0:
            feats.append(orb_feature_count(img))
    return {"render_mean": float(np.mean(render_ms)), "render_p95": float(np.percentile(render_ms,
                                                                                      95)),
            "encode_mean": float(np.mean(encode_ms)), "jpeg_kb": float(np.mean(size_kb)),
            "orb": float(np.mean(feats))}


def stream_figures(scene: str, fps: float, seconds: float) -> dict[str, float]:
    """Serve in a subprocess, read with HttpStreamLink + driver for ``seconds``."""
    with served("devices.camera.serve", "--port", "0", "--fps", str(fps), "--scene", scene,
                what="camera server", deadline_s=20.0) as (_, url):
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

    t = Table(title="tip camera: render 400x400, 90 deg diagonal FOV (this process)")
    for col in ("scene", "render ms", "render p95 ms", "JPEG enc. ms", "JPEG kB", "ORB feats"):
        t.add_column(col, justify="right")
    for scene in ("lego", "liver"):
        f = render_figures(scene, args.frames)
        t.add_row(scene, f"{f['render_mean']:.1f}", f"{f['render_p95']:.1f}",
                  f"{f['encode_mean']:.1f}", f"{f['jpeg_kb']:.1f}", f"{f['orb']:.0f}")
    console.print(t)

    s = Table(title=f"tip camera: MJPEG over HTTP at {args.fps:g} fps -> HttpStreamLink -> "
                    f"driver ({args.seconds:g} s, loopback)")
    for col in ("scene", "frames", "fps", "lost", "reconn.", "errors", "lat. med ms",
                "lat. p95 ms", "Mbit/s"):
        s.add_column(col, justify="right")
    for scene in ("lego",):
        f = stream_figures(scene, args.fps, args.seconds)
        s.add_row(scene, str(f["frames"]), f"{f['fps']:.1f}", str(f["dropped"]),
                  str(f["reconnects"]), str(f["errors"]), f"{f['lat_median']:.1f}",
                  f"{f['lat_p95']:.1f}", f"{f['mbit_s']:.1f}")
    console.print(s)
    console.print("latency = driver arrival (time.time) minus X-Timestamp (capture start); it "
                  "includes the render + JPEG encode in the server.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
