"""Tip camera as a real process: ``python -m devices.camera.serve`` on loopback HTTP.

* ``cv2.VideoCapture(url)`` (FFmpeg) opens the MJPEG stream and reads frames that change as
  the emulated tip moves;
* our driver, through `HttpStreamLink` under a `WallClock`, reads the per-frame counters and
  X-Timestamps;
* a stream cut is seen by the driver as a reconnect plus a counter gap.
"""

from __future__ import annotations

import signal
import subprocess
import time
import urllib.request
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import cv2
import numpy as np
import pytest

from devices.camera import codec
from devices.camera.device import TipCamera, TipCameraParams
from devices.camera.driver import CameraDriverStats
from devices.camera.messages import CameraFrame
from hil import registry
from hil.clock import WallClock
from hil.device import AssemblyContext
from hil.errors import LinkError
from hil.graph import GraphBuilder
from hil.links.base import parse_link_address
from hil.links.http import HttpStreamLink
from hil.node import Context, Node
from hil.process import spawn_module, stop_process
from hil.runtime import Runtime

URL_DEADLINE_S = 15.0


@contextmanager
def camera_server(*args: str) -> Iterator[str]:
    """Start the camera server; yield its stream URL; always terminate it."""
    proc, url = spawn_module("devices.camera.serve", "--port", "0", *args,
                             what="camera server", deadline_s=URL_DEADLINE_S,
                             stderr=subprocess.PIPE)
    try:
        assert url.startswith("http://127.0.0.1:") and url.endswith("/stream"), url
        yield url
    finally:
        rc = stop_process(proc)
        if rc == -signal.SIGKILL:
            pytest.fail("camera server did not stop on SIGTERM")
        assert rc == 0, proc.stderr.read() if proc.stderr else rc


#: Longest wall time a real-time driver run may take (s); runs end as soon as they saw enough.
RUN_MAX_S = 60.0
#: Generous bound on capture-to-driver latency (s): render + JPEG + HTTP + decode, on a slow,
#: busy machine (a few tens of ms here).
LATENCY_MAX_S = 2.0
Frames = list[tuple[int, float, float, tuple[int, ...]]]


class Recorder(Node):
    """(frame_counter, t_sample_s, arrival time, image shape) of every frame; stops the clock
    once ``until(frames, driver stats)`` holds (checked every 50 ms)."""

    def __init__(self, name: str, clock: WallClock,
                 until: Callable[[Frames, CameraDriverStats], bool],
                 stats: Callable[[], CameraDriverStats]) -> None:
        super().__init__(name)
        self.clock, self.until, self.stats = clock, until, stats
        self.declare_input("frames", CameraFrame, on_message=self._on)
        self.declare_periodic(0.05, self._check)

    def initial_state(self, rng: np.random.Generator) -> Frames:
        return []

    def _on(self, ctx: Context, msg: Any) -> None:
        ctx.state.append((msg.frame_counter, msg.t_sample_s, ctx.time_s, msg.image.shape))

    def _check(self, ctx: Context) -> None:
        if self.until(ctx.state, self.stats()):
            self.clock.stop()


def run_driver(url: str, until: Callable[[Frames, CameraDriverStats], bool]
               ) -> tuple[Frames, CameraDriverStats, HttpStreamLink]:
    """The scenario path: `TipCamera.add` with an http:// link adds only the driver.

    Runs in real time until ``until`` holds, at most `RUN_MAX_S` (then the test's own asserts
    say what was missing): as long as a slow machine needs, never a fixed duration.
    """
    clock = WallClock()
    holder: dict[str, Runtime] = {}
    b = GraphBuilder()
    b.add(Recorder("rec", clock, until, lambda: holder["rt"].contexts["camera"].state.stats))
    ctx = AssemblyContext(b, "plant.state", (), 0, {}, ".")
    out = TipCamera.add("camera", TipCameraParams(link=url + "?timeout=1.0&backoff=0.05"), ctx)
    b.connect(out["frames"], "rec.frames")
    graph = b.build()
    assert set(graph.nodes) == {"camera", "rec"}  # the far side is the server process
    rt = holder["rt"] = Runtime(graph, clock, 0)
    link = rt.links[("camera", "wire")]
    assert isinstance(link, HttpStreamLink)
    rt.run(RUN_MAX_S)
    return rt.contexts["rec"].state, rt.contexts["camera"].state.stats, link


def test_opencv_videocapture_reads_changing_frames() -> None:
    with camera_server("--period", "2.0", "--bend-deg", "20") as url:
        cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 30000,
                                                     cv2.CAP_PROP_READ_TIMEOUT_MSEC, 30000])
        try:
            assert cap.isOpened(), f"cv2.VideoCapture could not open {url}"
            frames = []
            for _ in range(12):
                ok, frame = cap.read()
                assert ok, "VideoCapture.read failed"
                frames.append(frame)
        finally:
            cap.release()
        assert frames[0].shape == (400, 400, 3)
        diffs = [np.abs(a.astype(int) - b).mean() for a, b in zip(frames, frames[1:],
                                                                   strict=False)]
        # the tip moves (12 frames span 0.4 s at 30 fps, longer on a slow machine: some frame
        # is far from the first, whatever the phase of the 2 s turn they end at)
        assert max(np.abs(frames[0].astype(int) - f).mean() for f in frames[1:]) > 5.0
        assert min(diffs) > 0.5  # every frame is a new one (noise + motion)
        snap = urllib.request.urlopen(url.replace("/stream", "/snapshot.jpg"),
                                      timeout=30).read()
        assert codec.decode_jpeg(snap).shape == (400, 400, 3)


def test_driver_reads_counters_and_timestamps_over_http() -> None:
    """What the camera says about itself: frame k exposed at k / 30 s, gaps counted as lost.

    No frame count per second of wall time: a slow machine renders fewer frames, which the
    server skips (counter gaps) and the driver counts as dropped.
    """
    fps = 30.0
    with camera_server("--fps", str(fps)) as url:
        frames, stats, link = run_driver(url, lambda f, _: len(f) >= 40)
    assert len(frames) >= 40, stats
    counters = np.array([f[0] for f in frames])
    assert np.all(np.diff(counters) > 0)  # strictly increasing
    # lost == counter gaps (the driver may have decoded a frame or two after the clock stopped)
    assert stats.dropped == stats.last_counter - stats.first_counter + 1 - stats.frames
    assert stats.frames >= len(frames) and (stats.out_of_order, stats.repeated) == (0, 0)
    assert stats.first_counter == counters[0] and stats.last_counter >= counters[-1]
    stamps = np.array([f[1] for f in frames])
    # X-Timestamp is the exposure time: counter / rate after the first frame, to the us
    np.testing.assert_allclose(stamps - stamps[0], (counters - counters[0]) / fps, atol=1e-5)
    latency = np.array([f[2] for f in frames]) - stamps  # both on the run clock (driver maps UTC)
    assert np.all(latency > -0.05) and 0 < np.median(latency) < LATENCY_MAX_S
    assert frames[0][3] == (400, 400, 3)
    assert (stats.connects, stats.reconnects, stats.errors) == (1, 0, 0)
    assert link.connects == 1 and link.parts >= len(frames)


def test_stream_cut_and_reconnect_seen_by_the_driver() -> None:
    fps, outage_s = 30.0, 0.3

    def two_outages_and_frames_after(frames: Frames, stats: CameraDriverStats) -> bool:
        return stats.reconnects >= 2 and len(frames) >= 3 and frames[-3][1] > 2.0

    with camera_server("--fps", str(fps), "--cut-every", "1.0",
                       "--cut-duration", str(outage_s)) as url:
        frames, stats, link = run_driver(url, two_outages_and_frames_after)
    assert stats.reconnects >= 2 and link.reconnects == stats.reconnects, stats
    assert stats.dropped >= 2 * 8  # the camera exposes ~9 frames per 0.3 s outage, sends none
    t = np.array([f[1] for f in frames])
    gaps = np.flatnonzero(np.diff(t) >= outage_s)
    assert len(gaps) >= 2  # the outages, in the exposure times
    assert gaps[1] < len(t) - 2  # frames keep coming after each reconnect
    assert link.errors >= 2 and link.last_error  # the cut connections and the 503s


def test_registry_names_the_camera_and_its_link() -> None:
    assert registry.load("devices", "tip_camera") is TipCamera
    assert registry.load("links", "http") is HttpStreamLink


def test_http_link_rejects_bad_addresses() -> None:
    with pytest.raises(LinkError, match="timeout"):
        HttpStreamLink(parse_link_address("http://127.0.0.1:9/stream?timeout=abc"),
                       lambda fn: None)
    link = HttpStreamLink(parse_link_address("http://127.0.0.1:9/x?timeout=0.2&res=400"),
                          lambda fn: None)
    try:
        assert link.target == "/x?res=400"
        with pytest.raises(LinkError, match="receive-only"):
            link.send(b"x")
        deadline = time.monotonic() + 3.0
        while link.errors == 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert link.errors > 0 and "Refused" in link.last_error  # nothing listens on port 9
    finally:
        link.close()
