"""The CiA 402 drive emulator: SDO server, NMT, state machine, profile position, faults."""

from __future__ import annotations

import struct

import pytest

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, NmtCommand, NmtState, SdoAbort
from devices.can_stepper.drive import Drive, State

NODE = 2


class Harness:
    """Frames to one drive with explicit time; collects what it sends."""

    def __init__(self, drive: Drive) -> None:
        self.d = drive
        self.t = 0.0
        self.sent: list[CanFrame] = list(drive.boot(0.0))

    def frame(self, can_id: int, data: bytes = b"") -> list[CanFrame]:
        out = self.d.handle(CanFrame(can_id, data), self.t)
        self.sent += out
        return out

    def run(self, seconds: float, sync_period: float | None = None) -> list[CanFrame]:
        out: list[CanFrame] = []
        end = self.t + seconds
        step = sync_period or 1e-3
        while self.t < end - 1e-12:
            self.t = round(self.t + step, 9)
            out += self.d.advance(self.t)
            if sync_period is not None:
                out += self.d.handle(codec.sync_frame(), self.t)
        self.sent += out
        return out

    def sdo(self, data: bytes) -> codec.SdoFrame:
        (reply,) = [f for f in self.frame(0x600 + NODE, data) if f.can_id == 0x580 + NODE]
        return codec.decode_sdo(reply.data)

    def read(self, index: int, sub: int = 0) -> int | str:
        r = self.sdo(codec.sdo_upload_request(index, sub))
        if r.command == 0x80:
            return f"abort {codec.abort_code(r):08X}"
        return int.from_bytes(codec.expedited_payload(r), "little", signed=False)

    def write(self, index: int, sub: int, value: int, size: int) -> int:
        """0 on success, else the abort code."""
        raw = value.to_bytes(size, "little", signed=value < 0)
        r = self.sdo(codec.sdo_download_request(index, sub, raw))
        return 0 if r.command == 0x60 else codec.abort_code(r)

    def cw(self, value: int) -> None:
        assert self.write(0x6040, 0, value, 2) == 0

    def nmt(self, command: NmtCommand, node: int = 0) -> list[CanFrame]:
        return self.frame(0x000, bytes((command, node)))

    def enable(self) -> None:
        for cw in (0x06, 0x07, 0x0F):
            self.cw(cw)
        assert self.d.state is State.OPERATION_ENABLED


@pytest.fixture
def h() -> Harness:
    return Harness(Drive(NODE))


def test_boot_up_and_defaults(h: Harness) -> None:
    assert h.sent == [CanFrame(0x702, b"\x00")]
    assert h.d.nmt is NmtState.PRE_OPERATIONAL
    assert h.read(0x1000) == 0x00060192
    assert h.read(0x6041) == 0x0650  # SWITCH ON DISABLED (+voltage, remote, target reached)
    assert h.read(0x1800, 1) == 0x182 and h.read(0x1400, 1) == 0x202
    assert h.read(0x6081) == 500 and h.read(0x6065) == 256 and h.read(0x6067) == 10
    assert h.read(0x6502) == 0x1


def test_sdo_abort_codes(h: Harness) -> None:
    assert h.read(0x2000) == "abort 06020000"  # object does not exist
    assert h.read(0x1018, 9) == "abort 06090011"  # subindex does not exist
    assert h.read(0x6041, 1) == "abort 06090011"
    assert h.write(0x6041, 0, 5, 2) == SdoAbort.READ_ONLY  # 0x06010002
    assert h.write(0x1000, 0, 5, 4) == SdoAbort.READ_ONLY
    assert h.write(0x6040, 0, 5, 4) == SdoAbort.LENGTH_MISMATCH  # u16 written with 4 bytes
    assert h.write(0x6060, 0, 7, 1) == SdoAbort.VALUE_RANGE  # mode not supported
    assert h.write(0x605A, 0, 9, 2) == SdoAbort.VALUE_TOO_HIGH
    assert h.write(0x1800, 2, 250, 1) == SdoAbort.VALUE_RANGE  # reserved transmission type
    # unknown command specifier (block transfer)
    r = h.sdo(struct.pack("<BHB4s", 0xC0, 0x6041, 0, bytes(4)))
    assert r.command == 0x80 and codec.abort_code(r) == SdoAbort.COMMAND_SPECIFIER
    assert h.d.errors["sdo_abort_no_object"] == 1


def test_segmented_upload_of_device_name(h: Harness) -> None:
    r = h.sdo(codec.sdo_upload_request(0x1008, 0))
    assert r.command == 0x41
    size = int.from_bytes(r.data, "little")
    text, toggle = b"", 0
    while True:
        (reply,) = h.frame(0x602, bytes((0x60 | toggle << 4,)) + bytes(7))
        cmd = reply.data[0]
        assert (cmd >> 4) & 1 == toggle
        text += reply.data[1:8 - ((cmd >> 1) & 7)]
        toggle ^= 1
        if cmd & 1:
            break
    assert len(text) == size and text == b"HIL CiA402 stepper"


def test_short_sdo_frame_is_ignored_and_counted(h: Harness) -> None:
    assert h.frame(0x602, b"\x40\x41\x60") == []
    assert h.d.errors["sdo_dlc"] == 1


def test_state_machine_transitions(h: Harness) -> None:
    d = h.d
    h.cw(0x06)
    assert d.state is State.READY_TO_SWITCH_ON and d.statusword & 0x6F == 0x21
    h.cw(0x07)
    assert d.state is State.SWITCHED_ON and d.statusword & 0x6F == 0x23
    h.cw(0x0F)
    assert d.state is State.OPERATION_ENABLED and d.statusword & 0x6F == 0x27
    h.cw(0x07)  # 5: disable operation
    assert d.state is State.SWITCHED_ON
    h.cw(0x06)  # 6
    assert d.state is State.READY_TO_SWITCH_ON
    h.cw(0x0F)  # 3 + 4 in one go
    assert d.state is State.OPERATION_ENABLED
    h.cw(0x02)  # 11: quick stop, then (option code 2) to SWITCH ON DISABLED when stopped
    assert d.state is State.QUICK_STOP_ACTIVE and d.statusword & 0x6F == 0x07
    h.run(0.01)
    assert d.state is State.SWITCH_ON_DISABLED
    h.cw(0x06)
    h.cw(0x00)  # 7: disable voltage
    assert d.state is State.SWITCH_ON_DISABLED
    h.enable()
    h.cw(0x00)  # 9
    assert d.state is State.SWITCH_ON_DISABLED


def test_illegal_commands_are_ignored_and_counted(h: Harness) -> None:
    d = h.d
    h.cw(0x0F)  # enable operation from SWITCH ON DISABLED: no such transition
    assert d.state is State.SWITCH_ON_DISABLED
    h.cw(0x07)  # switch on from SWITCH ON DISABLED
    assert d.state is State.SWITCH_ON_DISABLED
    assert d.illegal_commands == 2 and d.errors["illegal_command"] == 2
    h.cw(0x80)  # fault reset outside FAULT: no command
    assert d.state is State.SWITCH_ON_DISABLED and d.illegal_commands == 2
    h.cw(0x00)  # a legal no-op
    assert d.illegal_commands == 2


def move(h: Harness, target: int, velocity: int | None = None) -> None:
    if velocity is not None:
        assert h.write(0x6081, 0, velocity, 4) == 0
    assert h.write(0x607A, 0, target, 4) == 0
    h.cw(0x3F)  # new set-point + change set immediately


def test_profile_position_handshake_and_target_reached(h: Harness) -> None:
    d = h.d
    assert h.write(0x6060, 0, 1, 1) == 0 and h.read(0x6061) == 1
    h.enable()
    assert d.statusword & 0x0400  # nothing to do: target reached
    move(h, 400, velocity=1000)
    assert d.statusword & 0x1000  # set-point acknowledge
    assert not d.statusword & 0x0400
    h.cw(0x2F)  # master clears new set-point, drive clears the acknowledge
    assert not d.statusword & 0x1000
    h.run(0.5)
    mid = d.position_steps
    assert 0 < mid < 400 and 0 < d.velocity_steps_s <= 1000
    h.run(2.0)
    assert abs(d.position_steps - 400) <= h.read(0x6067)
    assert d.statusword & 0x0400 and d.statusword & 0x6F == 0x27
    assert h.read(0x6064) == d.position_steps


def test_profile_respects_velocity_and_acceleration(h: Harness) -> None:
    h.write(0x6060, 0, 1, 1)
    h.write(0x6083, 0, 1000, 4)
    h.enable()
    move(h, 100_000, velocity=2000)
    speeds = []
    for _ in range(400):
        h.run(0.005)
        speeds.append(h.d.velocity_steps_s)
    assert max(speeds) <= 2000 + 1
    # 1000 steps/s^2 for 0.5 s gives 500 steps/s, not more
    assert speeds[99] == pytest.approx(500, abs=20)


def test_relative_move_and_halt(h: Harness) -> None:
    h.write(0x6060, 0, 1, 1)
    h.enable()
    move(h, 50, velocity=5000)
    h.cw(0x2F)
    h.run(1.0)
    h.write(0x607A, 0, 25, 4)
    h.cw(0x7F)  # relative
    h.cw(0x2F)
    h.run(1.0)
    assert h.d.position_steps == 75
    move(h, 10_000, velocity=500)
    h.cw(0x2F)
    h.run(0.3)
    h.cw(0x12F)  # halt
    h.run(1.0)
    stopped = h.d.position_steps
    h.run(0.5)
    assert h.d.position_steps == stopped < 10_000 and h.d.statusword & 0x0400


def test_following_error_faults_with_emcy_then_fault_reset(h: Harness) -> None:
    d = h.d
    h.write(0x6060, 0, 1, 1)
    h.enable()
    d.load_fraction = 1.2  # stalled rotor
    move(h, 5000, velocity=3000)
    h.cw(0x2F)
    out = h.run(1.05)  # demand 276 steps ahead of the stalled rotor: > window, < time-out
    assert d.state is State.OPERATION_ENABLED and d.statusword & 0x2000  # following error bit
    out = h.run(1.0)
    emcy = [f for f in out if f.can_id == 0x80 + NODE]
    assert len(emcy) == 1
    assert codec.decode_emcy(emcy[0].data).code == 0x8611
    assert d.state is State.FAULT and d.statusword & 0x4F == 0x08
    assert h.read(0x603F) == 0x8611 and h.read(0x1001) != 0
    d.load_fraction = 0.0
    h.cw(0x00)
    (reset_emcy,) = [f for f in h.frame(0x602, codec.sdo_download_request(0x6040, 0, b"\x80\x00"))
                     if f.can_id == 0x80 + NODE]
    assert codec.decode_emcy(reset_emcy.data).code == 0x0000
    assert d.state is State.SWITCH_ON_DISABLED and h.read(0x603F) == 0
    h.enable()


def test_following_error_grows_with_load() -> None:
    lags = []
    for load in (0.0, 0.5, 0.9):
        h = Harness(Drive(NODE, load_fraction=load))
        h.write(0x6060, 0, 1, 1)
        h.write(0x6065, 0, 100_000, 4)
        h.enable()
        move(h, 100_000, velocity=4000)
        h.run(2.0)
        lags.append(abs(int(h.d.get(0x60F4))))
    assert lags[0] < lags[1] < lags[2]


def test_software_limit_faults(h: Harness) -> None:
    h.write(0x6060, 0, 1, 1)
    h.write(0x607D, 1, -100, 4)
    h.write(0x607D, 2, 1000, 4)
    h.enable()
    move(h, 500)
    h.cw(0x2F)
    assert h.d.state is State.OPERATION_ENABLED
    move(h, 2000)
    out = h.run(0.1)
    assert h.d.state is State.FAULT and h.d.statusword & 0x0800
    assert [codec.decode_emcy(f.data).code for f in out + h.sent
            if f.can_id == 0x82] == [0x8612]


def test_heartbeat_producer(h: Harness) -> None:
    assert h.write(0x1017, 0, 50, 2) == 0
    beats = [f for f in h.run(0.5) if f.can_id == 0x702]
    assert len(beats) == 10 and all(b.data == b"\x7f" for b in beats)
    h.nmt(NmtCommand.START, NODE)
    assert [f.data for f in h.run(0.1) if f.can_id == 0x702] == [b"\x05"] * 2
    h.nmt(NmtCommand.STOP)
    assert [f.data for f in h.run(0.05) if f.can_id == 0x702] == [b"\x04"]
    assert h.frame(0x602, codec.sdo_upload_request(0x1000, 0)) == []  # no SDO when stopped


def test_nmt_reset_and_other_node_ignored(h: Harness) -> None:
    h.write(0x1017, 0, 50, 2)
    assert h.nmt(NmtCommand.START, 5) == []
    assert h.d.nmt is NmtState.PRE_OPERATIONAL
    assert h.nmt(NmtCommand.RESET_COMMUNICATION, NODE) == [CanFrame(0x702, b"\x00")]
    assert h.read(0x1017) == 0
    h.write(0x6081, 0, 1234, 4)
    h.nmt(NmtCommand.RESET_NODE)
    assert h.read(0x6081) == 500


def test_sync_pdos(h: Harness) -> None:
    h.nmt(NmtCommand.START)
    assert h.frame(0x202, bytes.fromhex("0600 01")) == []  # RPDO1 waits for SYNC
    assert h.d.state is State.SWITCH_ON_DISABLED
    out = h.frame(0x080)
    assert h.d.state is State.READY_TO_SWITCH_ON
    tpdo1 = next(f for f in out if f.can_id == 0x182)
    sw, mode = struct.unpack("<Hb", tpdo1.data)
    assert sw & 0x6F == 0x21 and mode == 1
    tpdo2 = next(f for f in out if f.can_id == 0x282)
    assert struct.unpack("<ii", tpdo2.data) == (0, 0)
    assert [f.can_id for f in out] == [0x182, 0x282]
    # a PDO shorter than its mapping: EMCY 0x8210, nothing applied
    out = h.frame(0x202, b"\x0f")
    assert codec.decode_emcy(out[0].data).code == 0x8210


def test_pdos_only_in_operational(h: Harness) -> None:
    assert h.frame(0x202, bytes.fromhex("060001")) == []
    assert h.frame(0x080) == []
    assert h.d.errors["pdo_not_operational"] == 1


def test_event_driven_tpdo_with_inhibit_and_remap(h: Harness) -> None:
    # TPDO1 to event-driven (255); RPDO1 to event-driven; remap TPDO3 to the error code
    assert h.write(0x1800, 2, 255, 1) == 0
    assert h.write(0x1400, 2, 255, 1) == 0
    assert h.write(0x1A02, 1, 0x603F0010, 4) == 0
    assert h.write(0x1A02, 0, 1, 1) == 0
    assert h.write(0x1802, 1, 0x382, 4) == 0  # enable
    assert h.write(0x1A02, 0, 0, 1) == SdoAbort.DEVICE_STATE  # must disable first
    assert h.write(0x1A03, 1, 0x60410010, 4) == 0
    assert h.write(0x1A03, 0, 1, 1) == 0
    assert h.write(0x1A01, 1, 0x10000020, 4) == SdoAbort.DEVICE_STATE  # sub0 != 0
    assert h.write(0x1801, 1, 0x80000282, 4) == 0
    assert h.write(0x1A01, 0, 0, 1) == 0
    assert h.write(0x1A01, 1, 0x10000020, 4) == 0  # 0x1000 is not PDO-mappable
    assert h.write(0x1A01, 0, 1, 1) == SdoAbort.NOT_MAPPABLE
    # event-driven TPDOs go out on entering OPERATIONAL
    assert sorted(f.can_id for f in h.nmt(NmtCommand.START)) == [0x182, 0x382]
    h.run(0.02)
    out = h.frame(0x202, bytes.fromhex("060001"))  # applied at once, TPDO1 on change
    assert [f.can_id for f in out] == [0x182]
    assert h.frame(0x202, bytes.fromhex("070001")) == []  # inside the 10 ms inhibit time
    late = h.run(0.02)
    assert [f.can_id for f in late if f.can_id == 0x182] == [0x182]
    assert struct.unpack_from("<H", late[-1].data)[0] & 0x6F == 0x23


def test_sync_rpdos_latch_the_target_of_the_same_sync(h: Harness) -> None:
    h.write(0x6060, 0, 1, 1)
    h.nmt(NmtCommand.START)
    h.enable()
    h.frame(0x302, struct.pack("<iI", 300, 1000))  # RPDO2: target + profile velocity
    h.frame(0x202, struct.pack("<Hb", 0x3F, 1))  # RPDO1: new set-point
    assert h.d.active_target == 0  # nothing before the SYNC
    out = h.frame(0x080)
    assert h.d.active_target == 300
    sw = struct.unpack_from("<H", next(f for f in out if f.can_id == 0x182).data)[0]
    assert sw & 0x1000  # acknowledged in the TPDO of the same SYNC
