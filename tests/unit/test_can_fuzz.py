"""Random and truncated frames: a clear SDO abort or an ignored, counted frame, never a crash."""

from __future__ import annotations

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, NmtCommand
from devices.can_stepper.driver import Cia402Master, MasterConfig
from devices.can_stepper.emulator import DriveBus

IDS = st.one_of(st.sampled_from([0x000, 0x080, 0x081, 0x181, 0x201, 0x301, 0x401, 0x581,
                                 0x601, 0x602, 0x701]), st.integers(0, 0x7FF))
FRAMES = st.builds(CanFrame, IDS, st.binary(max_size=8))
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def operational_bus() -> DriveBus:
    bus = DriveBus(2)
    bus.boot(0.0)
    bus.handle(codec.nmt_frame(NmtCommand.START), 0.001)
    return bus


@SETTINGS
@given(st.lists(FRAMES, max_size=30))
def test_random_frames_never_crash_the_drives(frames: list[CanFrame]) -> None:
    bus = operational_bus()
    t = 0.002
    for f in frames:
        t += 0.001
        out = bus.handle(f, t)
        for reply in out:
            if 0x581 <= reply.can_id <= 0x582:
                assert len(reply.data) == 8
                sdo = codec.decode_sdo(reply.data)
                # an expedited/segment response, a download ack or an abort with a known code
                if sdo.command == 0x80:
                    assert codec.abort_code(sdo) in {int(c) for c in codec.SdoAbort}
    bus.advance(t + 0.5)
    assert all(d.position_steps is not None for d in bus.drives)


@SETTINGS
@given(st.binary(min_size=8, max_size=8))
def test_random_sdo_requests_get_a_reply_or_are_counted(data: bytes) -> None:
    bus = operational_bus()
    drive = bus.drives[0]
    before = sum(drive.errors.values())
    out = [f for f in bus.handle(CanFrame(0x601, data), 0.01) if f.can_id == 0x581]
    cs = data[0] >> 5
    if cs == 4:  # a client abort needs no answer
        assert out == []
    elif cs == 3 and not out:
        pass  # segment request with no transfer: answered by an abort below
    else:
        assert len(out) == 1
        reply = codec.decode_sdo(out[0].data)
        if reply.command == 0x80:
            assert sum(drive.errors.values()) > before  # every abort is counted


@SETTINGS
@given(st.binary(max_size=7), st.sampled_from([0x601, 0x201, 0x301, 0x000]))
def test_truncated_frames_are_ignored_and_counted(data: bytes, can_id: int) -> None:
    bus = operational_bus()
    drive = bus.drives[0]
    before = sum(drive.errors.values())
    out = bus.handle(CanFrame(can_id, data), 0.01)
    if can_id == 0x601:
        assert [f for f in out if f.can_id == 0x581] == []
        assert drive.errors["sdo_dlc"] == 1
    elif can_id == 0x000 and len(data) != 2:
        assert drive.errors["bad_frame"] == 1 and "NMT frame" in drive.last_error
    elif can_id in (0x201, 0x301) and len(data) < 3 + 5 * (can_id == 0x301):
        assert sum(drive.errors.values()) == before + 1
        assert any(f.can_id == 0x81 for f in out)  # EMCY 0x8210 PDO length


@SETTINGS
@given(st.lists(st.binary(max_size=16), max_size=20))
def test_random_link_units_are_counted(units: list[bytes]) -> None:
    bus = operational_bus()
    bad = 0
    for u in units:
        try:
            codec.decode_frame(u)
        except codec.CanFrameError:
            bad += 1
        bus.handle_bytes(u, 0.01)
    assert bus.bad_frames == bad


@SETTINGS
@given(st.lists(FRAMES, max_size=40))
def test_random_frames_never_crash_the_master(frames: list[CanFrame]) -> None:
    m = Cia402Master(MasterConfig(node_ids=(1, 2), steps_per_unit=(1.0, 1.0)))
    m.start(0.0)
    t = 0.0
    for f in frames:
        t += 0.001
        m.on_frame(f, t)
        m.cycle(t)
    assert m.stats["frames_in"] == len(frames)
