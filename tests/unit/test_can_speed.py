"""The drive's fast paths: OD values mirrored in attributes, quiet drives skipping sub-steps.

Each test checks behaviour (what goes on the wire, what the OD says), never a duration.
"""

from __future__ import annotations

import math

import pytest

from devices.can_stepper import codec
from devices.can_stepper.bench import measure_ticks
from devices.can_stepper.codec import CanFrame, NmtCommand
from devices.can_stepper.drive import Drive, State
from devices.can_stepper.emulator import DriveBus

NODE = 1


def sdo_write(index: int, sub: int, value: int, size: int) -> CanFrame:
    raw = value.to_bytes(size, "little", signed=value < 0)
    return CanFrame(0x600 + NODE, codec.sdo_download_request(index, sub, raw))


def sdo_read(index: int, sub: int = 0) -> CanFrame:
    return CanFrame(0x600 + NODE, codec.sdo_upload_request(index, sub))


class Bench:
    """One drive on explicit 1 ms ticks; logs every frame out with its time."""

    def __init__(self, drive: Drive) -> None:
        self.d = drive
        self.k = 0
        self.quiet_ticks = 0
        self.log: list[tuple[float, CanFrame]] = [(0.0, f) for f in drive.boot(0.0)]

    @property
    def t(self) -> float:
        return self.k * 1e-3

    def send(self, *frames: CanFrame) -> list[CanFrame]:
        out = [r for f in frames for r in self.d.handle(f, self.t)]
        self.log += [(self.t, f) for f in out]
        return out

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.k += 1
            self.log += [(self.t, f) for f in self.d.advance(self.t)]
            self.quiet_ticks += self.d.quiet

    def enable(self) -> None:
        self.send(CanFrame(0, bytes((NmtCommand.START, 0))), sdo_write(0x6060, 0, 1, 1),
                  sdo_write(0x6083, 0, 10000, 4), sdo_write(0x6084, 0, 10000, 4))
        for cw in (0x06, 0x07, 0x0F):
            self.send(sdo_write(0x6040, 0, cw, 2))
        assert self.d.state is State.OPERATION_ENABLED

    def move_to(self, target: int) -> None:
        self.send(sdo_write(0x607A, 0, target, 4), sdo_write(0x6040, 0, 0x3F, 2),
                  sdo_write(0x6040, 0, 0x0F, 2))

    def read(self, index: int, sub: int = 0) -> int:
        (reply,) = [f for f in self.send(sdo_read(index, sub)) if f.can_id == 0x580 + NODE]
        return int.from_bytes(codec.expedited_payload(codec.decode_sdo(reply.data)), "little",
                              signed=True)


def enabled(drive: Drive | None = None) -> Bench:
    b = Bench(drive or Drive(NODE))
    b.enable()
    return b


def test_sdo_write_of_profile_velocity_changes_the_motion() -> None:
    fast, slow = enabled(), enabled()
    assert slow.send(sdo_write(0x6081, 0, 200, 4))  # acknowledged
    assert slow.read(0x6081) == 200 and fast.read(0x6081) == 500  # EDS default
    for b in (fast, slow):
        b.move_to(5000)
        b.ticks(500)
    # cruising at the profile velocity that was written over SDO (velocity actual, 0x606C)
    assert fast.read(0x606C) == pytest.approx(500, abs=2)
    assert slow.read(0x606C) == pytest.approx(200, abs=2)
    assert slow.d.position_steps < 0.5 * fast.d.position_steps
    # a write in the middle of a move takes effect at the next tick
    slow.send(sdo_write(0x6081, 0, 1000, 4))
    slow.ticks(300)
    assert slow.read(0x606C) == pytest.approx(1000, abs=2)
    assert slow.read(0x6064) == slow.d.position_steps  # the OD follows the rotor


def test_quiet_drive_skips_its_substeps() -> None:
    class CountingDrive(Drive):
        substeps = 0

        def _substep(self, dt: float) -> None:
            self.substeps += 1
            super()._substep(dt)

    b = enabled(CountingDrive(NODE))
    d = b.d
    assert isinstance(d, CountingDrive)
    b.move_to(300)
    b.ticks(1000)
    assert d.position_steps == 300 and d.statusword & (1 << 10)  # target reached
    assert d.quiet
    before, gen = d.substeps, d.motion_gen
    b.ticks(1000)
    assert d.substeps == before and d.motion_gen == gen  # nothing computed, nothing moved
    b.move_to(0)  # a new set-point wakes it up
    b.ticks(10)
    assert not d.quiet and d.substeps == before + 10 and d.actual_steps < 300


def test_skipping_changes_no_frame_and_no_state() -> None:
    """The same script with and without the quiet skip: identical frames at identical ticks,
    including the heartbeat, an event-driven TPDO on statusword change, a software-limit
    write while quiet and a following-error FAULT after a load change while quiet."""
    def script(skip: bool) -> tuple[list[tuple[float, CanFrame]], list[tuple[object, ...]], int]:
        d = Drive(NODE)
        d.skip_quiet = skip
        b = Bench(d)
        b.send(sdo_write(0x1017, 0, 100, 2))  # heartbeat every 100 ms
        b.send(sdo_write(0x1800, 1, 0x8000_0181, 4), sdo_write(0x1800, 2, 255, 1),
               sdo_write(0x1800, 3, 50, 2), sdo_write(0x1800, 1, 0x181, 4))  # TPDO1 on change
        b.enable()
        states = []
        for step, action in enumerate((
            lambda: b.move_to(400), lambda: None, lambda: b.move_to(-150),
            lambda: b.send(sdo_write(0x6068, 0, 200, 2)), lambda: b.move_to(-150),
            lambda: b.send(sdo_write(0x607D, 1, -100, 4), sdo_write(0x607D, 2, 100, 4)),
            lambda: b.send(sdo_write(0x6040, 0, 0x80, 2), sdo_write(0x607D, 2, -100, 4)),
            lambda: b.enable(),
            lambda: setattr(d, "load_fraction", 1.5), lambda: b.move_to(500),
        )):
            action()
            b.ticks(700 + 37 * step)
            states.append((d.state, d.actual_steps, d.velocity_steps_s, d.statusword,
                           dict(d.store)))
        return b.log, states, b.quiet_ticks

    log_skip, states_skip, quiet_ticks = script(True)
    log_full, states_full, no_quiet = script(False)
    assert quiet_ticks > 3000 and no_quiet == 0  # of 8665 ticks
    assert log_skip == log_full and states_skip == states_full
    ids = {f.can_id for _, f in log_skip}
    assert {0x701, 0x181, 0x81} <= ids  # heartbeat, event TPDO1, EMCY all happened
    assert any(f.can_id == 0x81 and f.data[:2] == b"\x11\x86" for _, f in log_skip)  # 0x8611
    hb = [t for t, f in log_skip if f.can_id == 0x701 and f.data != b"\x00"]
    gaps = [b - a for a, b in zip(hb, hb[1:], strict=False)]
    assert len(gaps) > 40 and all(abs(g - 0.1) < 1.1e-3 for g in gaps)  # on the 1 ms tick grid


def test_bus_next_due_is_the_next_heartbeat_when_quiet() -> None:
    bus = DriveBus(3)
    bus.boot(0.0)
    for f in [CanFrame(0x600 + n, codec.sdo_download_request(0x1017, 0, (100).to_bytes(2,
              "little"))) for n in (1, 2, 3)]:
        bus.handle(f, 0.0)
    for k in range(1, 50):
        bus.advance(k * 1e-3)
    assert bus.quiet
    assert bus.next_due_s() == pytest.approx(0.1)
    assert bus.advance(0.05) == []  # an idle tick sends nothing
    hb = [f for k in range(51, 101) for f in bus.advance(k * 1e-3)]
    assert [f.can_id for f in hb] == [0x701, 0x702, 0x703]  # at 0.1 s, in id order


def test_bench_tick_figures_are_finite() -> None:
    r = measure_ticks(3, sim_s=0.3)
    assert all(math.isfinite(v) and v > 0 for v in r.values()), r
