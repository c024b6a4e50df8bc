"""The dashboard's command-line parts: ``hil run --rrd/--serve`` and ``hil view``."""

from __future__ import annotations

import argparse
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import HilError

MEMORY_LIMIT = "1GiB"
_LIMIT = re.compile(r"^\d+(\.\d+)?\s*(B|KB|MB|GB|KiB|MiB|GiB|TiB|TB|%)$")


def add_run_options(run: argparse.ArgumentParser) -> None:
    """``--rrd``, ``--serve`` and their knobs on ``hil run``."""
    run.add_argument("--rrd", metavar="OUT.rrd", help="save a rerun recording of the main run")
    run.add_argument("--serve", action="store_true", help="serve the live rerun web viewer on "
                     "127.0.0.1 (prints the URL; Ctrl-C stops it after the run)")
    run.add_argument("--serve-port", type=int, default=0, metavar="PORT",
                     help="web viewer port for --serve (default: a free one)")
    run.add_argument("--video-hz", type=float, default=5.0, metavar="HZ",
                     help="camera frames drawn per second of run time (default 5)")
    run.add_argument("--scene-hz", type=float, default=10.0, metavar="HZ",
                     help="3-D scene updates (robot, target, estimates, sensors) per second of "
                     "run time (default 10; the time series keep 20)")
    run.add_argument("--memory-limit", default=MEMORY_LIMIT, metavar="SIZE",
                     help=f"viewer / server memory limit, e.g. 512MiB, 2GB, 25%% "
                     f"(default {MEMORY_LIMIT}); the oldest data goes first")


def add_view_parser(sub: Any) -> None:
    view = sub.add_parser("view", help="open or serve a saved rerun recording (.rrd)")
    view.add_argument("rrd", help="a recording written by hil run --rrd")
    view.add_argument("--native", action="store_true", help="open the native viewer instead "
                      "of serving the web viewer on 127.0.0.1")
    view.add_argument("--serve-port", type=int, default=0, metavar="PORT")
    view.add_argument("--memory-limit", default=MEMORY_LIMIT, metavar="SIZE")


def _check_limit(value: str) -> None:
    if not _LIMIT.match(value.strip()):
        raise HilError(f"--memory-limit {value}: expected a size such as 512MiB, 2GB or 25%")


def check_run_options(args: argparse.Namespace) -> None:
    """Refuse bad dashboard options before the run (exit 2, one line)."""
    from hil.run import check_writable

    if args.rrd:
        check_writable(args.rrd, "--rrd")
        if Path(args.rrd).suffix != ".rrd":
            raise HilError(f"--rrd {args.rrd}: expected a .rrd file name")
    if not args.video_hz > 0 or args.video_hz > 1000:
        raise HilError(f"--video-hz {args.video_hz}: expected a rate in (0, 1000] Hz")
    if not args.scene_hz > 0 or args.scene_hz > 1000:
        raise HilError(f"--scene-hz {args.scene_hz}: expected a rate in (0, 1000] Hz")
    if not 0 <= args.serve_port <= 65535:
        raise HilError(f"--serve-port {args.serve_port}: expected a port in 0..65535")
    _check_limit(args.memory_limit)


@dataclass
class Session:
    """What ``hil run`` holds while recording: the recorder and the served viewer (if any)."""

    recorder: Any
    viewer: Any = None

    def close(self) -> int:
        return int(self.recorder.close())

    def stop(self) -> None:
        if self.viewer is not None:
            self.viewer.stop()


def open_session(args: argparse.Namespace, realtime: bool, echo: Any) -> Session | None:
    """Start the viewer (``--serve``) and the recorder's sinks; None without --rrd/--serve."""
    if not (args.rrd or args.serve):
        return None
    import rerun as rr

    from hil.dashboard.recorder import Recorder
    from hil.dashboard.viewer import WebViewer, analytics_off

    analytics_off()
    sinks: list[Any] = []
    viewer = None
    if args.rrd:
        Path(args.rrd).parent.mkdir(parents=True, exist_ok=True)
        sinks.append(rr.FileSink(str(args.rrd)))
    if args.serve:
        viewer = WebViewer(web_port=args.serve_port, memory_limit=args.memory_limit)
        sinks.append(rr.GrpcSink(viewer.grpc_url))
        echo(f"dashboard: {viewer.url}")
    try:
        recorder = Recorder(sinks, realtime=realtime, video_hz=args.video_hz,
                            scene_hz=args.scene_hz)
    except BaseException:
        if viewer is not None:
            viewer.stop()
        raise
    return Session(recorder, viewer)


def finish_session(session: Session, args: argparse.Namespace, echo: Any) -> None:
    """Flush the recording, report drops, keep serving until Ctrl-C (``--serve``)."""
    dropped = session.close()
    kept = session.recorder.queue.handled
    unknown = sorted(session.recorder.unknown_types)
    echo(f"dashboard: {kept} messages drawn, {dropped} dropped (queue full)"
         + (f"; no drawing registered for {', '.join(unknown)}" if unknown else ""))
    if args.rrd:
        echo(f"recording -> {args.rrd} (hil view {args.rrd})")
    if session.viewer is not None:
        echo(f"dashboard: serving {session.viewer.url} — Ctrl-C to stop")
        while session.viewer.process.poll() is None:
            time.sleep(0.5)


def cmd_view(args: argparse.Namespace, echo: Any) -> int:
    from hil.dashboard.viewer import WebViewer, native_viewer

    path = Path(args.rrd)
    if path.suffix != ".rrd":
        raise HilError(f"hil view {args.rrd}: expected a .rrd recording")
    if not path.is_file():
        raise HilError(f"hil view {args.rrd}: no such file")
    try:
        with path.open("rb") as fh:
            head = fh.read(4)
    except OSError as exc:
        raise HilError(f"hil view {args.rrd}: cannot read ({exc.strerror})") from None
    if head != b"RRF2":
        raise HilError(f"hil view {args.rrd}: not a rerun recording (no RRF2 header)")
    _check_limit(args.memory_limit)
    if args.native:
        return native_viewer([str(path)], args.memory_limit)
    with WebViewer([str(path)], web_port=args.serve_port,
                   memory_limit=args.memory_limit) as viewer:
        echo(f"dashboard: serving {viewer.url} — Ctrl-C to stop")
        while viewer.process.poll() is None:
            time.sleep(0.5)
    return 0
