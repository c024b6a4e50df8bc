"""Graph nodes: the drives' emulator (far side of the wire) and the CiA 402 master (near side).

Contract (simulated time, ``link = "memory"``; real time drops the emulator node):

* ``<name>_emulator`` (`DrivesEmulatorNode`): link endpoint ``wire`` (one unit = one CAN frame,
  ``codec.encode_frame``), optional input ``plant`` (PlantState, not used by the drives), output
  ``actuator_position`` (ActuatorState: the rotor positions / velocities in plant actuator
  units, ``t_sample_s`` = the motion tick) - the plant reads this as its actuator input. It is
  emitted at a tick (every ``tick_s``) only when a position or velocity differs from the last
  one emitted (the first tick always emits), so an idle bus sends nothing.
* ``<name>`` (`Cia402DriverNode`): link endpoint ``wire``, optional input ``command``
  (ActuatorCommand, plant units, one value per drive), output ``state`` (ActuatorState measured
  from the TPDOs, ``t_sample_s`` = the SYNC time). It is the SYNC producer: every 1/rate_hz it
  sends RPDO2, RPDO1 and SYNC for every drive.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame, CanFrameError
from devices.can_stepper.driver import Cia402Master, MasterConfig
from devices.can_stepper.emulator import DriveBus, EmulatorFaults
from hil.messages import ActuatorCommand, ActuatorState, PlantState, frozen_array
from hil.node import Context, Node


class _EmulatedBus(DriveBus):
    """The emulator node's run state: the bus plus what it last reported to the plant."""

    reported_gen = -1
    reported: tuple[list[float], list[float]] | None = None


def _readonly_rows(a: list[float], b: list[float]) -> tuple[np.ndarray, np.ndarray]:
    """Two read-only float64 arrays (rows of one array: one allocation)."""
    arr = np.array((a, b), dtype=np.float64)
    arr.setflags(write=False)
    return arr[0], arr[1]


class DrivesEmulatorNode(Node):
    """N CiA 402 stepper drives on one CAN bus, moving the plant's actuators."""

    def __init__(self, name: str, n_drives: int, steps_per_unit: tuple[float, ...],
                 faults: EmulatorFaults | None = None, tick_s: float = 1e-3) -> None:
        super().__init__(name)
        self.n_drives = n_drives
        self.steps_per_unit = np.asarray(steps_per_unit, dtype=float)
        self._spu = tuple(float(s) for s in self.steps_per_unit)
        self.faults = faults or EmulatorFaults()
        self.declare_input("plant", PlantState, required=False, feedthrough=False)
        self.declare_output("actuator_position", ActuatorState)
        self.declare_link("wire", self._on_wire)
        self.declare_periodic(tick_s, self._tick, name="motion")

    def initial_state(self, rng: np.random.Generator) -> DriveBus:
        return _EmulatedBus(self.n_drives, faults=self.faults, rng=rng)

    def start(self, ctx: Context) -> None:
        self._send(ctx, ctx.state.boot(ctx.time_s))

    def _send(self, ctx: Context, frames: list[CanFrame]) -> None:
        for f in frames:
            ctx.send("wire", codec.encode_frame(f))

    def _on_wire(self, ctx: Context, data: bytes) -> None:
        self._send(ctx, ctx.state.handle_bytes(data, ctx.time_s))

    def _tick(self, ctx: Context) -> None:
        bus: _EmulatedBus = ctx.state
        t_s = ctx.time_s
        frames = bus.advance(t_s)
        if frames:
            self._send(ctx, frames)
        gen = bus.motion_gen
        if gen == bus.reported_gen:
            return  # no rotor moved since the last report
        bus.reported_gen = gen
        pos = [d.actual_steps / s for d, s in zip(bus.drives, self._spu, strict=True)]
        vel = [d.velocity_steps_s / s for d, s in zip(bus.drives, self._spu, strict=True)]
        if bus.reported is not None and bus.reported == (pos, vel):
            return
        bus.reported = (pos, vel)
        position, velocity = _readonly_rows(pos, vel)
        ctx.emit("actuator_position", ActuatorState(t_sample_s=t_s, position=position,
                                                    velocity=velocity))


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
