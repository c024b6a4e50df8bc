"""The FBG interrogator device: SmartScan emulator + driver, wired into a graph.

Scenario table ``[devices.NAME]`` with ``type = "fbg_interrogator"``. Simulated time:
``link = "memory"``. Real time: ``link = "udp://127.0.0.1:30002"`` (the SmartScan host data
port; add ``?remote=127.0.0.1:30070`` so the start-up configuration can reach the
interrogator's maintenance port before the first datagram arrives) with ``hil serve fbg`` or a
real SmartScan on the far side.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

from devices.fbg import codec
from devices.fbg.driver import FbgDriver
from devices.fbg.emulator import FbgEmulatorConfig, FbgFaults, scan_interval_us
from devices.fbg.nodes import FbgDriverNode, FbgEmulatorNode
from devices.physics.fiber import AS_BUILT, MultiCoreTolerances, make_fiber
from hil.device import AssemblyContext, Device, DeviceParams
from hil.links.memory import MemoryLinkParams

REALTIME_LINK = f"udp://127.0.0.1:{codec.DATA_PORT}"


@dataclass(frozen=True)
class FbgParams(DeviceParams):
    """FBG interrogator parameters (defaults from the device table in REFERENCE.md).

    rate_hz: scan rate (commercial units 1-5 kHz; max 5000); scans_per_datagram: 0 = the most
    that fit in 1464 bytes (44 for 1x16, 11 for 4x16); fiber: "helical_16" (soft robot) or
    "multicore_3x21" (catheter); noise_pm: 1 pm RMS; temperature in °C and °C/s;
    tx_every_n_scans: continuous TX rate; drop/duplicate/reorder probabilities per datagram,
    stuck_channel (-1 none) from stuck_after_s. ``drop_probability`` is applied by the emulator
    (the frame counter shows the gap); the in-memory link itself does not drop.

    The multi-core fiber is one as-built fiber in its catheter channel, drawn from the
    tolerances below with ``fiber_seed`` (the helical fiber ignores them). The defaults are
    `devices.physics.fiber.AS_BUILT` (sources there); all 0 gives the datasheet fiber exactly.
    ``fiber_seed`` is the fiber's identity, not the run's seed: a calibration run and a
    measurement run with different run seeds see the same fiber, as in the lab.
    """

    rate_hz: float = 1000.0
    link: str = "memory"
    scans_per_datagram: int = 0
    fiber: Literal["helical_16", "multicore_3x21"] = "helical_16"
    noise_pm: float = 1.0
    temperature_offset_c: float = 0.0
    temperature_drift_c_per_s: float = 0.0
    tx_every_n_scans: int = 1
    duplicate_probability: float = 0.0
    reorder_probability: float = 0.0
    stuck_channel: int = -1
    stuck_after_s: float = 0.0
    configure_on_start: bool = True
    fiber_seed: int = 1
    """Which as-built multi-core fiber (its "serial number"); the run seed only draws noise."""
    core_radius_std_um: float = AS_BUILT.core_radius_std_um
    """Core distance from the fiber axis, 1 sigma (µm): MCF datasheets, 35 ± 1 µm pitch."""
    core_angle_std_deg: float = AS_BUILT.core_angle_std_deg
    """Core angle from its 120° slot, 1 sigma (deg): MCF datasheets, ~±1°."""
    grating_position_std_mm: float = AS_BUILT.grating_position_std_mm
    """Grating centre along the fiber, 1 sigma (mm): draw-tower grating placement ~±0.1 mm."""
    grating_spacing_rel_std: float = AS_BUILT.grating_spacing_rel_std
    """Scale error of the grating pitch, 1 sigma: the 0.5 % datasheet spacing tolerance."""
    fiber_base_roll_range_deg: float = AS_BUILT.base_roll_range_deg
    """Roll of the fiber at the section base, uniform ±range (deg): fed by hand, unkeyed."""
    fiber_twist_std_deg_per_mm: float = AS_BUILT.twist_std_deg_per_mm
    """Twist along the section, 1 sigma (deg/mm): ~3° over 63 mm (§5.7.3, "no significant")."""
    fiber_roll_per_bend_std: float = AS_BUILT.roll_per_bend_std
    """Roll per accumulated bend, 1 sigma (deg per rad of bend): assumption, ~2° at 105°."""
    channel_play_mm: float = AS_BUILT.channel_play_mm
    """Radial play in the water channel (mm): (Ø1 mm channel - Ø0.2 mm fiber) / 2, §5.5.1."""
    channel_offset_mm: float = AS_BUILT.channel_offset_mm
    """Channel axis from the catheter's neutral axis (mm): assumed lumen eccentricity."""
    fiber_axial_bond: float = AS_BUILT.axial_bond
    """0 = fiber slides in its channel (fixed only at the entrance, §5.5.1), 1 = bonded."""
    strain_transfer_std: float = AS_BUILT.strain_transfer_std
    """Per-grating strain transfer spread (eta = 1 - std |N|): 0, the cores are in the glass."""

    def fiber_tolerances(self) -> MultiCoreTolerances:
        """The as-built tolerances of the multi-core fiber from this table's fields."""
        return MultiCoreTolerances(
            core_radius_std_um=self.core_radius_std_um,
            core_angle_std_deg=self.core_angle_std_deg,
            grating_position_std_mm=self.grating_position_std_mm,
            grating_spacing_rel_std=self.grating_spacing_rel_std,
            base_roll_range_deg=self.fiber_base_roll_range_deg,
            twist_std_deg_per_mm=self.fiber_twist_std_deg_per_mm,
            roll_per_bend_std=self.fiber_roll_per_bend_std,
            channel_play_mm=self.channel_play_mm, channel_offset_mm=self.channel_offset_mm,
            axial_bond=self.fiber_axial_bond, strain_transfer_std=self.strain_transfer_std)

    def __post_init__(self) -> None:
        self.emulator_config()  # validates every field with a clear message

    def emulator_config(self) -> FbgEmulatorConfig:
        faults = FbgFaults(self.drop_probability, self.duplicate_probability,
                           self.reorder_probability, self.stuck_channel, self.stuck_after_s)
        return FbgEmulatorConfig(
            fiber=self.fiber, scan_interval_us=scan_interval_us(self.rate_hz),
            scans_per_datagram=self.scans_per_datagram, tx_every_n_scans=self.tx_every_n_scans,
            noise_pm=self.noise_pm, temperature_offset_c=self.temperature_offset_c,
            temperature_drift_c_per_s=self.temperature_drift_c_per_s, faults=faults,
            fiber_tolerances=self.fiber_tolerances(), fiber_seed=self.fiber_seed)

    def configure_bytes(self) -> bytes:
        """The maintenance message the driver sends at start: format, TX rate, scan rate, on."""
        fiber = make_fiber(self.fiber)
        return FbgDriver.configure(self.rate_hz, self.tx_every_n_scans, fiber.channels,
                                   fiber.gratings_per_channel)

    def wire_params(self) -> MemoryLinkParams:
        """In-memory link: latency and jitter as UDP (may reorder), no link-level drops."""
        return dataclasses.replace(self.memory_link_params(ordered=False), drop_probability=0.0)


class FbgInterrogator(Device):
    """FBG interrogator (Smart Fibres SmartScan UDP peak stream) with its driver."""

    Params = FbgParams

    @classmethod
    def add(cls, name: str, params: Any, ctx: AssemblyContext) -> dict[str, str]:
        p: FbgParams = params
        driver = FbgDriverNode(name, device_clock="graph" if p.on_memory_link else "utc",
                               configure=p.configure_bytes() if p.configure_on_start else None)
        cls.add_pair(p, ctx, driver, lambda emu: FbgEmulatorNode(emu, p.emulator_config()),
                     p.wire_params())
        return {"peaks": f"{name}.peaks"}
