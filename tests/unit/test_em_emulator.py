"""The emulated Aurora state machine, fault knobs, and our driver session against it (no I/O)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from devices.em_tracker import codec
from devices.em_tracker.driver import AuroraSession, to_messages
from devices.em_tracker.emulator import AuroraConfig, AuroraEmulator, EmFaults
from devices.physics.em_field import standalone_path


def make(n: int = 1, faults: EmFaults | None = None, seed: int = 0, **kw: object) -> AuroraEmulator:
    return AuroraEmulator(AuroraConfig(n_sensors=n, **kw), faults or EmFaults(),  # type: ignore[arg-type]
                          np.random.default_rng(seed),
                          pose_source=lambda t: [standalone_path(t, sensor_index=k)
                                                 for k in range(n)])


def ask(emu: AuroraEmulator, cmd: str, t: float = 1.0, crc: bool = True) -> str:
    name, _, args = cmd.partition(":")
    outs = emu.receive(codec.encode_command(name, args, crc=crc), t)
    assert len(outs) == 1
    return codec.decode_text_reply(outs[0].data)


def ask_bx(emu: AuroraEmulator, option: str = "0801", t: float = 1.0) -> codec.TrackingReply:
    (out,) = emu.receive(codec.encode_command("BX", option), t)
    return codec.decode_bx(out.data)


def setup(emu: AuroraEmulator) -> None:
    assert ask(emu, "INIT:") == "OKAY"
    for h, _ in codec.decode_phsr(ask(emu, "PHSR:02")):
        assert ask(emu, f"PINIT:{h:02x}") == "OKAY"
        assert ask(emu, f"PENA:{h:02X}D") == "OKAY"
    assert ask(emu, "TSTART:") == "OKAY"


def test_sksurgery_wire_log_sequence() -> None:
    emu = make(2)
    assert ask(emu, "INIT:") == "OKAY"
    assert ask(emu, "GETINFO:Features.Firmware.Version").startswith("Features")
    assert len(ask(emu, "VER:0")) >= 7
    (out,) = emu.receive(b"COMM:500000048\r", 0.5)
    assert codec.decode_text_reply(out.data) == "OKAY" and out.new_baud == 115200
    assert codec.decode_phsr(ask(emu, "PHSR:02")) == [(0x0A, 0x001), (0x0B, 0x001)]
    assert ask(emu, "PINIT:0a") == "OKAY" and ask(emu, "PINIT:0b") == "OKAY"
    assert ask(emu, "PHSR:02") == "00"
    assert ask(emu, "PINIT:0a") == "OKAY"  # re-PINIT of an initialised handle
    assert [h for h, _ in codec.decode_phsr(ask(emu, "PHSR:03"))] == [0x0A, 0x0B]
    assert ask(emu, "PENA:0aD") == "OKAY" and ask(emu, "PENA:0bD") == "OKAY"
    ver = ask(emu, "VER:0").split("\n")
    assert any(line.startswith("Freeze Tag:") for line in ver)
    assert ask(emu, "TSTART:") == "OKAY"
    reply = ask_bx(emu, t=2.0)
    assert [h.status for h in reply.handles] == ["valid", "valid"]
    assert reply.handles[0].frame_number == 80
    assert reply.handles[0].port_status == 0x31
    assert ask(emu, "TSTOP:") == "OKAY"


def test_space_form_without_crc_and_other_commands() -> None:
    emu = make()
    assert ask(emu, "INIT", crc=False) == "OKAY"
    assert ask(emu, "BEEP:1", crc=False) == "1"
    assert ask(emu, "APIREV", crc=False).count(".") == 2
    info = ask(emu, "PHINF:0A0001")
    assert len(info) == 33 and info.startswith("0A")
    assert ask(emu, "PHSR 00", crc=False) == "010A001"


@pytest.mark.parametrize(("cmd", "code"), [
    ("PHSR:02", 0x10),  # before INIT
    ("FOO:", 0x01),
])
def test_errors_before_init(cmd: str, code: int) -> None:
    assert ask(make(), cmd) == f"ERROR{code:02X}"


def test_mode_and_handle_errors() -> None:
    emu = make()
    ask(emu, "INIT:")
    assert ask(emu, "BX:0801") == "ERROR0C"  # not tracking
    assert ask(emu, "PENA:0AD") == "ERROR0E"  # not initialised
    assert ask(emu, "PINIT:0F") == "ERROR08"  # no such handle
    assert ask(emu, "PINIT:0A") == "OKAY"
    assert ask(emu, "PENA:0AX") == "ERROR09"
    assert ask(emu, "BEEP:0") == "ERROR23"
    assert ask(emu, "COMM:9") == "ERROR07"
    ask(emu, "TSTART:")
    assert ask(emu, "TSTART:") == "ERROR0C"
    assert ask(emu, "BX:0002") == "ERROR23"


def test_bad_crc_gets_error04() -> None:
    emu = make()
    (out,) = emu.receive(b"INIT:E3A6\r", 0.0)
    assert codec.decode_text_reply(out.data) == "ERROR04"
    assert emu.stats.bad_crc_commands == 1
    assert not emu.initialised


def test_chunked_input_and_multiple_commands() -> None:
    emu = make()
    data = b"INIT:E3A5\rBEEP:18404\r"
    outs = [o for b in data for o in emu.receive(bytes([b]), 0.0)]
    assert [codec.decode_text_reply(o.data) for o in outs] == ["OKAY", "1"]


def test_out_of_volume_with_and_without_0800() -> None:
    emu = make()
    setup(emu)
    emu.set_out_of_volume(0, True)
    with_all = ask_bx(emu, "0801").handles[0]
    assert with_all.status == "valid" and with_all.port_status & codec.PORT_OUT_OF_VOLUME
    normal = ask_bx(emu, "0001").handles[0]
    assert normal.status == "missing" and normal.port_status == 0x71
    tx = ask(emu, "TX:0001")
    assert "0AMISSING00000071" in tx
    assert codec.decode_tx(tx).handles[0].status == "missing"


def test_volume_zones_from_physics() -> None:
    far = (np.array([0.0, 0.0, 400.0]), np.eye(3))  # 450 mm beyond the FG face: no field
    edge = (np.array([245.0, 0.0, -300.0]), np.eye(3))  # 5 mm inside the +x face
    emu = make(2)
    emu.pose_source = lambda t: [edge, far]
    setup(emu)
    h = ask_bx(emu, "0801").handles
    assert h[0].status == "valid" and h[0].port_status & codec.PORT_PARTIALLY_OUT
    assert h[1].status == "missing" and h[1].port_status & codec.PORT_OUT_OF_VOLUME


def test_unplug_and_replug() -> None:
    emu = make(2)
    setup(emu)
    emu.unplug(1)
    reply = ask_bx(emu)
    assert reply.handles[1].status == "unoccupied" and reply.handles[1].port_status == 0
    assert reply.system_status & codec.SYS_PORT_UNOCCUPIED
    assert "0BUNOCCUPIED" in ask(emu, "TX:0801")
    assert ask(emu, "PINIT:0B") == "ERROR0D"
    emu.replug(1)
    reply = ask_bx(emu)
    assert [h.handle for h in reply.handles] == [0x0A]
    assert reply.system_status & codec.SYS_PORT_OCCUPIED
    assert codec.decode_phsr(ask(emu, "PHSR:02")) == [(0x0B, 0x001)]
    ask(emu, "PINIT:0B")
    ask(emu, "PENA:0BD")
    assert [h.status for h in ask_bx(emu).handles] == ["valid", "valid"]


def test_same_frame_same_measurement_bx_equals_tx() -> None:
    emu = make()
    setup(emu)
    a = ask_bx(emu, t=3.001).handles[0]
    b = codec.decode_tx(ask(emu, "TX:0801", t=3.02)).handles[0]
    c = ask_bx(emu, t=3.03).handles[0]
    assert a.frame_number == b.frame_number == 120 and c.frame_number == 121
    assert np.allclose(a.position_mm, b.position_mm, atol=0.006)
    assert a.position_mm != c.position_mm


def test_corrupted_reply_crc_on_demand_and_every_n() -> None:
    emu = make(faults=EmFaults(corrupt_every_n=2))
    (o1,) = emu.receive(b"BEEP:18404\r", 0.0)
    (o2,) = emu.receive(b"BEEP:18404\r", 0.0)
    codec.decode_text_reply(o1.data)
    with pytest.raises(codec.NdiReplyCrcError):
        codec.decode_text_reply(o2.data)
    emu2 = make()
    emu2.corrupt_next_replies(1)
    (o3,) = emu2.receive(b"INIT:E3A5\r", 0.0)
    with pytest.raises(codec.NdiReplyCrcError):
        codec.decode_text_reply(o3.data)


def drive(session: AuroraSession, emu: AuroraEmulator, polls: int, t0: float = 1.0) -> list:
    """Run the host session against the emulator, bytes both ways, 40 Hz polls."""
    t, results = t0, []
    while len(results) < polls and t < t0 + 60:
        req = session.next_request()
        if req is None:
            t += 0.025
            continue
        send = req
        while send is not None:
            (out,) = emu.receive(send.encode(), t)
            try:
                r = session.on_reply(out.data)
                break
            except codec.NdiReplyCrcError:
                send = session.retry_request()
        else:
            continue
        if r.tracking is not None:
            results.append((t, r.tracking))
            t += 0.025
    return results


def test_session_against_emulator_with_crc_faults() -> None:
    emu = make(2, EmFaults(corrupt_every_n=4, corrupt_command_probability=0.1), seed=3)
    session = AuroraSession()
    results = drive(session, emu, polls=40)
    assert len(results) == 40 and session.handles == [0x0A, 0x0B]
    s = session.stats
    assert s.reply_crc_errors > 0 and s.device_crc_errors > 0 and s.retries > 0
    t, reply = results[-1]
    poses = to_messages(reply, session.handles, t)
    truth, _ = standalone_path(reply.handles[0].frame_number / 40.0)
    assert poses[0] is not None and np.linalg.norm(poses[0].position_mm - truth) < 4.0


def test_session_reinitialises_a_replugged_sensor() -> None:
    emu = make(2)
    session = AuroraSession(use_tx=True)
    drive(session, emu, polls=3)
    emu.unplug(1)
    r = drive(session, emu, polls=2, t0=3.0)
    assert r[-1][1].handles[1].status == "unoccupied"
    emu.replug(1)
    r = drive(session, emu, polls=4, t0=4.0)
    assert [h.status for h in r[-1][1].handles] == ["valid", "valid"]
    assert session.stats.reinitialisations == 1 and session.stats.unoccupied_readings >= 2


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=80))
def test_garbage_gets_crc_valid_replies_never_a_crash(data: bytes) -> None:
    emu = make()
    setup(emu)
    for out in emu.receive(data + b"\r", 2.0):
        if out.data[:2] == codec.BX_START:
            codec.decode_bx(out.data)
        else:
            codec.decode_text_reply(out.data)


VALID = ["INIT:", "BX:0801", "TX:0801", "PHSR:02", "PINIT:0A", "PENA:0AD", "VER:0", "BEEP:1",
         "COMM:50000", "TSTART:", "PHINF:0A0001"]


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(VALID), st.data())
def test_truncated_commands_get_errors(cmd: str, data: st.DataObject) -> None:
    name, _, args = cmd.partition(":")
    raw = codec.encode_command(name, args)[:-1]
    cut = data.draw(st.integers(1, len(raw) - 1))
    emu = make()
    setup(emu)
    (out,) = emu.receive(raw[:cut] + b"\r", 2.0)
    if out.data[:2] == codec.BX_START:  # "BX" alone is a valid no-CRC command
        assert raw[:cut] == b"BX"
        codec.decode_bx(out.data)
        return
    text = codec.decode_text_reply(out.data)
    if b":" in raw[:cut]:
        assert text.startswith("ERROR")
