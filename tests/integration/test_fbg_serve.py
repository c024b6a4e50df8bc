"""`python -m devices.fbg.serve` as a real process on real UDP sockets (loopback only)."""

from __future__ import annotations

import contextlib
import itertools
import math
import re
import socket
import struct
import subprocess
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from devices.fbg import codec
from devices.fbg.driver import FbgDriver
from devices.fbg.serve import demo_profile
from devices.physics.fiber import make_fiber
from hil.process import served

#: Deadline for the server to print its address, and for a condition the test waits for (s).
WAIT_S = 30.0
READY = re.compile(r"maintenance <- udp://([\d.]+):(\d+)")
STOPPED = re.compile(r"(\d+) dropped, (\d+) duplicated, (\d+) reordered")


def free_udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 * 1024 * 1024)
    s.bind(("127.0.0.1", 0))
    return s


@contextlib.contextmanager
def serve(port: int, *args: str, timeout_s: float = WAIT_S
          ) -> Iterator[tuple[subprocess.Popen[str], tuple[str, int]]]:
    """Start the server sending to 127.0.0.1:port; yield it and its maintenance address."""
    with served("devices.fbg.serve", "--dest", f"127.0.0.1:{port}", "--maintenance-port", "0",
                *args, what="fbg serve", deadline_s=timeout_s,
                stderr=subprocess.PIPE) as (proc, line):
        match = READY.search(line)
        assert match, f"server did not print its address in {timeout_s} s: {line!r}"
        assert f"udp://127.0.0.1:{port}" in line
        yield proc, (match.group(1), int(match.group(2)))


def recv_for(sock: socket.socket, seconds: float) -> list[bytes]:
    out, end = [], time.monotonic() + seconds
    while (left := end - time.monotonic()) > 0:
        sock.settimeout(left)
        try:
            out.append(sock.recv(65535))
        except TimeoutError:
            break
    return out


def recv_until(sock: socket.socket, done: Callable[[bytes], bool],
               timeout_s: float = WAIT_S) -> list[bytes]:
    """Datagrams until ``done(datagram)`` holds for one (called once per datagram); fails after
    ``timeout_s``: a slow machine may take long, but never forever."""
    out: list[bytes] = []
    end = time.monotonic() + timeout_s
    while True:
        left = end - time.monotonic()
        assert left > 0, f"condition not met within {timeout_s} s ({len(out)} datagrams)"
        sock.settimeout(left)
        with contextlib.suppress(TimeoutError):
            out.append(sock.recv(65535))
            if done(out[-1]):
                return out


@pytest.mark.parametrize("fiber,channels", [("helical_16", 1), ("multicore_3x21", 4)])
def test_raw_datagrams_match_the_documented_layout_and_the_physics(fiber: str, channels: int
                                                                   ) -> None:
    rx = free_udp_socket()
    try:
        with serve(rx.getsockname()[1], "--fiber", fiber, "--noise-pm", "0", "--rate", "2000"):
            count = itertools.count(1)
            raw = recv_until(rx, lambda _: next(count) >= 5)
    finally:
        rx.close()
    assert len(raw) >= 5
    phys = make_fiber(fiber)
    res_nm = codec.code_resolution_nm(codec.LAMBDA_MAX_NM)
    counts = []
    for data in raw:
        # decoded by hand from protocols.md §2c, not with our codec
        (size, hdr4, fmt, count, ts_h, ts_l, _tc, interval, _s, _minc, _maxc, _mwf,
         _s2) = struct.unpack(">HBBIIIIHHHHII", data[:36])
        assert size == len(data) - 2 and hdr4 == 9 and len(data) <= 1464
        gratings, ch = (fmt >> 4) or 16, fmt & 0x0F
        assert (ch, gratings) == (channels, 16) and interval == 500
        scans = (len(data) - 36) // (2 * ch * gratings)
        assert scans == (1464 - 36) // (2 * ch * gratings)  # 44 or 11: as many as fit
        codes = np.array(struct.unpack(f">{scans * ch * gratings}H", data[36:]))
        codes = codes.reshape(scans, ch, gratings)
        lam = np.where(codes == 0, np.nan, 299792458.0 / (codes / 128 * 12.5 + 191125.0))
        for f in range(scans):
            t = ts_h + ts_l / 2**32 + f * interval * 1e-6
            expect = phys.wavelengths_nm(demo_profile(fiber, t))
            assert np.array_equal(np.isnan(lam[f]), np.isnan(expect))
            ok = np.isfinite(expect)
            assert np.abs(lam[f][ok] - expect[ok]).max() <= res_nm  # within one code step
        counts.append(count)
    assert counts == list(range(counts[0], counts[0] + len(counts)))
    assert abs(ts_h - time.time()) < 5  # UTC seconds


def test_dropped_duplicated_reordered_datagrams_are_counted() -> None:
    rx = free_udp_socket()
    drv = FbgDriver()
    try:
        with serve(rx.getsockname()[1], "--rate", "5000", "--duration", "1.5", "--drop", "0.1",
                   "--duplicate", "0.1", "--reorder", "0.1", "--seed", "4") as (proc, _):
            end = time.monotonic() + WAIT_S + 1.5
            while time.monotonic() < end and proc.poll() is None:
                for data in recv_for(rx, 0.2):
                    drv.feed(data)
            for data in recv_for(rx, 0.3):  # drain what is left
                drv.feed(data)
            assert proc.wait(WAIT_S) == 0
            assert proc.stderr is not None
            m = STOPPED.search(proc.stderr.read())
    finally:
        rx.close()
    assert m, "the server did not report its fault counts"
    dropped, duplicated, reordered = (int(g) for g in m.groups())
    s = drv.stats
    assert s.datagrams > 100 and dropped > 3 and duplicated > 3 and reordered > 3
    assert s.duplicated_frames == duplicated
    # a drop or a held-back datagram at the very end is invisible to any client
    assert dropped - 2 <= s.lost_frames <= dropped
    assert reordered - 1 <= s.out_of_order_frames <= reordered
    assert s.bad_packets == 0


def test_standby_and_back_via_the_maintenance_port() -> None:
    rx = free_udp_socket()
    drv = FbgDriver()
    try:
        with serve(rx.getsockname()[1], "--rate", "2000") as (_, maint):
            recv_until(rx, lambda d: drv.feed(d) is not None)  # peaks flow
            rx.sendto(FbgDriver.standby(), maint)  # from the data socket: replies come here

            def state_is(state: int) -> Callable[[bytes], bool]:
                def done(d: bytes) -> bool:
                    drv.feed(d)
                    return drv.stats.device_state == state
                return done

            recv_until(rx, state_is(codec.STATE_STANDBY))  # after datagrams already in flight
            before = drv.stats.datagrams
            quiet = recv_for(rx, 0.4)
            assert quiet == []  # standby: no data
            rx.sendto(FbgDriver.configure(scan_rate_hz=5000), maint)
            back = recv_until(rx, lambda d: state_is(codec.STATE_OPERATIONAL)(d) and
                              drv.stats.datagrams > before + 3)
    finally:
        rx.close()
    assert drv.stats.device_state == codec.STATE_OPERATIONAL
    assert drv.stats.datagrams > before + 3
    assert drv.stats.lost_frames == 0  # the frame counter pauses in standby
    peaks = [codec.decode_peak_datagram(d) for d in back if not codec.looks_like_maintenance(d)]
    assert peaks[-1].interval_us == 200  # the new scan rate took effect


def test_driver_node_in_real_time_over_udp() -> None:
    """The same driver node as in simulated time, bound to a real UDP link (WallClock)."""
    from devices.fbg.device import FbgInterrogator, FbgParams
    from devices.fbg.messages import FbgPeaks
    from hil.clock import WallClock
    from hil.device import AssemblyContext
    from hil.graph import GraphBuilder
    from hil.node import Context, Node
    from hil.runtime import Runtime

    enough = 1000  # scans: 0.5 s at 2 kHz here; the run stops once they are in

    class Sink(Node):
        def __init__(self, clock: WallClock) -> None:
            super().__init__("sink")
            self.clock = clock
            self.declare_input("peaks", FbgPeaks, on_message=self._on)

        def initial_state(self, rng: np.random.Generator) -> list[FbgPeaks]:
            return []

        def _on(self, ctx: Context, msg: object) -> None:
            ctx.state.append(msg)
            if len(ctx.state) >= enough:
                self.clock.stop()

    probe = free_udp_socket()
    port = probe.getsockname()[1]
    probe.close()
    with serve(port, "--rate", "1000", "--standby") as (_, maint):
        b = GraphBuilder()
        clock = WallClock()
        b.add(Sink(clock))
        ctx = AssemblyContext(builder=b, plant_state="plant.state", plant_actuators=(), seed=0,
                              disturbances={}, scenario_dir=".")
        link = f"udp://127.0.0.1:{port}?remote={maint[0]}:{maint[1]}"
        out = FbgInterrogator.add("fbg", FbgParams(link=link, rate_hz=2000.0), ctx)
        b.connect(out["peaks"], "sink.peaks")
        rt = Runtime(b.build(), clock, seed=0)
        rt.run(WAIT_S)  # until `enough` scans, however long a slow machine takes
    peaks: list[FbgPeaks] = rt.contexts["sink"].state
    stats = rt.contexts["fbg"].state.driver.stats
    # the server started in standby: the driver's start-up configuration switched it on at 2 kHz
    assert stats.device_state == codec.STATE_OPERATIONAL
    assert len(peaks) >= enough and stats.lost_frames == 0
    # the interrogator's own timestamps: one scan every 0.5 ms, none missing
    dt = np.diff([p.t_sample_s for p in peaks])
    np.testing.assert_allclose(dt, 0.5e-3, atol=1e-6)
    # UTC mapped to graph time: sampled after the start, before it arrived (wide margin)
    age = np.array([p.t_arrival_s - p.t_sample_s for p in peaks])
    assert peaks[0].t_sample_s > -0.05 and np.all(age > -0.05) and np.median(age) < 1.0
    assert math.isfinite(peaks[-1].t_arrival_s)
