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
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import cv2
import numpy as np
import pytest

from devices.camera import codec
from devices.camera.device import TipCamera, TipCameraParams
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


class Recorder(Node):
    """(frame_counter, t_sample_s, wall time) of every frame."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.declare_input("frames", CameraFrame, on_message=self._on)

    def initial_state(self, rng: np.random.Generator) -> list[tuple[int, float, float]]:
        return []

    def _on(self, ctx: Context, msg: Any) -> None:
        ctx.state.append((msg.frame_counter, msg.t_sample_s, ctx.time_s, msg.image.shape))


def run_driver(url: str, seconds: float) -> tuple[list[Any], Any, HttpStreamLink]:
    """The scenario path: `TipCamera.add` with an http:// link adds only the driver."""
    b = GraphBuilder()
    b.add(Recorder("rec"))
    ctx = AssemblyContext(b, "plant.state", (), 0, {}, ".")
    out = TipCamera.add("camera", TipCameraParams(link=url + "?timeout=1.0&backoff=0.05"), ctx)
    b.connect(out["frames"], "rec.frames")
    graph = b.build()
    assert set(graph.nodes) == {"camera", "rec"}  # the far side is the server process
    rt = Runtime(graph, WallClock(), 0)
    link = rt.links[("camera", "wire")]
    assert isinstance(link, HttpStreamLink)
    rt.run(seconds)
    return rt.contexts["rec"].state, rt.contexts["camera"].state.stats, link


def test_opencv_videocapture_reads_changing_frames() -> None:
    with camera_server("--period", "2.0", "--bend-deg", "20") as url:
        cap = cv2.VideoCapture(url, cv2.CAP_FFMPEG, [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, 5000,
                                                     cv2.CAP_PROP_READ_TIMEOUT_MSEC, 5000])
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
        assert np.abs(frames[0].astype(int) - frames[-1]).mean() > 5.0  # the tip moves
        assert min(diffs) > 0.5  # every frame is a new one (noise + motion)
        snap = urllib.request.urlopen(url.replace("/stream", "/snapshot.jpg"), timeout=5).read()
        assert codec.decode_jpeg(snap).shape == (400, 400, 3)


def test_driver_reads_counters_and_timestamps_over_http() -> None:
    with camera_server("--fps", "30") as url:
        frames, stats, link = run_driver(url, 2.0)
    assert len(frames) >= 40, stats  # ~60 expected at 30 fps
    counters = [f[0] for f in frames]
    assert counters == sorted(counters) and len(set(counters)) == len(counters)
    assert stats.dropped == counters[-1] - counters[0] + 1 - len(counters)
    stamps = np.array([f[1] for f in frames])
    assert np.all(np.diff(stamps) > 0)
    period = np.median(np.diff(stamps) / np.diff(counters))
    assert period == pytest.approx(1 / 30, rel=0.1)  # X-Timestamp: capture times at 30 fps
    latency = np.array([f[2] for f in frames]) - stamps  # both on the run clock (driver maps UTC)
    assert 0 < np.median(latency) < 0.2
    assert frames[0][3] == (400, 400, 3)
    assert (stats.connects, stats.reconnects, stats.errors) == (1, 0, 0)
    assert link.connects == 1 and link.parts >= len(frames)


def test_stream_cut_and_reconnect_seen_by_the_driver() -> None:
    with camera_server("--fps", "30", "--cut-every", "1.0", "--cut-duration", "0.3") as url:
        frames, stats, link = run_driver(url, 3.2)
    assert stats.reconnects >= 2 and link.reconnects == stats.reconnects
    assert stats.dropped >= 10  # ~9 frames per 0.3 s outage
    t = np.array([f[1] for f in frames])
    assert np.sum(np.diff(t) > 0.25) >= 2  # the outages, in the sample times
    assert t[-1] - t[0] > 2.5  # frames keep coming after each reconnect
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
