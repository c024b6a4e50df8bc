"""``hil serve camera``: the emulated tip camera as an MJPEG-over-HTTP server (own process).

    hil serve camera [--port 8080] [--scene lego|liver] [--fps 30] [fault options]
    python -m devices.camera.serve --port 0          # any free port

Serves ``/stream`` (``multipart/x-mixed-replace`` MJPEG, one part per frame with
X-Frame-Counter = k and X-Timestamp = Unix time of exposure k, at k / fps s; a machine too
slow to render every frame skips slots, seen as counter gaps) and ``/snapshot.jpg`` (the
latest frame) on 127.0.0.1, and prints the stream URL as one flushed line. No plant runs in this
process, so the tip follows a slow circular motion (constant-curvature bend of
``--bend-deg`` whose plane turns once every ``--period`` s). Each client gets the newest frame
when it is ready for one (a slow client sees counter gaps, as with a real camera server);
with nobody watching, the counter advances but nothing is rendered (no CPU burnt).
A stream cut closes every client connection and answers 503 for ``--cut-duration`` s.
Disturbances as in a scenario: ``--occlusion START END COVERAGE [--moving]``,
``--darkness START END``, ``--lighting START END GAIN``, ``--led START END`` (seconds since the
server started). ``--cv-threads`` sets OpenCV's worker threads for the render + JPEG encode
(default `DEFAULT_CV_THREADS`; 0 = OpenCV's own default, one per core). Ctrl-C or SIGTERM stops
it with exit code 0.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import cv2
import numpy as np

from devices.camera import codec
from devices.camera.emulator import (
    CameraConfig,
    CameraEmulator,
    CameraFaults,
    parse_disturbances,
)
from hil import kinematics as km
from hil.argtypes import port
from hil.process import announce, stop_on_signals

#: Parts a client may wait for before its connection is called dead (s).
CLIENT_WAIT_S = 2.0
#: OpenCV worker threads of the server. One: a frame is ~2-4 ms of render + JPEG here, its
#: parallel parts are short, and on a 2-core machine the sim and the client need the other
#: core. `hil bench devices.camera` (2 cores, busy) measured no difference with OpenCV's
#: default of 2 threads: 30 fps, 0 lost, latency 8-16 ms median, server CPU 20-31 % either way.
DEFAULT_CV_THREADS = 1


class CameraServer(ThreadingHTTPServer):
    """HTTP server + the latest captured part, shared with the handler threads."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, address: tuple[str, int], emulator: CameraEmulator,
                 stopping: threading.Event | None = None) -> None:
        super().__init__(address, CameraHandler)
        self.emulator = emulator
        self.cond = threading.Condition()
        self.seq = 0
        self.part: bytes | None = None
        self.jpeg: bytes | None = None
        self.epoch = 0
        self.down = False
        self.stopping = stopping if stopping is not None else threading.Event()
        self.clients = 0
        self.snapshot_waiters = 0

    def watched(self) -> bool:
        """Someone wants frames (a stream client or a snapshot request): render them."""
        return self.clients > 0 or self.snapshot_waiters > 0 or self.jpeg is None

    def publish(self, cap_part: bytes | None, jpeg: bytes | None, cut: bool, down: bool) -> None:
        with self.cond:
            if cut:
                self.epoch += 1  # handlers of older epochs close their connection
            self.down = down
            if jpeg is not None:
                self.jpeg = jpeg
            if cap_part is not None:
                self.part = cap_part
                self.seq += 1
            self.cond.notify_all()


class CameraHandler(BaseHTTPRequestHandler):
    """``GET /stream``, ``GET /snapshot.jpg``."""

    server: CameraServer
    protocol_version = "HTTP/1.0"

    def log_message(self, format: str, *args: object) -> None:  # noqa: A002 - stdlib name
        """Quiet: one line per request would flood the console."""

    def do_GET(self) -> None:  # noqa: N802 - http.server API
        path = self.path.split("?", 1)[0]
        try:
            if path == "/stream":
                self._stream()
            elif path == "/snapshot.jpg":
                self._snapshot()
            elif path == "/":
                body = b"continuum-hil tip camera: /stream (MJPEG), /snapshot.jpg\n"
                self._reply(200, "text/plain", body)
            else:
                self.send_error(404, "only /stream and /snapshot.jpg")
        except (BrokenPipeError, ConnectionResetError, TimeoutError):
            pass

    def _reply(self, code: int, ctype: str, body: bytes) -> None:
        self.send_response(code)
        self.send_header("Content-Type", ctype)
        self.send_header("Content-Length", str(len(body)))
        self.send_header("Cache-Control", "no-cache, no-store")
        self.end_headers()
        self.wfile.write(body)

    def _snapshot(self) -> None:
        srv = self.server
        deadline = time.monotonic() + CLIENT_WAIT_S
        with srv.cond:
            srv.snapshot_waiters += 1
            seq = srv.seq if srv.clients == 0 else -1  # unwatched: wait for a fresh frame
            try:
                while ((srv.jpeg is None or srv.seq == seq) and time.monotonic() < deadline
                       and not srv.stopping.is_set()):
                    srv.cond.wait(0.1)
            finally:
                srv.snapshot_waiters -= 1
            jpeg = srv.jpeg
        if jpeg is None:
            self.send_error(503, "no frame yet")
            return
        self._reply(200, codec.JPEG_TYPE, jpeg)

    def _stream(self) -> None:
        srv = self.server
        with srv.cond:
            if srv.down:
                self.send_error(503, "camera stream is down (cut)")
                return
            epoch, seen = srv.epoch, srv.seq
        self.wfile.write(codec.encode_response_head(srv.emulator.config.boundary))
        self.wfile.flush()
        with srv.cond:
            srv.clients += 1
        try:
            while not srv.stopping.is_set():
                with srv.cond:
                    deadline = time.monotonic() + CLIENT_WAIT_S
                    while (srv.seq == seen and srv.epoch == epoch and not srv.stopping.is_set()
                           and time.monotonic() < deadline):
                        srv.cond.wait(0.1)
                    if srv.epoch != epoch or srv.stopping.is_set():
                        return  # stream cut: close the connection
                    if srv.seq == seen:
                        continue
                    seen, part = srv.seq, srv.part
                if part is not None:
                    self.wfile.write(part)
                    self.wfile.flush()
        finally:
            with srv.cond:
                srv.clients -= 1
            self.close_connection = True


def set_cv_threads(n: int) -> None:
    """OpenCV worker threads of this process: n >= 1, or 0 for OpenCV's default (per core)."""
    cv2.setNumThreads(n if n > 0 else -1)  # -1: OpenCV's default


def circular_pose(t_s: float, length_mm: float, bend_deg: float,
                  period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Tip pose of a constant-curvature bend whose plane turns once per period (mm, R)."""
    kappa = math.radians(bend_deg) / length_mm
    phi = 2 * math.pi * t_s / period_s
    return km.cc_tip_position(kappa, phi, length_mm), km.cc_tip_rotation(kappa, phi, length_mm)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil serve camera", description=__doc__.splitlines()[0])
    p.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    p.add_argument("--port", type=port, default=8080, help="TCP port, 0 = any free (default 8080)")
    p.add_argument("--scene", choices=("lego", "liver"), default="lego")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate (Hz, default 30)")
    p.add_argument("--quality", type=int, default=85, help="JPEG quality 1..100")
    p.add_argument("--noise", type=float, default=2.0, help="sensor noise std (8-bit DN)")
    p.add_argument("--seed", type=int, default=0, help="noise / drop seed")
    p.add_argument("--bend-deg", type=float, default=15.0, help="animation bend angle (deg)")
    p.add_argument("--period", type=float, default=10.0, help="animation period (s)")
    p.add_argument("--drop", type=float, default=0.0, help="frame drop probability")
    p.add_argument("--cut-every", type=float, default=0.0, help="cut the stream every S s")
    p.add_argument("--cut-duration", type=float, default=0.5, help="outage after a cut (s)")
    p.add_argument("--stuck", type=float, nargs=2, metavar=("START", "END"),
                   default=(-1.0, -1.0), help="freeze the image from START to END s")
    p.add_argument("--latency", type=float, default=0.0, help="capture-to-wire delay (s)")
    p.add_argument("--duration", type=float, default=0.0, help="stop after S s (0 = never)")
    p.add_argument("--cv-threads", type=int, default=DEFAULT_CV_THREADS,
                   help=f"OpenCV worker threads for render + JPEG (default {DEFAULT_CV_THREADS}; "
                        "0 = OpenCV's default, one per core)")
    p.add_argument("--occlusion", type=float, nargs=3, metavar=("START", "END", "COVERAGE"),
                   action="append", default=[], help="a hand covering COVERAGE (0..1) of the view")
    p.add_argument("--moving", action="store_true", help="the --occlusion hands move")
    p.add_argument("--darkness", type=float, nargs=2, metavar=("START", "END"), action="append",
                   default=[], help="tip light off from START to END s")
    p.add_argument("--lighting", type=float, nargs=3, metavar=("START", "END", "GAIN"),
                   action="append", default=[], help="tip light gain from START to END s")
    p.add_argument("--led", type=float, nargs=2, metavar=("START", "END"), action="append",
                   default=[], help="a moving bright LED in view from START to END s")
    return p


def disturbances_from_args(args: argparse.Namespace) -> dict[str, list[dict[str, float]]]:
    """The disturbance flags as a scenario-style table (kind -> entries)."""
    return {
        "occlusion": [{"start_s": a, "end_s": b, "coverage": c, "moving": args.moving}
                      for a, b, c in args.occlusion],
        "darkness": [{"start_s": a, "end_s": b} for a, b in args.darkness],
        "lighting": [{"start_s": a, "end_s": b, "gain": g} for a, b, g in args.lighting],
        "led": [{"start_s": a, "end_s": b} for a, b in args.led],
    }


def main(argv: list[str]) -> int:
    """Run the camera server in the foreground until Ctrl-C / SIGTERM."""
    args = _parser().parse_args(argv)
    if not args.fps > 0:
        print("hil serve camera: --fps must be > 0", file=sys.stderr)
        return 2
    if args.cv_threads < 0:
        print(f"hil serve camera: --cv-threads must be >= 0, got {args.cv_threads}",
              file=sys.stderr)
        return 2
    set_cv_threads(args.cv_threads)
    try:
        faults = CameraFaults(args.drop, (), args.cut_every, args.cut_duration,
                              args.stuck[0], args.stuck[1], args.latency)
        config = CameraConfig(scene=args.scene, rate_hz=args.fps, jpeg_quality=args.quality,
                              noise_std_dn=args.noise, faults=faults,
                              disturbances=parse_disturbances(disturbances_from_args(args)))
    except ValueError as exc:
        print(f"hil serve camera: {exc}", file=sys.stderr)
        return 2
    emulator = CameraEmulator(config)
    stop = stop_on_signals()
    try:
        server = CameraServer((args.host, args.port), emulator, stopping=stop)
    except OSError as exc:
        print(f"hil serve camera: cannot listen on {args.host}:{args.port} ({exc})",
              file=sys.stderr)
        return 2
    http_thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1},
                                   name="http", daemon=True)
    http_thread.start()
    host, port = server.server_address[:2]
    announce(f"http://{host}:{port}/stream")
    announce(f'link = "http://{host}:{port}/stream"  # [devices.NAME] of type tip_camera')
    try:
        _capture_loop(server, emulator, args)
    finally:
        stop.set()
        with server.cond:
            server.cond.notify_all()
        server.shutdown()
        server.server_close()
        http_thread.join(timeout=2.0)
    return 0


def _capture_loop(server: CameraServer, emulator: CameraEmulator,
                  args: argparse.Namespace) -> None:
    """Capture at --fps on a drift-free schedule; publish each part to the clients.

    Frame k is exposed at ``k / fps`` s: its X-Frame-Counter is k and its X-Timestamp the Unix
    time of that instant, however late its rendering ran. A machine that renders slower than
    the frame period skips the slots that passed meanwhile (counter gaps, as a real camera read
    too slowly shows), so counters and timestamps always agree with the nominal rate.
    """
    rng = np.random.default_rng(args.seed)
    state = emulator.initial_state()
    period = 1.0 / args.fps
    t0 = time.monotonic()
    unix_t0 = time.time() - (time.monotonic() - t0)
    k = 0
    while not server.stopping.is_set():
        t_s = k * period
        if args.duration > 0 and t_s > args.duration:
            break
        delay = t0 + t_s - time.monotonic()
        if delay > 0 and server.stopping.wait(delay):
            break
        state.counter = k  # the sensor's frame index (skipped slots are gaps)
        pos, rot = circular_pose(t_s, emulator.config.robot_length_mm, args.bend_deg, args.period)
        cap = emulator.capture(state, t_s, pos, rot, rng, stamp_s=unix_t0 + t_s,
                               render=server.watched())
        if emulator.config.faults.latency_s > 0:
            server.stopping.wait(min(emulator.config.faults.latency_s, period))
        server.publish(cap.part, state.last_jpeg, cap.cut, cap.down)
        # the next slot: the newest one already exposed (or the next one to come)
        k = max(k + 1, int((time.monotonic() - t0) / period))
    with contextlib.suppress(Exception):
        server.publish(None, None, True, True)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
