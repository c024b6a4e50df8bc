"""`ndi_aurora`: an NDI Aurora EM tracker (emulator + driver) as a scenario device.

Scenario table ``[devices.em]``, ``type = "ndi_aurora"``. Outputs ``sensor0`` ..
``sensor{n-1}`` (EmSensorPose, robot base frame).

``link = "memory"`` (simulated time) adds the emulator, fed by the plant state. In real time
name the serial line of a real Aurora or of ``hil serve em-tracker``, e.g.
``link = "serial:///dev/pts/N"`` (the path that command prints), ``"serial:///dev/ttyUSB0"``,
or ``"socket://127.0.0.1:PORT"`` (its ``--tcp``).

After COMM the driver re-times its link with ``Context.link_control("wire", baudrate=...)``
(a no-op on a memory link; `hil.links.serial.SerialLink.control` on a real port).

Disturbances (``[[disturbances]]``): ``kind = "em_out_of_volume"`` or ``"em_unplug"`` with
``start_s``, ``end_s`` and ``port`` (sensor index 0..n_sensors-1, default 0). Out of volume: the
sensor reports port status 0x40 (MISSING unless reply option 0x0800); unplug: the handle goes
unoccupied, and after ``end_s`` the driver re-initialises it (PHSR:02, PINIT, PENA).
"""

from __future__ import annotations

from dataclasses import dataclass

from devices.em_tracker.emulator import AuroraConfig, EmFaults
from devices.em_tracker.nodes import (
    DISTURBANCE_KINDS,
    AuroraDriverNode,
    AuroraEmulatorNode,
    windows_from,
)
from devices.physics.em_field import Distortion, EmNoise, FieldVolume
from hil.device import AssemblyContext, Device, DeviceParams


@dataclass(frozen=True)
class NdiAuroraParams(DeviceParams):
    """Aurora figures (REFERENCE.md): 40 Hz, 0.7 mm RMS position, 0.3 deg RMS orientation.

    ``sensor_offset_mm``: sensor 0 offset from the tip in the tip frame (mm); sensor k sits
    ``8 k`` mm further back along the tip axis. ``base_in_field_mm``: the robot base in the
    field-generator frame. ``volume_*``: the Planar FG cube volume (mm, FG frame).
    ``distortion_gain_mm`` > 0 adds a metal object at ``distortion_centre_mm``.
    """

    rate_hz: float = 40.0
    #: One-way memory-link delay: a 1-sensor BX reply (53 B) takes 4.6 ms at 115200 baud and its
    #: 12-byte command 1 ms; 3 ms is their mean (the real Aurora adds its processing time).
    latency_s: float = 3e-3
    n_sensors: int = 1
    sensor_offset_mm: tuple[float, float, float] = (0.0, 0.0, -5.0)
    base_in_field_mm: tuple[float, float, float] = (0.0, 0.0, -300.0)
    position_rms_mm: float = 0.7
    orientation_rms_deg: float = 0.3
    volume_min_mm: tuple[float, float, float] = (-250.0, -250.0, -550.0)
    volume_max_mm: tuple[float, float, float] = (250.0, 250.0, -50.0)
    volume_edge_mm: float = 20.0
    volume_reach_mm: float = 150.0
    distortion_centre_mm: tuple[float, float, float] = (0.0, 0.0, -200.0)
    distortion_scale_mm: float = 60.0
    distortion_gain_mm: float = 0.0
    distortion_tilt_deg: float = 0.0
    freeze_tag: str = "AURORA Rev 010"
    use_tx: bool = False
    reply_option: int = 0x0801
    baud: int = 115200
    corrupt_reply_probability: float = 0.0
    corrupt_command_probability: float = 0.0
    corrupt_every_n: int = 0
    reply_latency_s: float = 0.0
    reply_jitter_s: float = 0.0

    def __post_init__(self) -> None:
        if not 1 <= self.n_sensors <= 4:
            raise ValueError(f"n_sensors must be 1..4 (an Aurora SCU has 4 tool ports), "
                             f"got {self.n_sensors}")

    def config(self) -> AuroraConfig:
        offsets = tuple((self.sensor_offset_mm[0], self.sensor_offset_mm[1],
                         self.sensor_offset_mm[2] - 8.0 * k) for k in range(self.n_sensors))
        distortion = None
        if self.distortion_gain_mm or self.distortion_tilt_deg:
            distortion = Distortion(self.distortion_centre_mm, self.distortion_scale_mm,
                                    self.distortion_gain_mm, self.distortion_tilt_deg)
        return AuroraConfig(
            n_sensors=self.n_sensors, rate_hz=self.rate_hz, freeze_tag=self.freeze_tag,
            sensor_offsets_mm=offsets, base_in_field_mm=self.base_in_field_mm,
            volume=FieldVolume(self.volume_min_mm, self.volume_max_mm, self.volume_edge_mm,
                               self.volume_reach_mm),
            noise=EmNoise(self.position_rms_mm, self.orientation_rms_deg),
            distortion=distortion)

    def faults(self) -> EmFaults:
        return EmFaults(self.corrupt_reply_probability, self.corrupt_command_probability,
                        self.corrupt_every_n, self.reply_latency_s, self.reply_jitter_s)


class NdiAurora(Device):
    """NDI Aurora 6-DoF EM tracker over the NDI Combined API (BX/TX at 40 Hz)."""

    Params = NdiAuroraParams
    disturbance_kinds = DISTURBANCE_KINDS

    @classmethod
    def add(cls, name: str, params: NdiAuroraParams, ctx: AssemblyContext) -> dict[str, str]:
        driver = AuroraDriverNode(name, params.n_sensors, params.rate_hz, use_tx=params.use_tx,
                                  reply_option=params.reply_option,
                                  baud=params.baud,
                                  base_in_field_mm=params.base_in_field_mm)
        cls.add_pair(params, ctx, driver, lambda emu: AuroraEmulatorNode(
            emu, params.config(), params.faults(), windows_from(ctx.disturbances)))
        return {f"sensor{k}": f"{name}.sensor{k}" for k in range(params.n_sensors)}
