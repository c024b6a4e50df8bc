"""Graph nodes: the drives' emulator (far side of the wire) and the CiA 402 master (near side).

Contract (``link = "memory"``: both nodes in one graph, in simulated or wall-clock time; any
other link: the driver alone, against drives on a real bus):

* ``<name>_emulator`` (`DrivesEmulatorNode`): link endpoint ``wire`` (one unit = one CAN frame,
  ``codec.encode_frame``), optional input ``plant`` (PlantState, not used by the drives). The
  rotor positions in plant actuator units, which the plant follows, leave as
  - lazy (the default): the sampled output ``actuator_track`` (ActuatorTrack: a row per motion
    tick that changed a position or velocity, since the plant's previous read);
  - ticked (``lazy=False``, with ``plant_stepping = "eager"``): the output
    ``actuator_position`` (ActuatorState, ``t_sample_s`` = the motion tick), emitted at a
    tick (every ``tick_s``) only when a position or velocity differs from the last one
    emitted (the first tick always emits), so an idle bus sends nothing.
* ``<name>`` (`Cia402DriverNode`): link endpoint ``wire``, optional input ``command``
  (ActuatorCommand, plant units, one value per drive), output ``state`` (ActuatorState measured
  from the TPDOs, ``t_sample_s`` = the SYNC time). It is the SYNC producer: every 1/rate_hz it
  sends RPDO2, RPDO1 and SYNC for every drive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, CanFrameError
from devices.can_stepper.driver import Cia402Master, MasterConfig
from devices.can_stepper.emulator import DriveBus, EmulatorFaults
from hil.clock import NS_PER_S, to_ns
from hil.messages import ActuatorCommand, ActuatorState, ActuatorTrack, PlantState, frozen_array
from hil.node import Context, Node

#: Rows a lazy emulator keeps for the plant's next read (~3 min of motion at 1 kHz). A plant
#: read after more is a `GraphError` naming the missing ticks, not a slow run out of memory.
MAX_TRACK_ROWS = 200_000


class _EmulatedBus(DriveBus):
    """The emulator node's run state: the bus, what it last reported to the plant and, when
    lazy, the ticks done, the pending wake-up and the track the plant has not read yet."""

    def __init__(self, n_drives: int, steps_per_unit: tuple[float, ...], *,
                 faults: EmulatorFaults, rng: np.random.Generator) -> None:
        super().__init__(n_drives, faults=faults, rng=rng)
        #: (drive, steps per plant unit), in node-id order.
        self.scaled = tuple(zip(self.drives, steps_per_unit, strict=True))
        self.reported_gen = -1
        self.reported: tuple[list[float], list[float]] | None = None
        self.last_tick = -1
        self.wake_tick: int | None = None
        self.track_ticks: list[int] = []
        self.track_rows: list[list[float]] = []
        self.unsent: list[CanFrame] = []
        #: Frames a lazy catch-up found due at a tick already past (0 unless
        #: `DriveBus.next_frame_s` missed one; they leave at once, late).
        self.late_frames = 0


def _readonly_rows(a: list[float], b: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Two read-only float64 arrays (rows of one array: one allocation)."""
    arr = np.array((a, b), dtype=np.float64)
    arr.setflags(write=False)
    return arr[0], arr[1]


class DrivesEmulatorNode(Node):
    """N CiA 402 stepper drives on one CAN bus, moving the plant's actuators.

    Ticked (``lazy=False``): the drives advance at every ``tick_s`` and each tick that moved a
    rotor emits ``actuator_position``. Lazy (the default): the same ticks, with the same
    arguments in the same order relative to the frames, run only when needed: before a frame
    is handled, when the plant reads ``actuator_track`` (the rows those ticks would have
    emitted), and at the next tick at which a drive could send a frame by itself
    (`DriveBus.next_frame_s`). The frames, the drive states and the plant's steps are those of
    the ticked run; an idle or steadily moving bus costs no event per tick.
    """

    def __init__(self, name: str, n_drives: int, steps_per_unit: tuple[float, ...],
                 faults: EmulatorFaults | None = None, tick_s: float = 1e-3,
                 lazy: bool = True) -> None:
        super().__init__(name)
        self.n_drives = n_drives
        self.steps_per_unit = np.asarray(steps_per_unit, dtype=float)
        self._spu = tuple(float(s) for s in self.steps_per_unit)
        self.faults = faults or EmulatorFaults()
        self.tick_ns = to_ns(tick_s)
        if self.tick_ns <= 0:
            raise ValueError(f"{name}: tick_s must be >= 1 ns, got {tick_s}")
        self.lazy = lazy
        self.declare_input("plant", PlantState, required=False, feedthrough=False)
        self.declare_link("wire", self._on_wire)
        if lazy:
            self.declare_output("actuator_track", ActuatorTrack, calc=self._track)
        else:
            self.declare_output("actuator_position", ActuatorState)
            self.declare_periodic(tick_s, self._tick, name="motion")

    def initial_state(self, rng: np.random.Generator) -> _EmulatedBus:
        return _EmulatedBus(self.n_drives, self._spu, faults=self.faults, rng=rng)

    def start(self, ctx: Context) -> None:
        self._send(ctx, ctx.state.boot(ctx.time_s))
        if self.lazy:
            self._reschedule(ctx)

    def _send(self, ctx: Context, frames: list[CanFrame]) -> None:
        for f in frames:
            ctx.send("wire", codec.encode_frame(f))

    def _on_wire(self, ctx: Context, data: bytes) -> None:
        bus: _EmulatedBus = ctx.state
        if not self.lazy:
            self._send(ctx, bus.handle_bytes(data, ctx.time_s))
            return
        frames = self._catch_up(bus, ctx.time_ns)  # the ticks up to now come first
        self._send(ctx, frames + bus.handle_bytes(data, ctx.time_s))
        self._reschedule(ctx)

    # -- ticked ----------------------------------------------------------------------------
    def _tick(self, ctx: Context) -> None:
        bus: _EmulatedBus = ctx.state
        t_s = ctx.time_s
        frames = bus.advance(t_s)
        if frames:
            self._send(ctx, frames)
        row = self._report(bus)
        if row is not None:
            position, velocity = _readonly_rows(*row)
            ctx.emit("actuator_position", ActuatorState(t_sample_s=t_s, position=position,
                                                        velocity=velocity))

    def _report(self, bus: _EmulatedBus) -> tuple[list[float], list[float]] | None:
        """After a tick: (positions, velocities) in plant units if they changed since the last
        report (the first tick always reports), else None."""
        pairs = bus.scaled
        gen = sum([d.motion_gen for d, _ in pairs])  # (a list: faster than a generator here)
        if gen == bus.reported_gen:
            return None  # no rotor moved since the last report
        bus.reported_gen = gen
        pos = [d.actual_steps / s for d, s in pairs]
        vel = [d.velocity_steps_s / s for d, s in pairs]
        if bus.reported is not None and bus.reported == (pos, vel):
            return None
        bus.reported = (pos, vel)
        return pos, vel

    # -- lazy ------------------------------------------------------------------------------
    def _catch_up(self, bus: _EmulatedBus, now_ns: int) -> list[CanFrame]:
        """Run the ticks up to ``now_ns`` that have not run (as the ticked node would have, one
        `DriveBus.advance` per tick), recording the rows they report; the frames they send."""
        tick_ns = self.tick_ns
        last = now_ns // tick_ns
        frames: list[CanFrame] = []
        for k in range(bus.last_tick + 1, last + 1):
            t_ns = k * tick_ns
            out = bus.advance(t_ns / NS_PER_S)
            if out:
                if t_ns < now_ns:
                    bus.late_frames += len(out)
                frames += out
            row = self._report(bus)
            if row is not None:
                bus.track_ticks.append(k)
                bus.track_rows.append(row[0])
        bus.last_tick = max(bus.last_tick, last)
        if len(bus.track_ticks) > MAX_TRACK_ROWS:  # nobody reads the plant: bound the memory
            del bus.track_ticks[:-MAX_TRACK_ROWS], bus.track_rows[:-MAX_TRACK_ROWS]
        return frames

    def _reschedule(self, ctx: Context) -> None:
        """Wake at the first tick at which a drive could send a frame by itself (at most one
        tick early: the wake-up then finds nothing and looks again)."""
        bus: _EmulatedBus = ctx.state
        if bus.wake_tick == bus.last_tick + 1:
            return  # the earliest wake-up there can be is pending
        due_s = bus.next_frame_s()
        if due_s == math.inf:
            return
        k = max(bus.last_tick + 1, to_ns(due_s) // self.tick_ns)
        if bus.wake_tick is not None and bus.last_tick < bus.wake_tick <= k:
            return  # a wake-up at or before that tick is pending
        bus.wake_tick = k
        ctx.schedule((k * self.tick_ns - ctx.time_ns) / NS_PER_S, self._wake)

    def _wake(self, ctx: Context) -> None:
        bus: _EmulatedBus = ctx.state
        if bus.wake_tick is None or ctx.time_ns != bus.wake_tick * self.tick_ns:
            return  # superseded by an earlier wake-up
        bus.wake_tick = None
        unsent, bus.unsent = bus.unsent, []
        self._send(ctx, unsent + self._catch_up(bus, ctx.time_ns))
        self._reschedule(ctx)

    def _flush(self, ctx: Context) -> None:
        unsent, ctx.state.unsent = ctx.state.unsent, []
        self._send(ctx, unsent)

    def _track(self, ctx: Context) -> ActuatorTrack:
        """The plant's read: the ticks up to now, then the rows since the previous read (and
        the one in force then). Frames those ticks made due leave at this instant."""
        bus: _EmulatedBus = ctx.state
        frames = self._catch_up(bus, ctx.time_ns)
        if frames:
            if not bus.unsent:
                ctx.schedule(0.0, self._flush)
            bus.unsent += frames
        self._reschedule(ctx)
        msg = ActuatorTrack(t_sample_s=ctx.time_s, tick_ns=self.tick_ns,
                            ticks=np.array(bus.track_ticks, dtype=np.int64),
                            position=np.array(bus.track_rows, dtype=np.float64))
        del bus.track_ticks[:-1], bus.track_rows[:-1]
        return msg


@dataclass
class _DriverState:
    master: Cia402Master
    emitted_sync: int = -1


class Cia402DriverNode(Node):
    """The CiA 402 master: commands in, measured actuator state out, SYNC at ``rate_hz``."""

    def __init__(self, name: str, config: MasterConfig, rate_hz: float) -> None:
        super().__init__(name)
        self.config = config
        self.declare_input("command", ActuatorCommand, required=False,
                           on_message=self._on_command, feedthrough=False)
        self.declare_output("state", ActuatorState)
        self.declare_link("wire", self._on_wire)
        self.declare_periodic(1.0 / rate_hz, self._cycle, offset_s=1.0 / rate_hz, name="sync")

    def initial_state(self, rng: np.random.Generator) -> _DriverState:
        return _DriverState(Cia402Master(self.config))

    def start(self, ctx: Context) -> None:
        self._send(ctx, ctx.state.master.start(ctx.time_s))

    def _send(self, ctx: Context, frames: list[CanFrame]) -> None:
        for f in frames:
            ctx.send("wire", codec.encode_frame(f))

    def _on_command(self, ctx: Context, msg: ActuatorCommand) -> None:
        ctx.state.master.set_targets_units(list(np.asarray(msg.position).reshape(-1)))

    def _cycle(self, ctx: Context) -> None:
        self._send(ctx, ctx.state.master.cycle(ctx.time_s))

    def _on_wire(self, ctx: Context, data: bytes) -> None:
        st: _DriverState = ctx.state
        try:
            frame = codec.decode_frame(data)
        except CanFrameError:
            st.master.stats["bad_frames"] += 1
            return
        self._send(ctx, st.master.on_frame(frame, ctx.time_s))
        m = st.master
        if m.sample_complete and st.emitted_sync != m.sync_count:
            st.emitted_sync = m.sync_count
            ctx.emit("state", ActuatorState(t_sample_s=m.last_sync_s,
                                            position=frozen_array(m.positions_units()),
                                            velocity=frozen_array(m.velocities_units())))
