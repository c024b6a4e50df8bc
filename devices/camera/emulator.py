"""Tip-camera emulator: renders the scene at the tip pose and speaks MJPEG over HTTP.

Pure logic driven by explicit time (no threads, no sockets): `CameraEmulator.capture` takes the
time, the tip pose and an rng, mutates an `EmulatorState` and returns a `Capture` (the part
bytes, or why there are none). The graph node sends the bytes on a memory link; ``serve.py``
writes them to HTTP clients.

Fault knobs (`CameraFaults`): dropped frames (captured, counter advances, never sent), stream
cuts (connection closed; after ``cut_duration_s`` a new connection starts with a fresh response
head), a stuck frame (the same JPEG repeats while counter and time advance) and a fixed
capture-to-wire latency.

Scenario disturbances (`CameraDisturbance`, read from ``ctx.disturbances`` by `parse_disturbances`):
``occlusion`` (coverage, moving), ``darkness`` / ``lighting`` (gain) and ``led`` (intensity,
radius_px, period_s), each active for ``start_s <= t < end_s``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from devices.camera import codec
from devices.physics.camera_scene import (
    CameraModel,
    CameraScene,
    Conditions,
    LedSpot,
    Occluder,
    Pose,
)

#: Parameters each kind takes besides start_s / end_s, with their defaults.
KIND_FIELDS: dict[str, dict[str, Any]] = {
    "occlusion": {"coverage": 1.0, "moving": False, "period_s": 4.0},
    "darkness": {"gain": 0.0},
    "lighting": {"gain": 0.3},
    "led": {"intensity": 1.5, "radius_px": 30.0, "period_s": 4.0},
}
DISTURBANCE_KINDS = tuple(KIND_FIELDS)


@dataclass(frozen=True)
class CameraFaults:
    """Fault knobs of the emulated camera (all off by default)."""

    drop_probability: float = 0.0
    """Probability that a captured frame is never sent (the counter still advances)."""
    cut_at_s: tuple[float, ...] = ()
    """Times (s) at which the stream is cut (connection closed)."""
    cut_every_s: float = 0.0
    """Also cut the stream every this many seconds (0 = never)."""
    cut_duration_s: float = 0.5
    """Outage after a cut (s): no frames are sent, then a new connection starts."""
    stuck_start_s: float = -1.0
    """Start of a stuck-image interval (s); negative = never."""
    stuck_end_s: float = -1.0
    """End of the stuck-image interval (s)."""
    latency_s: float = 0.0
    """Capture-to-wire delay (s): readout + compression, added after the sample time."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "cut_at_s", tuple(sorted(float(t) for t in self.cut_at_s)))
        if not 0.0 <= self.drop_probability <= 1.0:
            raise ValueError(f"drop_probability must be in [0, 1], got {self.drop_probability}")
        if self.cut_every_s < 0 or self.cut_duration_s < 0 or self.latency_s < 0:
            raise ValueError("cut_every_s, cut_duration_s and latency_s must be >= 0")

    def cuts_between(self, t0_s: float, t1_s: float) -> list[float]:
        """Cut times in (t0_s, t1_s]."""
        cuts = [t for t in self.cut_at_s if t0_s < t <= t1_s]
        if self.cut_every_s > 0:
            k = math.floor(t0_s / self.cut_every_s) + 1 if t0_s >= 0 else 1
            while k * self.cut_every_s <= t1_s:
                cuts.append(k * self.cut_every_s)
                k += 1
        return sorted(cuts)

    def stuck(self, t_s: float) -> bool:
        return 0.0 <= self.stuck_start_s <= t_s < self.stuck_end_s


@dataclass(frozen=True)
class CameraDisturbance:
    """One scenario disturbance that changes the images, active for start_s <= t < end_s.

    Fields read from the scenario entry (`parse_disturbances`: a table, or a scenario
    ``Disturbance`` with the kind's fields in its ``params``; missing ones take the defaults,
    unknown ones are an error): ``start_s`` (0), ``end_s`` (inf), and per kind
    occlusion: ``coverage`` (0..1, default 1), ``moving`` (bool, default false),
    ``period_s`` (motion period, default 4); darkness: ``gain`` (default 0 = absolute
    darkness); lighting: ``gain`` (default 0.3, dim light); led: ``intensity`` (default 1.5),
    ``radius_px`` (default 30), ``period_s`` (time for the spot to circle the view, default 4).
    """

    kind: str
    start_s: float = 0.0
    end_s: float = math.inf
    coverage: float = 1.0
    moving: bool = False
    gain: float = 1.0
    intensity: float = 1.5
    radius_px: float = 30.0
    period_s: float = 4.0

    def active(self, t_s: float) -> bool:
        return self.start_s <= t_s < self.end_s


def _fields(entry: Any, known: Mapping[str, Any]) -> dict[str, Any]:
    """An entry's keys: a table, or an object with ``start_s`` / ``end_s`` (and the kind's
    fields) as attributes and the others in ``params`` (`hil.scenario.model.Disturbance`)."""
    if isinstance(entry, Mapping):
        return dict(entry)
    out = {k: getattr(entry, k) for k in ("start_s", "end_s", *known) if hasattr(entry, k)}
    out.update(getattr(entry, "params", None) or {})
    return out


def parse_disturbances(table: Mapping[str, Iterable[Any]] | None) -> tuple[CameraDisturbance, ...]:
    """Pick the camera kinds out of a scenario's disturbances (kind -> entries), defensively.

    Unknown kinds are ignored (they are for other components); an unknown or bad field raises
    ValueError naming the kind, the entry and the field.
    """
    out: list[CameraDisturbance] = []
    for kind, entries in (table or {}).items():
        if kind not in DISTURBANCE_KINDS:
            continue
        known = KIND_FIELDS[kind]
        for i, e in enumerate(entries or ()):
            where = f"disturbance {kind}[{i}]"
            fields = _fields(e, known)
            fields.pop("kind", None)
            unknown = sorted(set(fields) - set(known) - {"start_s", "end_s"})
            if unknown:
                raise ValueError(f"{where}: unknown parameter {unknown[0]!r}; known: start_s, "
                                 f"end_s, {', '.join(known)}")
            values = dict(known) | fields
            moving = values.get("moving", False)
            if not isinstance(moving, bool):
                raise ValueError(f"{where}: moving must be true or false, got {moving!r}")
            flags = [k for k, v in values.items() if k != "moving" and isinstance(v, bool)]
            if flags:
                raise ValueError(f"{where}: {flags[0]} must be a number, got {values[flags[0]]}")
            try:
                d = CameraDisturbance(
                    kind=kind, start_s=float(values.get("start_s", 0.0)),
                    end_s=float(values.get("end_s", math.inf)), moving=moving,
                    **{k: float(v) for k, v in values.items()
                       if k in known and k != "moving"})
            except (TypeError, ValueError) as exc:
                raise ValueError(f"{where}: {exc}") from None
            if not 0.0 <= d.coverage <= 1.0:
                raise ValueError(f"{where}: coverage must be in [0, 1], got {d.coverage}")
            if d.gain < 0 or d.period_s <= 0:
                raise ValueError(f"{where}: gain must be >= 0 and period_s > 0")
            out.append(d)
    return tuple(out)


@dataclass(frozen=True)
class CameraConfig:
    """What the emulator renders and how it encodes it."""

    scene: str = "lego"
    rate_hz: float = 30.0
    width_px: int = 400
    height_px: int = 400
    fov_diag_deg: float = 90.0
    jpeg_quality: int = 85
    noise_std_dn: float = 2.0
    exposure_s: float = 1.0 / 60.0
    robot_length_mm: float = 90.0
    scene_distance_mm: float = 0.0
    """Camera-to-scene distance for a straight robot (mm); 0 = the thesis figure per scene."""
    texture_seed: int = 0
    boundary: str = codec.BOUNDARY
    faults: CameraFaults = field(default_factory=CameraFaults)
    disturbances: tuple[CameraDisturbance, ...] = ()

    def __post_init__(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.rate_hz}")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality must be in 1..100, got {self.jpeg_quality}")


@dataclass
class EmulatorState:
    """Mutable run-time state of one emulated camera."""

    counter: int = 0
    last_t_s: float = -math.inf
    previous: Pose | None = None
    last_jpeg: bytes | None = None
    connected: bool = False
    down_until_s: float = -math.inf
    connections: int = 0
    sent: int = 0
    dropped: int = 0
    cuts: int = 0


@dataclass(frozen=True)
class Capture:
    """One captured frame: ``part`` bytes to send, or None (dropped / stream down).

    ``new_connection``: a connection starts with this part (send the response head first);
    ``cut``: the stream was cut since the previous capture.
    """

    counter: int
    t_sample_s: float
    part: bytes | None
    new_connection: bool = False
    cut: bool = False
    down: bool = False


class CameraEmulator:
    """Renders frames with `CameraScene` and wraps them in MJPEG parts."""

    def __init__(self, config: CameraConfig) -> None:
        self.config = config
        self.camera = CameraModel(config.width_px, config.height_px, config.fov_diag_deg)
        plane = (None if config.scene_distance_mm <= 0
                 else config.robot_length_mm + config.scene_distance_mm)
        self.scene = CameraScene(config.scene, self.camera, robot_length_mm=config.robot_length_mm,
                                 plane_z_mm=plane, texture_seed=config.texture_seed)
        self.scene.prepare(config.noise_std_dn)  # tables now: the first frames are on time

    def initial_state(self) -> EmulatorState:
        return EmulatorState()

    def conditions(self, t_s: float) -> Conditions:
        """Imaging conditions at time t_s from the configured disturbances."""
        cfg = self.config
        gain = 1.0
        led: LedSpot | None = None
        occ: Occluder | None = None
        w, h = cfg.width_px, cfg.height_px
        for d in cfg.disturbances:
            if not d.active(t_s):
                continue
            if d.kind in ("darkness", "lighting"):
                gain *= d.gain
            elif d.kind == "led":
                a = 2 * math.pi * (t_s - d.start_s) / d.period_s
                led = LedSpot((w / 2 + 0.3 * w * math.cos(a), h / 2 + 0.3 * h * math.sin(a)),
                              d.radius_px, d.intensity)
            elif d.kind == "occlusion":
                a = 2 * math.pi * (t_s - d.start_s) / d.period_s if d.moving else 0.0
                occ = Occluder(d.coverage, angle_rad=0.6 * math.sin(a), phase=2 * a)
        return Conditions(gain=gain, led=led, occluder=occ, noise_std_dn=cfg.noise_std_dn,
                          exposure_fraction=min(cfg.exposure_s * cfg.rate_hz, 1.0))

    def render(self, state: EmulatorState, t_s: float, position_mm: ArrayLike,
               rotation: ArrayLike, rng: np.random.Generator) -> bytes:
        """Render and JPEG-encode one frame (updates the previous pose for motion blur)."""
        img = self.scene.render(position_mm, rotation, self.conditions(t_s), rng, state.previous)
        state.previous = Pose(np.array(position_mm, float), np.array(rotation, float))
        return codec.encode_jpeg(img, self.config.jpeg_quality)

    def capture(self, state: EmulatorState, t_s: float, position_mm: ArrayLike,
                rotation: ArrayLike, rng: np.random.Generator,
                stamp_s: float | None = None, render: bool = True) -> Capture:
        """Capture the frame at time t_s (s). ``stamp_s`` goes into X-Timestamp (default t_s).

        ``render=False`` (a server with no client) advances the counter and the fault clock
        without rendering; no part is produced.
        """
        faults = self.config.faults
        counter = state.counter
        state.counter += 1
        stamp = t_s if stamp_s is None else stamp_s
        cut = False
        for t_cut in faults.cuts_between(state.last_t_s, t_s):
            cut = True
            state.cuts += 1
            state.connected = False
            state.down_until_s = max(state.down_until_s, t_cut + faults.cut_duration_s)
        state.last_t_s = t_s
        if not render:
            state.previous = None  # no motion blur across the gap
            return Capture(counter, stamp, None, cut=cut, down=t_s < state.down_until_s)
        if faults.stuck(t_s) and state.last_jpeg is not None:
            jpeg = state.last_jpeg
        else:
            jpeg = self.render(state, t_s, position_mm, rotation, rng)
            state.last_jpeg = jpeg
        if t_s < state.down_until_s:
            return Capture(counter, stamp, None, cut=cut, down=True)
        if faults.drop_probability > 0 and rng.random() < faults.drop_probability:
            state.dropped += 1
            return Capture(counter, stamp, None, cut=cut)
        new_connection = not state.connected
        if new_connection:
            state.connected = True
            state.connections += 1
        state.sent += 1
        part = codec.encode_part(jpeg, counter, stamp, self.config.boundary)
        return Capture(counter, stamp, part, new_connection=new_connection, cut=cut)
