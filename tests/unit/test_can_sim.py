"""Simulated time: driver node <-> memory link <-> drive emulator node (real CAN frames)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame
from devices.can_stepper.device import Cia402Drives, Cia402Params
from devices.can_stepper.driver import Phase
from devices.can_stepper.emulator import EmulatorFaults
from devices.can_stepper.nodes import DrivesEmulatorNode
from hil.clock import SimClock
from hil.device import AssemblyContext
from hil.graph import GraphBuilder
from hil.messages import ActuatorCommand, ActuatorState, ActuatorTrack, PlantState, frozen_array
from hil.node import Context, Node
from hil.runtime import Runtime


class FakePlant(Node):
    """Stands in for the plant: offers PlantState, records the drives' actuator positions,
    pushed per motion tick (ticked drives) or read from their track every 20 ms (lazy)."""

    def __init__(self) -> None:
        super().__init__("plant")
        self.declare_output("state", PlantState)
        self.declare_input("actuators", ActuatorState, required=False,
                           on_message=lambda ctx, m: ctx.state.append(m))
        self.declare_input("track", ActuatorTrack, required=False)
        self.declare_periodic(0.02, self._read_track)

    def initial_state(self, rng: np.random.Generator) -> list[Any]:
        return []

    def _read_track(self, ctx: Context) -> None:
        track = ctx.latest("track")
        if isinstance(track, ActuatorTrack):
            ctx.state.append(track)


def track_rows(rt: Runtime) -> list[tuple[float, ...]]:
    """(tick time s, *positions) per row the plant saw: tracks (each row once) or messages."""
    rows: dict[int, tuple[float, ...]] = {}
    for m in rt.contexts["plant"].state:
        if isinstance(m, ActuatorTrack):
            for k, pos in zip(m.ticks.tolist(), m.position.tolist(), strict=True):
                rows[k * m.tick_ns] = tuple(pos)
        else:
            rows[round(m.t_sample_s * 1e9)] = tuple(m.position.tolist())
    return [(t / 1e9, *pos) for t, pos in sorted(rows.items())]


class Commander(Node):
    """Sends fixed targets every 50 ms and records the measured state."""

    def __init__(self, targets: list[float]) -> None:
        super().__init__("ctrl")
        self.targets = targets
        self.declare_output("command", ActuatorCommand)
        self.declare_input("measured", ActuatorState, on_message=lambda c, m: c.state.append(m))
        self.declare_periodic(0.05, self._tick)

    def initial_state(self, rng: np.random.Generator) -> list[ActuatorState]:
        return []

    def _tick(self, ctx: Context) -> None:
        ctx.emit("command", ActuatorCommand(t_sample_s=ctx.time_s,
                                            position=frozen_array(self.targets)))


def run(params: Cia402Params, targets: list[float], duration_s: float,
        seed: int = 3, lazy: bool = False) -> Runtime:
    b = GraphBuilder()
    b.add(FakePlant())
    b.add(Commander(targets))
    ctx = AssemblyContext(b, "plant.state", ("stepper1_steps", "stepper2_steps", "stepper3_steps"),
                          seed, {}, ".", plant_stepping="lazy" if lazy else "eager")
    outs = Cia402Drives.add("drives", params, ctx)
    if lazy:
        b.connect(outs["actuator_track"], "plant.track")
    else:
        b.connect(outs["actuators"], "plant.actuators")
    b.connect(outs["state"], "ctrl.measured")
    b.connect("ctrl.command", "drives.command")  # the loop closes through the wire
    rt = Runtime(b.build(), SimClock(), seed)
    rt.run(duration_s)
    return rt


def trace(rt: Runtime) -> list[tuple[Any, ...]]:
    return [(m.t_sample_s, m.t_arrival_s, *m.position, *m.velocity)
            for m in rt.contexts["ctrl"].state]


def test_drives_follow_commands_in_plant_units() -> None:
    params = Cia402Params(steps_per_unit=(10.0, 10.0, 20.0), profile_velocity_steps_s=2000,
                          profile_acceleration_steps_s2=4000)
    rt = run(params, [30.0, -12.5, 5.0], 3.0)
    master = rt.contexts["drives"].state.master
    assert all(d.phase is Phase.RUN and d.state == "OPERATION ENABLED"
               for d in master.drives.values())
    last = rt.contexts["ctrl"].state[-1]
    np.testing.assert_allclose(last.position, [30.0, -12.5, 5.0], atol=0.11)
    # the plant side sees the rotor positions in the same units
    np.testing.assert_allclose(rt.contexts["plant"].state[-1].position, [30.0, -12.5, 5.0],
                               atol=0.11)
    # one state per SYNC at 100 Hz, sampled at the SYNC instant, after two link latencies
    states = rt.contexts["ctrl"].state
    assert len(states) > 250
    dt = np.diff([m.t_sample_s for m in states[5:]])
    np.testing.assert_allclose(dt, 0.01, atol=1e-9)
    assert all(abs(m.t_arrival_s - m.t_sample_s - 2e-4) < 1e-9 for m in states[5:])
    assert master.stats["tpdo_missed"] == 0 and master.stats["setpoints"] >= 3
    # the master re-mapped the PDOs by SDO (CiA 301 order) without a single abort
    emu = rt.contexts["drives_emulator"].state
    assert all(not d.errors for d in emu.drives), [d.errors for d in emu.drives]
    assert all(int(d.get(0x1800, 2)) == 1 and int(d.get(0x1A01, 0)) == 2 for d in emu.drives)


def test_same_seed_same_trace_with_faults() -> None:
    params = Cia402Params(tpdo_drop_probability=0.05, jitter_s=5e-5)
    a, b = run(params, [200.0, 100.0, -50.0], 1.5), run(params, [200.0, 100.0, -50.0], 1.5)
    assert trace(a) == trace(b) and len(trace(a)) > 50
    assert a.contexts["drives"].state.master.stats["tpdo_missed"] > 0
    c = run(params, [200.0, 100.0, -50.0], 1.5, seed=4)
    assert trace(c) != trace(a)


def test_heartbeat_loss_is_detected() -> None:
    rt = run(Cia402Params(silent_after_s=1.0, heartbeat_ms=100, heartbeat_timeout_s=0.3),
             [0.0, 0.0, 0.0], 2.0)
    master = rt.contexts["drives"].state.master
    assert all(d.heartbeat_lost for d in master.drives.values())
    lost = [t for t, _, what in master.events if what == "heartbeat lost"]
    assert len(lost) == 3 and all(1.2 < t < 1.5 for t in lost)


def test_following_error_fault_emcy_and_reset() -> None:
    params = Cia402Params(load_fraction=(0.0, 1.5, 0.0), fault_reset_after_s=0.5)
    rt = run(params, [2000.0, 2000.0, 2000.0], 3.5)
    master = rt.contexts["drives"].state.master
    codes = [(e.node_id, e.code) for e in master.emcy]
    assert (2, 0x8611) in codes and (2, 0x0000) in codes  # fault, then error reset
    assert all(n == 2 for n, _ in codes)
    assert master.stats["fault_resets"] >= 1
    emu = rt.contexts["drives_emulator"].state
    assert emu.drives[1].errors["following_error"] >= 1
    assert emu.drives[0].position_steps > 1000  # the unloaded drives kept moving


def test_idle_bus_sends_the_plant_nothing() -> None:
    params = Cia402Params(steps_per_unit=(10.0, 10.0, 20.0), profile_velocity_steps_s=2000,
                          profile_acceleration_steps_s2=4000)
    rt = run(params, [3.0, -1.0, 0.5], 3.0)
    got = rt.contexts["plant"].state
    assert got[0].t_sample_s == 0.0  # the first tick reports the power-on position
    # reports only at motion ticks (1 ms grid), each one differs from the one before
    assert all(abs(m.t_sample_s * 1e3 - round(m.t_sample_s * 1e3)) < 1e-6 for m in got)
    assert all(not (np.array_equal(a.position, b.position)
                    and np.array_equal(a.velocity, b.velocity))
               for a, b in zip(got, got[1:], strict=False))
    # the move ends early: nothing after it, while the master keeps its SYNC / TPDO cycle
    np.testing.assert_allclose(got[-1].position, [3.0, -1.0, 0.5], atol=0.11)
    np.testing.assert_array_equal(got[-1].velocity, [0.0, 0.0, 0.0])
    assert got[-1].t_sample_s < 2.0 and 20 < len(got) < 2000
    assert rt.contexts["ctrl"].state[-1].t_sample_s > 2.9
    assert rt.contexts["drives_emulator"].state.quiet


@pytest.mark.parametrize("params", [
    Cia402Params(steps_per_unit=(10.0, 10.0, 20.0), profile_velocity_steps_s=2000,
                 profile_acceleration_steps_s2=4000),
    Cia402Params(load_fraction=(0.0, 1.5, 0.0), fault_reset_after_s=0.5),
    Cia402Params(tpdo_drop_probability=0.05, jitter_s=5e-5, silent_after_s=1.2),
], ids=["moves", "following_error", "drops_then_silent"])
def test_lazy_drives_send_and_move_as_ticked_ones(params: Cia402Params) -> None:
    """The lazy emulator (ticks run only when needed) gives the ticked one's master trace,
    EMCYs and rotor rows bit for bit, without a frame sent late."""
    targets = [2000.0, 1500.0, -800.0]
    ticked, lazy = run(params, targets, 2.5), run(params, targets, 2.5, lazy=True)
    assert trace(lazy) == trace(ticked) and len(trace(lazy)) > 100
    m_t, m_l = ticked.contexts["drives"].state.master, lazy.contexts["drives"].state.master
    assert [(e.node_id, e.code) for e in m_l.emcy] == [(e.node_id, e.code) for e in m_t.emcy]
    assert m_l.events == m_t.events and m_l.stats == m_t.stats
    assert track_rows(lazy) == track_rows(ticked) and len(track_rows(lazy)) > 100
    emu_t = ticked.contexts["drives_emulator"].state
    emu_l = lazy.contexts["drives_emulator"].state
    assert emu_l.late_frames == 0
    assert emu_l.frames_out == emu_t.frames_out and emu_l.dropped == emu_t.dropped
    assert [d.errors for d in emu_l.drives] == [d.errors for d in emu_t.drives]


class ScriptMaster(Node):
    """Sends timed CAN frames to the drives (SDO, NMT) and logs every frame they send."""

    def __init__(self, script: list[tuple[float, list[CanFrame]]]) -> None:
        super().__init__("master")
        self.script = script
        self.declare_link("wire", lambda ctx, data: ctx.state.append(
            (ctx.time_ns, codec.decode_frame(data))))

    def initial_state(self, rng: np.random.Generator) -> list[tuple[int, CanFrame]]:
        return []

    def start(self, ctx: Context) -> None:
        for t_s, frames in self.script:
            ctx.schedule(t_s, lambda c, fs=frames: [c.send("wire", codec.encode_frame(f))
                                                    for f in fs])


def _sdo(index: int, sub: int, value: int, size: int) -> CanFrame:
    raw = value.to_bytes(size, "little", signed=value < 0)
    return CanFrame(0x601, codec.sdo_download_request(index, sub, raw))


def _move(target: int) -> list[CanFrame]:
    return [_sdo(0x607A, 0, target, 4), _sdo(0x6040, 0, 0x3F, 2), _sdo(0x6040, 0, 0x0F, 2)]


ENABLE = [_sdo(0x6040, 0, cw, 2) for cw in (0x06, 0x07, 0x0F)]
#: Event-driven TPDO1 (inhibit 5 ms, event timer 30 ms), heartbeat, moves, a window-time
#: change, software limits (checked every tick) that fault the drive, reset, enable, move.
SCRIPT: list[tuple[float, list[CanFrame]]] = [
    (0.01, [_sdo(0x1017, 0, 100, 2), _sdo(0x1800, 1, 0x8000_0181, 4), _sdo(0x1800, 2, 255, 1),
            _sdo(0x1800, 3, 50, 2), _sdo(0x1800, 5, 30, 2), _sdo(0x1800, 1, 0x181, 4),
            CanFrame(0, bytes((codec.NmtCommand.START, 0))), _sdo(0x6060, 0, 1, 1),
            _sdo(0x6083, 0, 10000, 4), _sdo(0x6084, 0, 10000, 4), *ENABLE]),
    (0.1, _move(400)), (0.9, _move(-150)), (1.7, [_sdo(0x6068, 0, 200, 2)]),
    (2.4, _move(-150)), (3.1, [_sdo(0x607D, 1, -100, 4), _sdo(0x607D, 2, 100, 4)]),
    (3.8, [_sdo(0x6040, 0, 0x80, 2), _sdo(0x607D, 2, -100, 4)]), (4.5, ENABLE),
    (5.2, _move(500)),
]


def frames_out(lazy: bool, faults: EmulatorFaults) -> tuple[list[tuple[int, CanFrame]], Any]:
    b = GraphBuilder()
    b.add(ScriptMaster(SCRIPT))
    b.add(DrivesEmulatorNode("drives", 1, (1.0,), faults, lazy=lazy))
    b.memory_link("master.wire", "drives.wire")
    rt = Runtime(b.build(), SimClock(), 5)
    rt.run(6.5)
    return rt.contexts["master"].state, rt.contexts["drives"].state


@pytest.mark.parametrize("faults", [EmulatorFaults(), EmulatorFaults(load_fraction=1.5)],
                         ids=["unloaded", "stalled"])
def test_lazy_drive_sends_event_tpdos_heartbeats_and_emcys_as_a_ticked_one(
        faults: EmulatorFaults) -> None:
    """Frames the drive sends by itself (event TPDOs with inhibit time and event timer,
    heartbeats, EMCYs of a limit or following-error fault) leave the lazy emulator at the
    ticked one's instants, byte for byte."""
    ticked, ticked_bus = frames_out(False, faults)
    lazy, lazy_bus = frames_out(True, faults)
    assert lazy == ticked
    ids = {f.can_id for _, f in lazy}
    assert {0x701, 0x181, 0x81} <= ids  # heartbeat, event TPDO1, EMCY
    assert sum(f.can_id == 0x181 for _, f in lazy) > 50
    assert lazy_bus.late_frames == 0
    assert lazy_bus.drives[0].state == ticked_bus.drives[0].state
    assert lazy_bus.drives[0].actual_steps == ticked_bus.drives[0].actual_steps


def test_a_track_nobody_reads_stays_bounded(monkeypatch: pytest.MonkeyPatch) -> None:
    """Without a plant reading the rotor track, the lazy emulator keeps at most
    MAX_TRACK_ROWS rows (the oldest go); the drives still answer the master."""
    from devices.can_stepper import nodes

    monkeypatch.setattr(nodes, "MAX_TRACK_ROWS", 50)
    log, bus = frames_out(True, EmulatorFaults())
    assert 0 < len(bus.track_rows) <= 50 and len(bus.track_ticks) == len(bus.track_rows)
    assert bus.track_ticks[-1] > 5000  # the newest rows are the ones kept
    assert sum(f.can_id == 0x181 for _, f in log) > 50
