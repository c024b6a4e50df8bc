"""Host-side NDI Combined API client for an Aurora (works unchanged against the real device).

Two layers:

* `AuroraSession`: the pure protocol engine (no I/O). It yields the requests a real client
  sends -- the scikit-surgerynditracker / ndicapi sequence of protocols.md §1.4:
  ``INIT`` -> ``COMM`` (115200 8N1, no handshake) -> ``PHSR:02`` / ``PINIT`` until no
  uninitialised handle is left -> ``PHSR:03`` / ``PENA:hhD`` -> ``VER:0`` -> ``TSTART`` -> polls
  ``BX:0801`` (or ``TX:0801``) -- and consumes the replies. A reply whose CRC does not match, or
  an ``ERROR04`` (the device saw a bad CRC), makes it resend the same command (up to
  ``max_retries``). A replugged sensor (system status 0x0040) is re-initialised while tracking.
* `AuroraClient`: a blocking client over any pyserial URL (``/dev/pts/N``,
  ``serial:///dev/pts/N``, ``socket://127.0.0.1:PORT``, ``rfc2217://...``) for benches, tests
  and real hardware. The graph driver node (`nodes.AuroraDriverNode`) runs the same session
  over a link.

Poses leave as `EmSensorPose` (`devices.em_tracker.messages`) in the robot base frame: the
FG-frame position minus ``base_in_field_mm`` (the host's registration; identity rotation).
"""

from __future__ import annotations

import contextlib
import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from devices.em_tracker import codec
from devices.em_tracker.codec import (
    NdiErrorReply,
    NdiProtocolError,
    NdiReplyCrcError,
    ReplyFramer,
    TrackingReply,
    encode_command,
)
from devices.em_tracker.messages import EmSensorPose

#: COMM baud character for a requested host rate (ndicapi.h).
BAUD_CHAR = {v: k for k, v in codec.COMM_BAUD.items()}


@dataclass(frozen=True)
class Request:
    """One command on the wire; ``binary`` when the reply is a BX frame."""

    name: str
    args: str
    binary: bool = False

    def encode(self) -> bytes:
        return encode_command(self.name, self.args)

    def __str__(self) -> str:
        return f"{self.name}:{self.args}"


@dataclass
class DriverStats:
    """What the host saw: retries, CRC errors, frames and their gaps, missing readings."""

    commands_sent: int = 0
    replies: int = 0
    retries: int = 0
    reply_crc_errors: int = 0
    device_crc_errors: int = 0  # ERROR04 replies
    error_replies: int = 0
    timeouts: int = 0
    failed_commands: int = 0
    frames: int = 0
    repeated_frames: int = 0
    lost_frames: int = 0
    out_of_order_frames: int = 0
    missing_readings: int = 0
    out_of_volume_readings: int = 0
    partially_out_readings: int = 0
    unoccupied_readings: int = 0
    reinitialisations: int = 0
    restarts: int = 0

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


@dataclass
class SessionResult:
    """What one reply produced: a tracking reply, a baud the host must switch to, or nothing."""

    tracking: TrackingReply | None = None
    new_host_baud: int | None = None
    request: Request | None = None


class AuroraSession:
    """The protocol engine of a host client. Call `next_request`, send it, feed `on_reply`."""

    def __init__(self, *, use_tx: bool = False, reply_option: int = 0x0801,
                 baud: int | None = 115200, max_retries: int = 5) -> None:
        if baud is not None and baud not in BAUD_CHAR:
            raise ValueError(f"baud {baud} is not an NDI COMM rate ({sorted(BAUD_CHAR)})")
        self.use_tx = use_tx
        self.reply_option = reply_option
        self.max_retries = max_retries
        self.stats = DriverStats()
        self.handles: list[int] = []  # enabled handles, sensor index = position in this list
        self.tracking = False
        self.firmware = ""
        self.baud = baud
        self._queue: deque[Request] = deque()
        self._queue_setup()
        self._pending: Request | None = None
        self._retries = 0
        self._last_frame: int | None = None
        self._reinit = False

    def _queue_setup(self) -> None:
        self._queue.append(Request("INIT", ""))
        if self.baud is not None:
            self._queue.append(Request("COMM", f"{BAUD_CHAR[self.baud]}0000"))
        self._queue.append(Request("PHSR", "02"))

    # -- requests --------------------------------------------------------------------------
    @property
    def poll_request(self) -> Request:
        name = "TX" if self.use_tx else "BX"
        return Request(name, f"{self.reply_option:04X}", binary=not self.use_tx)

    @property
    def busy(self) -> bool:
        """A request is on the wire and its reply has not arrived."""
        return self._pending is not None

    @property
    def pending(self) -> Request | None:
        """The request whose reply is awaited."""
        return self._pending

    @property
    def setup_pending(self) -> bool:
        """Setup / re-initialisation commands are queued (sent without waiting for a poll)."""
        return bool(self._queue) or not self.tracking

    def push_front(self, req: Request) -> None:
        """Send ``req`` next (e.g. BEEP or TSTOP from the application)."""
        self._queue.appendleft(req)

    def next_request(self, poll: bool = True) -> Request | None:
        """The next command to send (setup first; a poll when tracking and ``poll``)."""
        if self._pending is not None:
            return None
        if not self._queue and not self.tracking:
            self.stats.restarts += 1  # setup failed on an error reply: start over from INIT
            self._queue_setup()
        if self._queue:
            req = self._queue.popleft()
        elif self.tracking and poll:
            req = self.poll_request
        else:
            return None
        self._pending = req
        self._retries = 0
        self.stats.commands_sent += 1
        return req

    def retry_request(self) -> Request | None:
        """Resend the pending request after a bad reply or a timeout (None: gave up)."""
        req = self._pending
        if req is None:
            return None
        if self._retries >= self.max_retries:
            self.stats.failed_commands += 1
            self._pending = None
            return None
        self._retries += 1
        self.stats.retries += 1
        self.stats.commands_sent += 1
        return req

    def on_timeout(self) -> Request | None:
        self.stats.timeouts += 1
        return self.retry_request()

    # -- replies ---------------------------------------------------------------------------
    def on_reply(self, frame: bytes) -> SessionResult:
        """Consume one reply frame for the pending request.

        Raises NdiReplyCrcError (bad reply CRC) or NdiErrorReply (device ERRORxx other than
        04) after counting them; the caller then calls `retry_request` for CRC problems.
        """
        req = self._pending
        if req is None:
            raise NdiProtocolError(f"unsolicited reply {frame[:16]!r}")
        self.stats.replies += 1
        try:
            if req.binary and frame[:2] == codec.BX_START:
                reply = codec.decode_bx(frame)
                self._pending = None
                return SessionResult(tracking=self._on_tracking(reply), request=req)
            text = codec.decode_text_reply(frame)
        except NdiReplyCrcError:
            self.stats.reply_crc_errors += 1
            if req.name == "COMM" and frame.startswith(b"OKAY") and len(frame) == 9:
                # the device has switched already: a resend at the old rate would be garbage
                self._pending = None
                return self._on_text(req, "OKAY")
            raise
        err = codec.error_code_of(text)
        if err is not None:
            if err == codec.ERR_BAD_CRC:
                self.stats.device_crc_errors += 1
                raise NdiReplyCrcError(f"device answered ERROR04 (bad CRC) to {req}")
            if err == codec.ERR_WRONG_MODE and req.name == "TSTART" and self._retries > 0:
                self._pending = None  # the first TSTART worked, only its reply was lost
                return self._on_text(req, "OKAY")
            self.stats.error_replies += 1
            self._pending = None
            raise NdiErrorReply(err, str(req))
        self._pending = None
        return self._on_text(req, text)

    def _on_text(self, req: Request, text: str) -> SessionResult:
        result = SessionResult(request=req)
        if req.name == "COMM":
            result.new_host_baud = codec.COMM_BAUD[req.args[0]]
        elif req.name == "PHSR" and req.args == "02":
            entries = codec.decode_phsr(text)
            for h, _ in entries:
                self._queue.append(Request("PINIT", f"{h:02X}"))
                if self._reinit:
                    self._queue.append(Request("PENA", f"{h:02X}D"))
            if self._reinit:
                self._reinit = False
                self.stats.reinitialisations += 1 if entries else 0
            elif entries:
                self._queue.append(Request("PHSR", "02"))  # loop until none is left (sksurgery)
            else:
                self._queue.append(Request("PHSR", "03"))
        elif req.name == "PHSR" and req.args == "03":
            for h, _ in codec.decode_phsr(text):
                self._queue.append(Request("PENA", f"{h:02X}D"))
            self._queue.append(Request("PHSR", "04"))
        elif req.name == "PHSR" and req.args == "04":
            self.handles = sorted(h for h, _ in codec.decode_phsr(text))
            if not self.tracking:
                self._queue.append(Request("VER", "0"))
                self._queue.append(Request("TSTART", ""))
        elif req.name == "PENA" and self.tracking:
            h = int(req.args[:2], 16)
            if h not in self.handles:
                self.handles = sorted([*self.handles, h])
        elif req.name == "VER":
            for line in text.split("\n"):
                if line.startswith("Freeze Tag:"):
                    self.firmware = line.split(":", 1)[1].strip()
        elif req.name == "TSTART":
            self.tracking = True
        elif req.name == "TSTOP":
            self.tracking = False
        elif req.name == "TX":
            result.tracking = self._on_tracking(codec.decode_tx(text))
        return result

    def _on_tracking(self, reply: TrackingReply) -> TrackingReply:
        s = self.stats
        frames = [h.frame_number for h in reply.handles if h.status != "disabled"]
        if frames:
            frame = max(frames)
            if self._last_frame is not None:
                gap = frame - self._last_frame
                if gap == 0:
                    s.repeated_frames += 1
                elif gap < 0:
                    s.out_of_order_frames += 1
                elif gap > 1:
                    s.lost_frames += gap - 1
            if self._last_frame is None or frame > self._last_frame:
                self._last_frame = frame
        s.frames += 1
        for h in reply.handles:
            if h.status == "missing":
                s.missing_readings += 1
            elif h.status == "unoccupied":
                s.unoccupied_readings += 1
            if h.port_status & codec.PORT_OUT_OF_VOLUME:
                s.out_of_volume_readings += 1
            if h.port_status & codec.PORT_PARTIALLY_OUT:
                s.partially_out_readings += 1
        if reply.system_status & codec.SYS_PORT_OCCUPIED and not self._reinit:
            self._reinit = True  # a sensor was plugged back in: PHSR:02 -> PINIT -> PENA
            self._queue.append(Request("PHSR", "02"))
        return reply


def to_messages(reply: TrackingReply, handles: list[int], t_sample_s: float,
                base_in_field_mm: tuple[float, float, float] = (0.0, 0.0, 0.0),
                ) -> list[EmSensorPose | None]:
    """One EmSensorPose per enabled handle (in ``handles`` order); None if not in the reply."""
    base = np.asarray(base_in_field_mm, dtype=float)
    out: list[EmSensorPose | None] = []
    for h in handles:
        d = reply.by_handle(h)
        if d is None:
            out.append(None)
            continue
        valid = d.status == "valid"
        pos = np.asarray(d.position_mm, dtype=float) - base if valid else np.full(3, math.nan)
        quat = np.asarray(d.quaternion_wxyz, dtype=float) if valid else np.full(4, math.nan)
        out.append(EmSensorPose(t_sample_s=t_sample_s, position_mm=pos, quaternion_wxyz=quat,
                                rms_error_mm=float(d.error_mm) if valid else math.nan,
                                missing=not valid, frame_number=int(d.frame_number),
                                port_status=int(d.port_status),
                                out_of_volume=bool(d.port_status & codec.PORT_OUT_OF_VOLUME),
                                partially_out=bool(d.port_status & codec.PORT_PARTIALLY_OUT)))
    return out


# ---------------------------------------------------------------------------------------------
# Blocking client over pyserial
# ---------------------------------------------------------------------------------------------
@dataclass
class PollResult:
    """One poll: the decoded reply, its messages and the round trip (s)."""

    reply: TrackingReply
    poses: list[EmSensorPose | None]
    round_trip_s: float
    attempts: int = 1


@dataclass
class AuroraClient:
    """Connect to an Aurora (or our emulator) on a pyserial URL and poll BX/TX.

    ``AuroraClient("/dev/pts/5").connect()`` then ``poll()`` at up to 40 Hz.
    """

    url: str
    use_tx: bool = False
    reply_option: int = 0x0801
    baud: int | None = 115200
    timeout_s: float = 1.0
    base_in_field_mm: tuple[float, float, float] = (0.0, 0.0, 0.0)
    session: AuroraSession = field(init=False)

    def __post_init__(self) -> None:
        import serial

        from hil.links.serial import pyserial_url

        self.session = AuroraSession(use_tx=self.use_tx, reply_option=self.reply_option,
                                     baud=self.baud)
        try:
            self.port = serial.serial_for_url(pyserial_url(self.url), baudrate=9600,
                                              timeout=0.02)
        except (serial.SerialException, ValueError) as exc:
            raise NdiProtocolError(f"cannot open {self.url!r}: {exc}") from None
        self.framer = ReplyFramer()
        self.t0 = time.perf_counter()

    @property
    def stats(self) -> DriverStats:
        return self.session.stats

    def close(self) -> None:
        if self.session.tracking:
            with contextlib.suppress(NdiProtocolError):
                self.command(Request("TSTOP", ""))
        self.port.close()

    def __enter__(self) -> AuroraClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _exchange(self, req: Request) -> tuple[SessionResult, int]:
        """Send ``req`` (already pending in the session) and read its reply, retrying."""
        attempts = 0
        send: Request | None = req
        while send is not None:
            attempts += 1
            self.port.reset_input_buffer()
            self.framer.clear()
            self.port.write(send.encode())
            frame = self._read_frame(send.binary)
            if frame is None:
                send = self.session.on_timeout()
                continue
            try:
                return self.session.on_reply(frame), attempts
            except NdiReplyCrcError:
                send = self.session.retry_request()
        raise NdiProtocolError(f"{req}: no valid reply after {attempts} attempts")

    def _read_frame(self, binary: bool) -> bytes | None:
        deadline = time.perf_counter() + self.timeout_s
        while time.perf_counter() < deadline:
            chunk = self.port.read(max(1, self.port.in_waiting))
            if chunk:
                self.framer.feed(chunk)
                frame = self.framer.pop(binary)
                if frame is not None:
                    return frame
        return None

    def command(self, req: Request) -> SessionResult:
        """Send one extra command (e.g. BEEP) through the session's retry logic."""
        self.session.push_front(req)
        pending = self.session.next_request(poll=False)
        assert pending is not None
        return self._exchange(pending)[0]

    def connect(self) -> None:
        """Run the setup sequence until tracking starts."""
        while not self.session.tracking:
            req = self.session.next_request(poll=False)
            if req is None:
                raise NdiProtocolError("setup sequence ended without TSTART")
            result, _ = self._exchange(req)
            if result.new_host_baud is not None:
                time.sleep(0.1)  # ndicapi waits 100 ms before switching (protocols.md §1.5)
                self.port.baudrate = result.new_host_baud

    def poll(self) -> PollResult:
        """One BX/TX round trip (plus any re-initialisation the session queued first)."""
        while True:
            req = self.session.next_request()
            if req is None:
                raise NdiProtocolError("poll before connect()")
            t_send = time.perf_counter()
            result, attempts = self._exchange(req)
            if result.tracking is not None:
                rtt = time.perf_counter() - t_send
                poses = to_messages(result.tracking, self.session.handles, t_send - self.t0,
                                    self.base_in_field_mm)
                return PollResult(result.tracking, poses, rtt, attempts)
