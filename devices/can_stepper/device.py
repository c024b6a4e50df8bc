"""`Cia402Drives`: the stepper drives (CiA 402 over CAN) as a scenario device.

``[devices.NAME] type = "cia402_drives"``. One drive per plant actuator (node ids 1..N):
three syringe steppers on the pneumatic robot; bend knob, rotation and insertion on the
catheter. ``link = "memory"`` adds the drives' emulator and joins it to the driver in memory;
``link = "socketcand://127.0.0.1:PORT/can0"`` (or ``virtual://CH``) binds the driver to a real
bus where ``hil serve stepper`` or real drives answer.

Outputs returned by `add`: ``state`` (``NAME.state``, ActuatorState measured from the TPDOs)
and, with the memory link, the rotor positions the plant must follow: ``actuator_track``
(``NAME_emulator.actuator_track``, sampled: the lazy drives) or, with ``plant_stepping =
"eager"``, ``actuators`` (``NAME_emulator.actuator_position``, one message per motion tick:
the drives ticked as a fixed-step simulator would). The controller feeds the input ``NAME.command``
(ActuatorCommand); the lead wires both.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

from devices.can_stepper.driver import MasterConfig
from devices.can_stepper.emulator import EmulatorFaults
from devices.can_stepper.nodes import Cia402DriverNode, DrivesEmulatorNode
from hil.device import AssemblyContext, Device, DeviceParams
from hil.errors import HilError, ParamError

#: Ranges of the CiA 301 / 402 objects the master writes (UNSIGNED16, UNSIGNED32).
U16_MAX = 0xFFFF
U32_MAX = 0xFFFF_FFFF


@dataclass(frozen=True)
class Cia402Params(DeviceParams):
    """Drive bus parameters. Positions in steps; ``steps_per_unit`` converts plant units.

    Defaults: SYNC / control cycle 100 Hz; profile velocity and acceleration 500 steps/s and
    500 steps/s^2 (Nanotec C5-E-2-09 EDS defaults of 0x6081 / 0x6083); heartbeat 100 ms.
    """

    rate_hz: float = 100.0
    nodes: int = 0  # 0 = one drive per plant actuator
    steps_per_unit: float | tuple[float, ...] = 1.0
    profile_velocity_steps_s: int = 500
    profile_acceleration_steps_s2: int = 500
    heartbeat_ms: int = 100
    heartbeat_timeout_s: float = 0.3
    fault_reset_after_s: float | None = None
    tick_s: float = 1e-3
    # fault knobs of the emulated drives (memory link only)
    load_fraction: float | tuple[float, ...] = 0.0
    silent_after_s: float | None = None
    tpdo_drop_probability: float = 0.0
    stuck_position_after_s: float | None = None

    def __post_init__(self) -> None:
        """Values the master writes by SDO must fit their CiA objects (an overflow was a
        traceback at start-up); a zero profile would never move the drives."""
        if not 0 <= self.nodes <= 127:
            raise ParamError("nodes", "1..127 drives (or 0 = one per plant actuator)", self.nodes)
        for name in ("profile_velocity_steps_s", "profile_acceleration_steps_s2"):
            if not 0 < getattr(self, name) <= U32_MAX:  # 0x6081 / 0x6083-0x6084, UNSIGNED32
                raise ParamError(name, f"an integer in 1..{U32_MAX}", getattr(self, name))
        if not 0 <= self.heartbeat_ms <= U16_MAX:  # 0x1017, UNSIGNED16; 0 = no heartbeat
            raise ParamError("heartbeat_ms", f"a period in 0..{U16_MAX} ms (0 = off)",
                             self.heartbeat_ms)
        if not self.heartbeat_timeout_s > 0:
            raise ParamError("heartbeat_timeout_s", "a time > 0 s", self.heartbeat_timeout_s)
        loads = self.load_fraction if isinstance(self.load_fraction, tuple) \
            else (self.load_fraction,)
        if any(v < 0 for v in loads):
            raise ParamError("load_fraction", "load torque / holding torque >= 0 (>= 1 stalls)",
                             self.load_fraction)


class Cia402Drives(Device):
    """CiA 402 profile-position stepper drives on CAN (canopen master + drive emulators)."""

    Params: ClassVar[type[DeviceParams]] = Cia402Params
    role: ClassVar[str] = "actuator"

    @classmethod
    def add(cls, name: str, params: Cia402Params, ctx: AssemblyContext) -> dict[str, str]:
        n = params.nodes or len(ctx.plant_actuators)
        if not 1 <= n <= 127:
            raise HilError(f"device {name!r}: nodes must be 1..127 (or 0 = one per plant "
                           f"actuator), got {n}")
        scale = params.steps_per_unit
        steps = tuple(float(s) for s in scale) if isinstance(scale, list | tuple) \
            else (float(scale),) * n
        if len(steps) != n:
            raise HilError(f"device {name!r}: steps_per_unit needs {n} values, got {len(steps)}")
        config = MasterConfig(
            node_ids=tuple(range(1, n + 1)), steps_per_unit=steps,
            profile_velocity_steps_s=params.profile_velocity_steps_s,
            profile_acceleration_steps_s2=params.profile_acceleration_steps_s2,
            heartbeat_ms=params.heartbeat_ms, heartbeat_timeout_s=params.heartbeat_timeout_s,
            fault_reset_after_s=params.fault_reset_after_s)

        lazy = ctx.plant_stepping != "eager"  # eager: the drives ticked every tick_s too

        def emulator(emu: str) -> DrivesEmulatorNode:
            load = params.load_fraction
            faults = EmulatorFaults(
                load_fraction=tuple(load) if isinstance(load, list | tuple) else float(load),
                silent_after_s=params.silent_after_s,
                tpdo_drop_probability=params.tpdo_drop_probability,
                stuck_position_after_s=params.stuck_position_after_s)
            return DrivesEmulatorNode(emu, n, steps, faults, params.tick_s, lazy=lazy)

        emu = cls.add_pair(params, ctx, Cia402DriverNode(name, config, params.rate_hz), emulator)
        outputs = {"state": f"{name}.state", "command": f"{name}.command"}
        if emu is not None:
            if lazy:
                outputs["actuator_track"] = f"{emu}.actuator_track"
            else:
                outputs["actuators"] = f"{emu}.actuator_position"
        return outputs
