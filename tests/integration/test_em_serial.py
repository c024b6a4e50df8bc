"""The emulated Aurora as its own process on a pty (and TCP), driven by real NDI clients.

Each test spawns ``python -m devices.em_tracker.serve``, reads the printed address with a
deadline and kills the process in ``finally``. Expected poses come from the standalone path
the server animates: sensor k at `standalone_path(frame / 40 Hz, sensor_index=k)`.
"""

from __future__ import annotations

import os
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import pytest

from devices.em_tracker import codec
from devices.em_tracker.device import NdiAurora, NdiAuroraParams
from devices.em_tracker.driver import AuroraClient
from devices.em_tracker.messages import EmSensorPose
from devices.physics.em_field import matrix_to_quaternion, standalone_path
from hil.clock import WallClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.node import Context, Node
from hil.process import served
from hil.runtime import Runtime

ndicapy = pytest.importorskip("ndicapy")
POS_TOL_MM = 4.0  # > 5 sigma of 0.7 mm RMS, plus < 0.4 mm of path motion within one frame
ANGLE_TOL_DEG = 2.0
#: Deadline for the emulator to print its address, and for a condition the test waits for (s).
WAIT_S = 30.0


@contextmanager
def emulator(*args: str, deadline_s: float = WAIT_S) -> Iterator[list[str]]:
    with served("devices.em_tracker.serve", *args, what="emulator", deadline_s=deadline_s,
                stderr=subprocess.PIPE) as (_, line):
        words = line.split()
        assert words and words[0].startswith("/dev/"), words
        yield words


def expected(frame: int, k: int) -> tuple[np.ndarray, np.ndarray]:
    p, r = standalone_path(frame / 40.0, sensor_index=k)
    return p, matrix_to_quaternion(r)


def angle_deg(q1: np.ndarray, q2: np.ndarray) -> float:
    return float(np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2)))))))


@pytest.mark.parametrize(("freeze_tag", "capture"), [("AURORA Rev 010", "BX:0801"),
                                                      ("AURORA Rev 007", "TX:0801")])
def test_sksurgerynditracker_reads_poses(freeze_tag: str, capture: str) -> None:
    from sksurgerynditracker.nditracker import NDITracker

    with emulator("--sensors", "2", "--freeze-tag", freeze_tag) as (pty, *_):
        tracker = NDITracker({"tracker type": "aurora", "serial port": pty,
                              "use quaternions": True})
        try:
            assert tracker._capture_string == capture  # the firmware switch of §1.4
            tracker.start_tracking()
            for _ in range(5):
                handles, _, frames, tracking, quality = tracker.get_frame()
                assert handles == [0x0A, 0x0B]
                for k in range(2):
                    frame = int(frames[k])
                    p_true, q_true = expected(frame, k)
                    q, p = np.asarray(tracking[k][0][:4]), np.asarray(tracking[k][0][4:7])
                    assert np.linalg.norm(p - p_true) < POS_TOL_MM
                    assert angle_deg(q, q_true) < ANGLE_TOL_DEG
                    assert 0.0 < quality[k] < 1.0
                time.sleep(0.03)
            tracker.stop_tracking()
        finally:
            tracker.close()


def test_bare_ndicapy_tx_decodes_the_same_poses_as_bx() -> None:
    with emulator() as (pty, *_):
        dev = ndicapy.ndiOpen(pty)
        assert dev
        try:
            ndicapy.ndiCommand(dev, "INIT:")
            ndicapy.ndiCommand(dev, "COMM:50000")  # ndicapi switches the host to 115200 itself
            assert ndicapy.ndiGetError(dev) == ndicapy.NDI_OKAY
            ndicapy.ndiCommand(dev, "PHSR:02")
            handle = ndicapy.ndiGetPHSRHandle(dev, 0)
            ndicapy.ndiCommand(dev, f"PINIT:{handle:02X}")
            ndicapy.ndiCommand(dev, f"PENA:{handle:02X}D")
            ndicapy.ndiCommand(dev, "TSTART:")
            assert ndicapy.ndiGetError(dev) == ndicapy.NDI_OKAY
            matched, deadline = 0, time.monotonic() + WAIT_S
            # BX then TX: both in one 25 ms Aurora frame now and then (less often on a slow
            # machine), then the two replies must agree; poll until 3 such pairs, bounded
            while matched < 3 and time.monotonic() < deadline:
                ndicapy.ndiCommand(dev, "BX:0801")
                bx = ndicapy.ndiGetBXTransform(dev, bytes([handle]))
                bx_frame = ndicapy.ndiGetBXFrame(dev, bytes([handle]))
                ndicapy.ndiCommand(dev, "TX:0801")
                assert ndicapy.ndiGetError(dev) == ndicapy.NDI_OKAY
                tx = ndicapy.ndiGetTXTransform(dev, bytes([handle]))
                tx_frame = ndicapy.ndiGetTXFrame(dev, bytes([handle]))
                assert ndicapy.ndiGetTXPortStatus(dev, bytes([handle])) == 0x31
                p_true, q_true = expected(tx_frame, 0)
                assert np.linalg.norm(np.asarray(tx[4:7]) - p_true) < POS_TOL_MM
                assert angle_deg(np.asarray(tx[:4]), q_true) < ANGLE_TOL_DEG
                if bx_frame == tx_frame:  # same Aurora frame: same measurement
                    assert np.allclose(bx[4:7], tx[4:7], atol=0.006)
                    assert np.allclose(bx[:4], tx[:4], atol=6e-5)
                    matched += 1
            assert matched > 0
            ndicapy.ndiCommand(dev, "TSTOP:")
        finally:
            ndicapy.ndiClose(dev)


def test_corrupted_crc_answered_error04_and_driver_retries() -> None:
    with emulator("--command-corrupt-probability", "0.2", "--corrupt-every", "7",
                  "--seed", "4") as (pty, *_):
        with AuroraClient(pty) as client:
            client.connect()
            polls = [client.poll() for _ in range(30)]
        s = client.stats
        assert s.device_crc_errors > 0  # ERROR04: the emulator saw our corrupted command
        assert s.reply_crc_errors > 0  # its corrupted reply CRC, caught by the driver
        assert s.retries >= s.device_crc_errors + s.reply_crc_errors - 1
        assert s.failed_commands == 0
        assert all(p.poses[0] is not None and not p.poses[0].missing for p in polls)
        assert any(p.attempts > 1 for p in polls)


def test_out_of_volume_and_unplug_visible_to_the_driver() -> None:
    start_s, end_s = 1.5, 2.5  # emulator time (s since it started): after a slow connect
    fault = ("missing", 0x71, "unoccupied")  # OOV without 0x0800 -> MISSING + 0x40
    with emulator("--sensors", "2", "--out-of-volume", f"0:{start_s}:{end_s}",
                  "--unplug", f"1:{start_s}:{end_s}") as (pty, *_):
        with AuroraClient(pty, reply_option=0x0001) as client:
            client.connect()
            seen: list[tuple[str, int, str]] = []
            deadline = time.monotonic() + WAIT_S
            while not (fault in seen and seen[-1] == ("valid", 0x31, "valid")):
                assert time.monotonic() < deadline, seen[-3:]
                r = client.poll()
                h0, h1 = r.reply.handles[0], r.reply.handles[-1]
                seen.append((h0.status, h0.port_status, h1.status if len(r.reply.handles) > 1
                             else "absent"))
                time.sleep(0.025)
        assert seen[0] == ("valid", 0x31, "valid")  # connected before the faults
        assert fault in seen
        assert seen[-1] == ("valid", 0x31, "valid")  # back in volume and re-initialised
        assert client.stats.reinitialisations == 1
        assert r.poses[1] is not None and not r.poses[1].missing


def test_reply_latency_and_uart_pacing() -> None:
    with emulator("--latency-ms", "10", "--pace") as (pty, *_), AuroraClient(pty) as client:
        client.connect()
        rtts = sorted(client.poll().round_trip_s for _ in range(8))
    wire_s = (12 + 53) * 10 / 115200  # BX:0801 command + 1-sensor reply at 115200 baud
    assert rtts[0] >= 0.010 + wire_s  # the emulator never answers early
    assert rtts[len(rtts) // 2] < 0.010 + wire_s + 0.5  # wide: a busy machine adds scheduling


def test_tcp_transport_and_link_symlink(tmp_path: os.PathLike[str]) -> None:
    link = os.path.join(str(tmp_path), "aurora")
    with emulator("--tcp", "0", "--link", link) as (pty, tcp):
        assert os.path.realpath(link) == pty
        host, port = tcp.removeprefix("socket://").split(":")
        dev = ndicapy.ndiOpenNetwork(host, int(port))
        assert dev
        try:
            ndicapy.ndiCommand(dev, "INIT:")
            assert ndicapy.ndiGetError(dev) == ndicapy.NDI_OKAY
        finally:
            ndicapy.ndiCloseNetwork(dev)
        with AuroraClient(tcp) as client:
            client.connect()
            r = client.poll()
        assert r.reply.handles[0].status == "valid"
        with AuroraClient(f"serial://{link}") as client:
            client.connect()
            assert client.poll().reply.handles[0].port_status == 0x31
    assert codec.COMM_BAUD["5"] == 115200


class Sink(Node):
    """Records the poses; stops the clock after ``enough`` of them."""

    def __init__(self, clock: WallClock, enough: int) -> None:
        super().__init__("sink")
        self.clock, self.enough = clock, enough
        self.declare_input("pose", EmSensorPose, on_message=self._on)

    def initial_state(self, rng: np.random.Generator) -> list[EmSensorPose]:
        return []

    def _on(self, ctx: Context, msg: EmSensorPose) -> None:
        ctx.state.append(msg)
        if len(ctx.state) >= self.enough:
            self.clock.stop()


def test_driver_node_over_serial_link_in_real_time() -> None:
    with emulator("--corrupt-every", "11") as (pty, *_):
        b = GraphBuilder()
        params = NdiAuroraParams(link=f"serial://{pty}", base_in_field_mm=(0.0, 0.0, 0.0))
        outs = NdiAurora.add("em", params, AssemblyContext(b, "plant.state", (), 0, {}, "."))
        assert set(outs) == {"sensor0"}
        clock = WallClock()
        b.add(Sink(clock, enough=30))
        b.connect(outs["sensor0"], "sink.pose")
        rt = Runtime(b.build(), clock, 0)
        rt.run(WAIT_S)  # ends after 30 poses (~0.9 s here), however long a slow machine needs
        got = rt.contexts["sink"].state
        stats = rt.contexts["em"].state.session.stats
    assert len(got) >= 30, stats
    assert stats.reply_crc_errors > 0 and stats.failed_commands == 0  # every 11th reply
    # the tracker's own frame numbers: never backwards (two polls may fall in one 25 ms frame)
    frames = [m.frame_number for m in got]
    assert all(b >= a for a, b in zip(frames, frames[1:], strict=False)) and frames[-1] > frames[0]
    for m in got:
        p_true, _ = standalone_path(m.frame_number / 40.0)
        assert not m.missing and np.linalg.norm(m.position_mm - p_true) < POS_TOL_MM
