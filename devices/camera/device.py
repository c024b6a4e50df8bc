"""`tip_camera`: the eye-in-hand camera at the robot tip (emulator + driver) as a device.

Scenario table ``[devices.camera]``, ``type = "tip_camera"``; output ``frames`` (CameraFrame,
(H, W, 3) uint8 BGR, ``frame_counter`` and ``t_sample_s`` from the part headers).

``link = "memory"`` (simulated time) adds the emulator, fed by the plant state; the MJPEG bytes
ride the memory link. In real time name the stream of a real camera or of ``hil serve camera``:
``link = "http://127.0.0.1:PORT/stream"`` (the URL that command prints).

Disturbances read from the scenario time line (see `devices.camera.emulator.CameraDisturbance`):
``occlusion`` (start_s, end_s, coverage 0..1, moving), ``darkness`` (start_s, end_s, gain
default 0), ``lighting`` (start_s, end_s, gain default 0.3), ``led`` (start_s, end_s,
intensity, radius_px, period_s).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from devices.camera import codec
from devices.camera.emulator import (
    DISTURBANCE_KINDS,
    CameraConfig,
    CameraEmulator,
    CameraFaults,
    parse_disturbances,
)
from devices.camera.nodes import CameraDriverNode, CameraEmulatorNode
from hil.device import AssemblyContext, Device, DeviceParams
from hil.errors import ParamError


@dataclass(frozen=True)
class TipCameraParams(DeviceParams):
    """Tip camera figures (REFERENCE.md, thesis §6.3.2): OV6930-class endoscopic camera,
    400 × 400 px, 90° diagonal FOV (0.16°/px), 20–30 Hz.

    ``scene``: ``lego`` (feature-rich, 150 mm away), ``liver`` (feature-poor, 30 mm away) or
    ``pattern`` (a random-speckle calibration card, feature-rich at any distance; 30 mm);
    ``scene_distance_mm`` = 0 keeps those thesis distances for a straight robot of
    ``robot_length_mm``. ``noise_std_dn``: sensor noise in 8-bit digital numbers (a typical
    small CMOS figure; the thesis gives none). ``exposure_s``: shutter time (motion blur).
    Fault knobs: ``frame_drop_probability``, ``cut_at_s`` / ``cut_every_s`` +
    ``cut_duration_s`` (stream cut, then reconnect), ``stuck_start_s`` .. ``stuck_end_s``
    (frozen image), ``frame_latency_s`` (capture to wire). ``latency_s`` / ``jitter_s`` /
    ``drop_probability`` are the memory link's (one part = one unit).
    """

    rate_hz: float = 30.0
    latency_s: float = 1e-3  # loopback HTTP delivery of one ~30 kB part
    scene: Literal["lego", "liver", "pattern"] = "lego"
    width_px: int = 400
    height_px: int = 400
    fov_diag_deg: float = 90.0
    jpeg_quality: int = 85
    noise_std_dn: float = 2.0
    exposure_s: float = 1.0 / 60.0
    robot_length_mm: float = 90.0
    scene_distance_mm: float = 0.0
    texture_seed: int = 0
    frame_drop_probability: float = 0.0
    cut_at_s: tuple[float, ...] = ()
    cut_every_s: float = 0.0
    cut_duration_s: float = 0.5
    stuck_start_s: float = -1.0
    stuck_end_s: float = -1.0
    frame_latency_s: float = 0.0

    def __post_init__(self) -> None:
        """Ranges the renderer would otherwise read silently (a negative noise or exposure as
        none, a negative scene distance as the default one)."""
        for name in ("noise_std_dn", "exposure_s", "scene_distance_mm"):
            if not getattr(self, name) >= 0:
                raise ParamError(name, "a value >= 0", getattr(self, name))
        if not self.robot_length_mm > 0:
            raise ParamError("robot_length_mm", "a length > 0 mm", self.robot_length_mm)

    def faults(self) -> CameraFaults:
        return CameraFaults(self.frame_drop_probability, tuple(self.cut_at_s), self.cut_every_s,
                            self.cut_duration_s, self.stuck_start_s, self.stuck_end_s,
                            self.frame_latency_s)

    def config(self, disturbances: dict[str, list[Any]] | None = None) -> CameraConfig:
        return CameraConfig(
            scene=self.scene, rate_hz=self.rate_hz, width_px=self.width_px,
            height_px=self.height_px, fov_diag_deg=self.fov_diag_deg,
            jpeg_quality=self.jpeg_quality, noise_std_dn=self.noise_std_dn,
            exposure_s=self.exposure_s, robot_length_mm=self.robot_length_mm,
            scene_distance_mm=self.scene_distance_mm, texture_seed=self.texture_seed,
            boundary=codec.BOUNDARY, faults=self.faults(),
            disturbances=parse_disturbances(disturbances))


class TipCamera(Device):
    """Tip camera (400×400, 90° diagonal FOV) streaming MJPEG over HTTP."""

    Params = TipCameraParams
    disturbance_kinds = DISTURBANCE_KINDS

    @classmethod
    def add(cls, name: str, params: TipCameraParams, ctx: AssemblyContext) -> dict[str, str]:
        if isinstance(params, dict):  # tolerate a plain table
            params = TipCameraParams(**params)
        config = params.config
        clock = "graph" if params.on_memory_link else "utc"
        cls.add_pair(params, ctx, CameraDriverNode(name, device_clock=clock),
                     lambda emu: CameraEmulatorNode(emu, CameraEmulator(config(ctx.disturbances))))
        return {"frames": f"{name}.frames"}
