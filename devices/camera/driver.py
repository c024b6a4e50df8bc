"""Host-side tip-camera driver: MJPEG stream bytes -> `CameraFrame` messages, with stats.

It is the same code against the emulator (memory link in simulated time, or ``hil serve
camera`` over HTTP) and against a real MJPEG camera: it only needs the stream bytes, in any
chunking (`hil.links.http.HttpStreamLink` delivers one response head per connection, then one
whole part at a time). No I/O here.

Per frame it reads ``X-Frame-Counter`` and ``X-Timestamp`` (the sample time: simulated seconds,
or the server's Unix time when served) into ``frame_counter`` and ``t_sample_s``. It counts
dropped frames (gaps in the counter), out-of-order / repeated counters, stuck images (JPEG
byte-identical to the previous frame), connections and reconnects (one response head per
connection), and stream errors (bad bytes never raise out of `feed`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

from devices.camera import codec
from devices.camera.messages import CameraFrame


@dataclass
class CameraDriverStats:
    """Counters of one driver (since it was created)."""

    frames: int = 0
    dropped: int = 0
    """Frames missing from the counter sequence (lost, or captured during an outage)."""
    out_of_order: int = 0
    repeated: int = 0
    """Frames whose counter equals the previous one."""
    stuck: int = 0
    """Frames whose JPEG is byte-identical to the previous frame's (a frozen image)."""
    connects: int = 0
    reconnects: int = 0
    errors: int = 0
    last_error: str = ""
    bytes_received: int = 0
    first_counter: int = -1
    last_counter: int = -1
    last_t_sample_s: float = math.nan


class CameraDriver:
    """Stateful stream decoder. ``feed(bytes, t_arrival_s)`` returns decoded frames."""

    def __init__(self, boundary: str = codec.BOUNDARY) -> None:
        #: device clock minus graph clock (s): 0 when X-Timestamp is graph time (our emulator in
        #: simulated time); set at start when it is Unix time (a real server, ``hil serve``)
        self.clock_offset_s = 0.0
        self.parser = codec.StreamParser(boundary)
        self.stats = CameraDriverStats()
        self._last_digest = b""
        self._digest = hashlib.sha256()

    @property
    def stream_digest(self) -> str:
        """SHA-256 of every byte fed so far (determinism checks)."""
        return self._digest.hexdigest()

    def feed(self, data: bytes, t_arrival_s: float = math.nan) -> list[CameraFrame]:
        """Decode bytes; never raises on bad bytes (they are counted in ``stats.errors``)."""
        st = self.stats
        st.bytes_received += len(data)
        self._digest.update(data)
        frames: list[CameraFrame] = []
        self.parser.push(data)
        while True:
            try:
                item = self.parser.pop()
            except codec.CameraStreamError as exc:
                st.errors += 1
                st.last_error = str(exc)
                continue  # the parser resynchronises on the next call
            if item is None:
                break
            if isinstance(item, codec.StreamStart):
                st.connects += 1
                if st.connects > 1:
                    st.reconnects += 1
                continue
            frame = self._frame(item, t_arrival_s)
            if frame is not None:
                frames.append(frame)
        return frames

    def _frame(self, part: codec.CameraPart, t_arrival_s: float) -> CameraFrame | None:
        st = self.stats
        counter = part.frame_counter
        if st.last_counter >= 0:
            if counter > st.last_counter + 1:
                st.dropped += counter - st.last_counter - 1
            elif counter == st.last_counter:
                st.repeated += 1
            elif counter < st.last_counter:
                st.out_of_order += 1
        digest = hashlib.blake2b(part.jpeg, digest_size=16).digest()
        if digest == self._last_digest:
            st.stuck += 1
        self._last_digest = digest
        try:
            image = codec.decode_jpeg(part.jpeg, f"frame {counter}")
        except codec.CameraStreamError as exc:
            st.errors += 1
            st.last_error = str(exc)
            return None
        if st.first_counter < 0:
            st.first_counter = counter
        st.last_counter = max(st.last_counter, counter)
        st.last_t_sample_s = part.t_sample_s
        st.frames += 1
        return CameraFrame(t_sample_s=part.t_sample_s - self.clock_offset_s,
                           t_arrival_s=t_arrival_s, image=image,
                           frame_counter=counter)
