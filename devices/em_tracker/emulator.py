"""The Aurora as a state machine: Combined API commands in, replies out (pure, explicit time).

`AuroraEmulator.receive(data, t_s)` takes bytes from the host in any chunking and returns the
replies (`Output`: bytes, an optional new baud rate for the transport, the reply delay). The
sensor readings come from `devices.physics.em_field`; `sample_tip` / `sample_fg` store one
measured frame per 1/rate_hz (frame number = floor(t_s * rate_hz), counted from power-up).

Modes: power-up -> INIT (setup) -> TSTART (tracking) -> TSTOP (setup). Port handles 0x0A,
0x0B, ... (one per plugged sensor) go occupied -> PINIT (initialised) -> PENA (enabled). PINIT /
PENA / PHSR / PHINF are accepted in tracking mode too, so a replugged sensor can be brought
back without stopping tracking [unsure: Aurora API guide not at hand].

Error replies: ERROR01 unknown command, 02 too long, 04 bad CRC, 07 wrong parameter count,
08 unknown handle, 09 bad priority, 0C wrong mode (BX/TX outside tracking, TSTART twice),
0D no tool (PINIT of an unplugged handle), 0E not initialised (PENA before PINIT), 10 system
not initialised (before INIT), 23 parameter out of range (reply options other than 0x0001 /
0x0800, bad VER/BEEP/COMM/PHSR values).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from devices.em_tracker import codec
from devices.em_tracker.codec import (
    Command,
    HandleData,
    NdiCommandError,
    TrackingReply,
    error_reply,
    text_reply,
)
from devices.physics import em_field
from devices.physics.em_field import (
    Distortion,
    EmMeasurement,
    EmNoise,
    FieldVolume,
    VolumeZone,
)

Pose = tuple[np.ndarray, np.ndarray]  # position (3,) mm, rotation (3, 3)


@dataclass(frozen=True)
class EmFaults:
    """Fault knobs of the emulated Aurora and its serial line.

    * ``corrupt_reply_probability``: a reply's CRC is wrong (line noise device -> host);
    * ``corrupt_command_probability``: one bit of a received command byte is flipped (line
      noise host -> device; the ':' separator is spared so that the colon form stays
      recognisable), so a colon-form command fails its CRC and is answered ERROR04;
    * ``corrupt_every_n``: deterministic: every n-th reply gets a bad CRC (0 = off);
    * ``latency_s`` / ``jitter_s``: reply delay (uniform jitter) applied by the transport.
    """

    corrupt_reply_probability: float = 0.0
    corrupt_command_probability: float = 0.0
    corrupt_every_n: int = 0
    latency_s: float = 0.0
    jitter_s: float = 0.0


@dataclass(frozen=True)
class AuroraConfig:
    """What the emulated system has: sensors, rate, identity strings, field physics.

    ``sensor_offsets_mm``: per sensor, its offset from the tip in the tip frame (mm);
    ``base_in_field_mm``: the robot base origin in the FG frame (mm), base axes = FG axes.
    """

    n_sensors: int = 1
    rate_hz: float = 40.0
    freeze_tag: str = "AURORA Rev 010"
    serial_number: str = "P6-00172"
    first_handle: int = 0x0A
    sensor_offsets_mm: tuple[tuple[float, float, float], ...] = ()
    base_in_field_mm: tuple[float, float, float] = (0.0, 0.0, -300.0)
    volume: FieldVolume = field(default_factory=FieldVolume)
    noise: EmNoise = field(default_factory=EmNoise)
    distortion: Distortion | None = None

    def offset(self, k: int) -> tuple[float, float, float]:
        if k < len(self.sensor_offsets_mm):
            return self.sensor_offsets_mm[k]
        return (0.0, 0.0, -5.0 - 8.0 * k)


@dataclass(frozen=True)
class Output:
    """Bytes to write back, a baud change to apply after writing them, and their delay (s)."""

    data: bytes
    new_baud: int | None = None
    delay_s: float = 0.0


@dataclass
class Port:
    """One sensor port and its handle state."""

    handle: int
    plugged: bool = True
    initialised: bool = False
    enabled: bool = False
    priority: str = "D"
    was_enabled: bool = False  # enabled before an unplug: still listed in BX/TX as unoccupied
    forced_out: bool = False
    reading: EmMeasurement | None = None


@dataclass
class EmStats:
    """Counters of what the emulator saw."""

    commands: int = 0
    error_replies: int = 0
    bad_crc_commands: int = 0
    corrupted_replies: int = 0
    tracking_replies: int = 0


class AuroraEmulator:
    """One Aurora connected to one host line."""

    def __init__(self, config: AuroraConfig, faults: EmFaults, rng: np.random.Generator,
                 pose_source: Callable[[float], Sequence[Pose]] | None = None) -> None:
        if not 1 <= config.n_sensors <= 4:
            raise ValueError(f"n_sensors must be 1..4, got {config.n_sensors}")
        self.config = config
        self.faults = faults
        self.rng = rng
        self.pose_source = pose_source
        self.ports = [Port(config.first_handle + k) for k in range(config.n_sensors)]
        self.stats = EmStats()
        self._buffer = bytearray()
        self._reply_count = 0
        self._corrupt_pending = 0
        self._last_frame = -1
        self.reset()

    # -- state -----------------------------------------------------------------------------
    def reset(self) -> None:
        """Power-up / break / RESET: 9600 baud, not initialised, handles uninitialised."""
        self.baud = 9600
        self.initialised = False
        self.tracking = False
        for p in self.ports:
            p.initialised = p.enabled = p.was_enabled = False

    def frame_number(self, t_s: float) -> int:
        return int(math.floor(t_s * self.config.rate_hz + 1e-9))

    def port(self, handle: int) -> Port | None:
        return next((p for p in self.ports if p.handle == handle), None)

    # -- fault controls (for nodes, serve and tests) ---------------------------------------
    def unplug(self, index: int) -> None:
        """Pull sensor ``index`` out of its port: the handle becomes unoccupied."""
        p = self.ports[index]
        if p.plugged:
            p.was_enabled = p.enabled or p.was_enabled
            p.plugged = p.initialised = p.enabled = False

    def replug(self, index: int) -> None:
        """Plug sensor ``index`` back: occupied, to be PINIT/PENA'd again by the host."""
        p = self.ports[index]
        if not p.plugged:
            p.plugged = True

    def set_out_of_volume(self, index: int, out: bool) -> None:
        """Force sensor ``index`` into the out-of-volume zone (disturbance)."""
        self.ports[index].forced_out = out

    def corrupt_next_replies(self, n: int = 1) -> None:
        """On demand: the next ``n`` replies carry a wrong CRC."""
        self._corrupt_pending += n

    # -- physics ---------------------------------------------------------------------------
    def sample_fg(self, t_s: float, poses: Sequence[Pose]) -> None:
        """Measure every sensor at its true FG-frame pose for the frame at ``t_s``."""
        c = self.config
        self._last_frame = self.frame_number(t_s)
        for p, (pos, rot) in zip(self.ports, poses, strict=False):
            p.reading = em_field.measure(pos, rot, self.rng, c.volume, c.noise, c.distortion)

    def sample_tip(self, t_s: float, tip_position_mm: np.ndarray, tip_rotation: np.ndarray) -> None:
        """Measure every sensor from the robot tip pose (robot base frame)."""
        c = self.config
        poses = [em_field.sensor_pose_fg(tip_position_mm, tip_rotation, c.offset(k),
                                         c.base_in_field_mm) for k in range(len(self.ports))]
        self.sample_fg(t_s, poses)

    def _ensure_frame(self, t_s: float) -> None:
        frame = self.frame_number(t_s)
        if self.pose_source is not None and frame != self._last_frame:
            t_frame = frame / self.config.rate_hz
            self.sample_fg(t_frame, self.pose_source(t_frame))

    # -- bytes in, replies out -------------------------------------------------------------
    def receive(self, data: bytes, t_s: float) -> list[Output]:
        """Feed received bytes; return one Output per complete command (CR-terminated)."""
        self._buffer += data
        outputs = []
        while True:
            end = self._buffer.find(b"\r")
            if end < 0:
                if len(self._buffer) > codec.MAX_COMMAND_BYTES:
                    self._buffer.clear()
                    outputs.append(self._finish(error_reply(codec.ERR_TOO_LONG), None))
                break
            line = bytes(self._buffer[:end])
            del self._buffer[: end + 1]
            line = line.lstrip(b"\n\x00")  # a stray LF/NUL before a command is line noise
            if not line:
                continue
            outputs.append(self.handle_line(line, t_s))
        return outputs

    def handle_line(self, line: bytes, t_s: float) -> Output:
        """Answer one command line (without CR)."""
        f = self.faults
        self.stats.commands += 1
        if f.corrupt_command_probability > 0 and self.rng.random() < f.corrupt_command_probability:
            i = int(self.rng.integers(0, len(line)))  # flip one bit, sparing the ':' separator
            if line[i:i + 1] != b":":
                line = line[:i] + bytes([line[i] ^ 0x01]) + line[i + 1:]
        new_baud: int | None = None
        try:
            cmd = codec.parse_command(line)
            reply, new_baud = self._dispatch(cmd, t_s)
        except NdiCommandError as exc:
            if exc.code == codec.ERR_BAD_CRC:
                self.stats.bad_crc_commands += 1
            self.stats.error_replies += 1
            reply = error_reply(exc.code)
        return self._finish(reply, new_baud)

    def _finish(self, reply: bytes, new_baud: int | None) -> Output:
        f = self.faults
        self._reply_count += 1
        corrupt = False
        if self._corrupt_pending > 0:
            self._corrupt_pending -= 1
            corrupt = True
        elif f.corrupt_every_n > 0 and self._reply_count % f.corrupt_every_n == 0 or \
                f.corrupt_reply_probability > 0 and self.rng.random() < f.corrupt_reply_probability:
            corrupt = True
        if corrupt:
            reply = corrupt_crc(reply)
            self.stats.corrupted_replies += 1
        delay = f.latency_s + (float(self.rng.uniform(0.0, f.jitter_s)) if f.jitter_s > 0 else 0.0)
        return Output(reply, new_baud, delay)

    # -- commands --------------------------------------------------------------------------
    def _dispatch(self, cmd: Command, t_s: float) -> tuple[bytes, int | None]:
        handler = _HANDLERS.get(cmd.name)
        if handler is None:
            raise NdiCommandError(codec.ERR_INVALID_COMMAND, f"unknown command {cmd.name}")
        if cmd.name in _NEED_INIT and not self.initialised:
            raise NdiCommandError(codec.ERR_SYSTEM_NOT_INITIALISED, f"{cmd.name} before INIT")
        result = handler(self, cmd.args, t_s)
        if isinstance(result, tuple):
            return result
        return result, None

    def _init(self, args: str, t_s: float) -> bytes:
        self.initialised = True
        self.tracking = False
        return text_reply("OKAY")

    def _reset(self, args: str, t_s: float) -> tuple[bytes, int | None]:
        changed = self.baud != 9600
        self.reset()
        return text_reply("RESET"), (9600 if changed else None)

    def _comm(self, args: str, t_s: float) -> tuple[bytes, int | None]:
        a = args.upper()
        if len(a) != 5:
            raise NdiCommandError(codec.ERR_PARAM_COUNT, f"COMM needs 5 characters, got {args!r}")
        if a[0] not in codec.COMM_BAUD or a[1] not in "01" or a[2] not in "012" \
                or a[3] not in "01" or a[4] not in "01":
            raise NdiCommandError(codec.ERR_COMM_PARAMS, f"COMM {args!r}")
        new = codec.COMM_BAUD[a[0]]
        self.baud = new
        return text_reply("OKAY"), new

    def _ver(self, args: str, t_s: float) -> bytes:
        if args not in ("", "0", "3", "4", "5"):
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"VER {args!r}")
        c = self.config
        if args == "5":
            return text_reply("024.003")
        lines = [
            "Aurora Control Firmware (emulated by continuum-hil)",
            "Northern Digital Inc.",
            f"{c.serial_number}",
            f"Freeze Tag: {c.freeze_tag}",
            "Freeze Date: 01/01/2020",
            "(C) Northern Digital Inc.",
        ]
        if args == "3":
            lines[0] = "Aurora System Control Unit Firmware (emulated)"
        return text_reply("\n".join(lines) + "\n")

    def _apirev(self, args: str, t_s: float) -> bytes:
        return text_reply("G.001.008")

    def _getinfo(self, args: str, t_s: float) -> bytes:
        if args == "Features.Firmware.Version":
            return text_reply("Features.Firmware.Version=010.000;0;0;;;Firmware version")
        raise NdiCommandError(0x34, f"GETINFO {args!r}: unknown user parameter")

    def _beep(self, args: str, t_s: float) -> bytes:
        if not (len(args) == 1 and args in "123456789"):
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"BEEP {args!r}: expected 1..9")
        return text_reply("1")

    def _handle_arg(self, args: str, what: str, extra: int = 0) -> tuple[Port, str]:
        if len(args) < 2 + extra:
            raise NdiCommandError(codec.ERR_PARAM_COUNT, f"{what} needs a 2-hex port handle")
        try:
            h = int(args[:2], 16)
        except ValueError:
            raise NdiCommandError(codec.ERR_BAD_HANDLE, f"{what} handle {args[:2]!r}") from None
        p = self.port(h)
        if p is None:
            raise NdiCommandError(codec.ERR_BAD_HANDLE, f"{what}: no handle {h:02X}")
        return p, args[2:]

    def _phsr(self, args: str, t_s: float) -> bytes:
        what = args or "00"
        if what not in ("00", "01", "02", "03", "04"):
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"PHSR {args!r}: expected 00..04")
        sel = []
        for p in self.ports:
            keep = {
                "00": p.plugged or p.was_enabled,
                "01": not p.plugged and p.was_enabled,
                "02": p.plugged and not p.initialised,
                "03": p.plugged and p.initialised and not p.enabled,
                "04": p.enabled,
            }[what]
            if keep:
                sel.append((p.handle, self._port_status(p)))
        return text_reply(codec.encode_phsr(sel))

    def _phf(self, args: str, t_s: float) -> bytes:
        p, _ = self._handle_arg(args, "PHF")
        p.was_enabled = False
        return text_reply("OKAY")

    def _pinit(self, args: str, t_s: float) -> bytes:
        p, rest = self._handle_arg(args, "PINIT")
        if rest:
            raise NdiCommandError(codec.ERR_PARAM_COUNT, f"PINIT {args!r}")
        if not p.plugged:
            raise NdiCommandError(codec.ERR_NO_TOOL, f"PINIT: handle {p.handle:02X} unoccupied")
        p.initialised = True
        return text_reply("OKAY")

    def _pena(self, args: str, t_s: float) -> bytes:
        p, rest = self._handle_arg(args, "PENA", extra=1)
        if rest.upper() not in ("S", "D", "B"):
            raise NdiCommandError(codec.ERR_BAD_PRIORITY, f"PENA priority {rest!r}")
        if not p.plugged:
            raise NdiCommandError(codec.ERR_NO_TOOL, f"PENA: handle {p.handle:02X} unoccupied")
        if not p.initialised:
            raise NdiCommandError(codec.ERR_NOT_INITIALISED, f"PENA: handle {p.handle:02X}")
        p.enabled = p.was_enabled = True
        p.priority = rest.upper()
        return text_reply("OKAY")

    def _pdis(self, args: str, t_s: float) -> bytes:
        p, _ = self._handle_arg(args, "PDIS")
        if not p.enabled:
            raise NdiCommandError(codec.ERR_NOT_ENABLED, f"PDIS: handle {p.handle:02X}")
        p.enabled = p.was_enabled = False
        return text_reply("OKAY")

    def _phinf(self, args: str, t_s: float) -> bytes:
        p, rest = self._handle_arg(args, "PHINF")
        try:
            option = int(rest, 16) if rest else 0x0001
        except ValueError:
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"PHINF option {rest!r}") from None
        if option & ~0x003F or len(rest) not in (0, 4):
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"PHINF option {rest!r}")
        if not p.plugged:
            return text_reply("UNOCCUPIED")
        k = p.handle - self.config.first_handle
        out = ""
        if option & 0x0001:  # type, switches, LEDs, reserved, subtype, mfr, rev, serial, status
            status = self._port_status(p) & 0xFF
            out += f"0A000000{'NDI':<12}000{0x3ACC9000 + k:08X}{status:02X}"
        if option & 0x0002:
            out += "00000000"
        if option & 0x0004:
            out += f"{'610066':<20}"
        if option & 0x0008:
            out += "00"
        if option & 0x0010:
            out += "00"
        if option & 0x0020:
            out += f"{'0' * 10}{k + 1:02d}00"
        return text_reply(out)

    def _tstart(self, args: str, t_s: float) -> bytes:
        if args not in ("", "80"):
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"TSTART {args!r}")
        if self.tracking:
            raise NdiCommandError(codec.ERR_WRONG_MODE, "TSTART while tracking")
        self.tracking = True
        return text_reply("OKAY")

    def _tstop(self, args: str, t_s: float) -> bytes:
        self.tracking = False
        return text_reply("OKAY")

    def _reply_option(self, name: str, args: str) -> int:
        if args == "":
            return codec.OPT_XFORMS
        try:
            if len(args) != 4:
                raise ValueError
            option = int(args, 16)
        except ValueError:
            raise NdiCommandError(codec.ERR_PARAM_COUNT, f"{name} reply option {args!r}") from None
        if option & ~codec.SUPPORTED_OPTIONS or not option & codec.OPT_XFORMS:
            raise NdiCommandError(codec.ERR_PARAM_RANGE, f"{name} reply option {option:04X}: "
                                  "the emulator supports 0001 and 0801")
        return option

    def _bx(self, args: str, t_s: float) -> bytes:
        option = self._reply_option("BX", args)
        return codec.encode_bx(self.tracking_reply(option, t_s))

    def _tx(self, args: str, t_s: float) -> bytes:
        option = self._reply_option("TX", args)
        return codec.encode_tx(self.tracking_reply(option, t_s))

    # -- tracking data ---------------------------------------------------------------------
    def _zone(self, p: Port) -> VolumeZone:
        if p.forced_out:
            return VolumeZone.OUT
        return p.reading.zone if p.reading is not None else VolumeZone.NO_FIELD

    def _port_status(self, p: Port) -> int:
        if not p.plugged:
            return 0
        s = codec.PORT_OCCUPIED
        s |= codec.PORT_INITIALISED if p.initialised else 0
        s |= codec.PORT_ENABLED if p.enabled else 0
        if p.enabled and self.tracking:
            zone = self._zone(p)
            if zone == VolumeZone.PARTIAL:
                s |= codec.PORT_PARTIALLY_OUT
            elif zone in (VolumeZone.OUT, VolumeZone.NO_FIELD):
                s |= codec.PORT_OUT_OF_VOLUME
        return s

    def tracking_reply(self, option: int, t_s: float) -> TrackingReply:
        """The BX/TX content at ``t_s`` for reply ``option``."""
        if not self.tracking:
            raise NdiCommandError(codec.ERR_WRONG_MODE, "BX/TX outside tracking mode")
        self._ensure_frame(t_s)
        self.stats.tracking_replies += 1
        frame = max(self._last_frame, 0)
        report_all = bool(option & codec.OPT_NOT_NORMALLY_REPORTED)
        handles = []
        system = 0
        for p in self.ports:
            if not p.plugged and p.was_enabled:
                system |= codec.SYS_PORT_UNOCCUPIED
                handles.append(HandleData(p.handle, "unoccupied", frame_number=frame))
                continue
            if p.plugged and not p.initialised and p.was_enabled:
                system |= codec.SYS_PORT_OCCUPIED
            if not p.enabled:
                continue
            status = self._port_status(p)
            zone = self._zone(p)
            r = p.reading
            show = r is not None and (zone in (VolumeZone.INSIDE, VolumeZone.PARTIAL)
                                      or zone == VolumeZone.OUT and report_all)
            if show and r is not None:
                handles.append(HandleData(
                    p.handle, "valid", tuple(float(v) for v in r.quaternion_wxyz),  # type: ignore[arg-type]
                    tuple(float(v) for v in r.position_mm), r.error_mm,  # type: ignore[arg-type]
                    status, frame))
            else:
                handles.append(HandleData(p.handle, "missing", port_status=status,
                                          frame_number=frame))
        return TrackingReply(tuple(handles), system)


def corrupt_crc(reply: bytes) -> bytes:
    """The same reply with a wrong CRC (text: the 4 hex characters; BX: the body CRC)."""
    if reply[:2] == codec.BX_START and len(reply) >= 8:
        return reply[:-2] + bytes([reply[-2] ^ 0x5A, reply[-1]])
    body = reply[:-5]
    bad = (int(reply[-5:-1], 16) ^ 0x5A5A) & 0xFFFF
    return body + b"%04X" % bad + b"\r"


_NEED_INIT = {"PHSR", "PINIT", "PENA", "PDIS", "PHINF", "PHF", "TSTART", "BX", "TX"}
_HANDLERS: dict[str, Callable[[AuroraEmulator, str, float], bytes | tuple[bytes, int | None]]] = {
    "INIT": AuroraEmulator._init,
    "RESET": AuroraEmulator._reset,
    "COMM": AuroraEmulator._comm,
    "VER": AuroraEmulator._ver,
    "APIREV": AuroraEmulator._apirev,
    "GETINFO": AuroraEmulator._getinfo,
    "BEEP": AuroraEmulator._beep,
    "PHSR": AuroraEmulator._phsr,
    "PHF": AuroraEmulator._phf,
    "PINIT": AuroraEmulator._pinit,
    "PENA": AuroraEmulator._pena,
    "PDIS": AuroraEmulator._pdis,
    "PHINF": AuroraEmulator._phinf,
    "TSTART": AuroraEmulator._tstart,
    "TSTOP": AuroraEmulator._tstop,
    "BX": AuroraEmulator._bx,
    "TX": AuroraEmulator._tx,
}
