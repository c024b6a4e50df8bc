"""Emulator and driver logic without transport: batching, maintenance, faults, frame stats."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.fbg import codec
from devices.fbg.driver import FbgDriver
from devices.fbg.emulator import FbgEmulator, FbgEmulatorConfig, FbgEmulatorState, FbgFaults


def run_scans(emu: FbgEmulator, state: FbgEmulatorState, n: int, rng: np.random.Generator,
              t0: float = 0.0) -> list[bytes]:
    out: list[bytes] = []
    clean = emu.clean_wavelengths_nm(None)
    for k in range(n):
        out += emu.scan(state, t0 + k * state.scan_interval_us * 1e-6, clean, rng)
    return out


def test_batching_and_timestamps() -> None:
    emu = FbgEmulator(FbgEmulatorConfig(fiber="multicore_3x21", scan_interval_us=200))
    s = emu.initial_state()
    assert (s.channels, s.gratings, s.scans_per_datagram) == (4, 16, 11)
    out = run_scans(emu, s, 33, np.random.default_rng(0), t0=10.25)
    assert len(out) == 3 and all(len(d) == 1444 for d in out)
    d = [codec.decode_peak_datagram(x) for x in out]
    assert [x.frame_count for x in d] == [0, 1, 2]
    assert d[1].timestamp_s == pytest.approx(10.25 + 11 * 200e-6, abs=1e-9)
    assert d[0].interval_us == 200
    assert (d[0].codes[:, 3, 15] == 0).all()  # the 64th slot of 63 gratings: no peak
    assert (d[0].codes[:, :3, :] > 0).all()


def test_standby_operational_and_settings_via_maintenance() -> None:
    emu = FbgEmulator(FbgEmulatorConfig(scan_interval_us=1000))
    s = emu.initial_state()
    rng = np.random.default_rng(0)
    reply = emu.handle_maintenance(s, FbgDriver.standby())
    assert reply is not None
    msg = codec.decode_maintenance(reply)
    rec = msg.find(codec.CMD_RET_STATE)
    assert rec is not None and rec.u8() == codec.STATE_STANDBY
    assert run_scans(emu, s, 200, rng) == []  # standby: no data
    emu.handle_maintenance(s, FbgDriver.configure(scan_rate_hz=5000, tx_every_n_scans=2))
    assert s.transmitting and s.scan_interval_us == 200 and s.tx_every_n_scans == 2
    out = run_scans(emu, s, 88, rng)
    assert len(out) == 1
    d = codec.decode_peak_datagram(out[0])
    assert d.interval_us == 400 and d.frame_count == 0  # standby is not a gap
    emu.handle_maintenance(s, FbgDriver.configure(channels=4, gratings=16))
    assert (s.channels, s.gratings, s.scans_per_datagram) == (4, 16, 11)


def test_bad_maintenance_bytes_never_crash_the_emulator() -> None:
    emu = FbgEmulator(FbgEmulatorConfig())
    s = emu.initial_state()
    assert emu.handle_maintenance(s, b"\xaa\x55\xe0\x0e\x01") is None
    assert s.bad_maintenance == 1 and "maintenance message" in s.last_error
    assert s.transmitting


@given(st.binary(max_size=200))
@settings(max_examples=200)
def test_driver_survives_random_bytes(data: bytes) -> None:
    drv = FbgDriver()
    drv.feed(data)
    drv.feed(b"\xaa\x55\xe0\x0e" + data)
    assert drv.stats.bad_packets + drv.stats.datagrams + drv.stats.maintenance_replies == 2


def test_faults_are_counted_exactly_by_the_driver() -> None:
    faults = FbgFaults(drop_probability=0.1, duplicate_probability=0.1, reorder_probability=0.1)
    emu = FbgEmulator(FbgEmulatorConfig(scan_interval_us=200, faults=faults))
    s = emu.initial_state()
    out = run_scans(emu, s, 44 * 600, np.random.default_rng(3))
    drv = FbgDriver()
    counters = []
    for data in out:
        batch = drv.feed(data)
        if batch is not None:
            counters.append(batch.frame_count)
    assert s.dropped > 20 and s.duplicated > 20 and s.reordered > 20
    assert drv.stats.lost_frames == s.dropped
    assert drv.stats.duplicated_frames == s.duplicated
    held = 1 if s.held is not None else 0  # still held back when the run ends
    assert drv.stats.out_of_order_frames == s.reordered - held
    assert counters == sorted(counters)  # late datagrams are not emitted
    assert drv.stats.datagrams == s.frame_count - s.dropped - s.reordered


def test_stuck_channel() -> None:
    cfg = FbgEmulatorConfig(fiber="multicore_3x21", faults=FbgFaults(stuck_channel=1,
                                                                     stuck_after_s=0.02))
    emu = FbgEmulator(cfg)
    s = emu.initial_state()
    out = run_scans(emu, s, 44, np.random.default_rng(0))
    codes = np.concatenate([codec.decode_peak_datagram(d).codes for d in out])
    t = np.arange(44) * 1e-3
    stuck = codes[t >= 0.02, 1]
    assert (stuck == stuck[0]).all()  # frozen
    assert not (codes[t >= 0.02, 0] == codes[t >= 0.02, 0][0]).all()  # others keep noise


def test_frame_counter_wrap_and_restart() -> None:
    drv = FbgDriver()
    codes = np.ones((1, 1, 16), dtype=np.uint16)

    def dgram(c: int) -> bytes:
        return codec.encode_peak_datagram(codec.PeakDatagram(c, 0, 0, 0, 1000, codes))

    for c in (2**32 - 2, 2**32 - 1, 0, 1, 3):
        drv.feed(dgram(c))
    assert drv.stats.lost_frames == 1 and drv.stats.out_of_order_frames == 0
    drv.feed(dgram(2))  # late
    assert drv.stats.lost_frames == 0 and drv.stats.out_of_order_frames == 1
    drv.feed(dgram(1_000_000))  # jump far ahead: a resync, not a million lost frames
    assert drv.stats.resyncs == 1 and drv.stats.lost_frames == 0
