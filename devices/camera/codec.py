"""MJPEG over HTTP (``multipart/x-mixed-replace``): bytes in and out, no I/O.

The stream as it is on the wire (one HTTP response that never ends)::

    HTTP/1.0 200 OK\\r\\n
    Content-Type: multipart/x-mixed-replace; boundary=hilframe\\r\\n
    Cache-Control: no-cache, no-store\\r\\n
    \\r\\n
    --hilframe\\r\\n                       <- one part per frame
    Content-Type: image/jpeg\\r\\n
    Content-Length: 23456\\r\\n
    X-Frame-Counter: 17\\r\\n               <- camera frame counter (u64, +1 per captured frame)
    X-Timestamp: 0.566666667\\r\\n          <- sample time (s): sim time, or Unix time when served
    \\r\\n
    <23456 bytes of JPEG>\\r\\n
    --hilframe\\r\\n
    ...

This is the layout mjpg-streamer and IP cameras use; FFmpeg's ``mpjpeg`` demuxer (behind
``cv2.VideoCapture(url)``) reads it. `StreamParser` takes the bytes in arbitrary chunks and
yields a `StreamStart` for each response head (a new connection) and a `CameraPart` per part;
bad bytes raise `CameraStreamError` naming the field. JPEG pixels go through ``cv2.imencode`` /
``cv2.imdecode``.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from hil.errors import HilError

BOUNDARY = "hilframe"
JPEG_TYPE = "image/jpeg"
#: Longest header block (a part's or the response head) before it is called garbage.
MAX_HEADER_BYTES = 8192
#: Largest JPEG accepted (bytes).
MAX_CONTENT_LENGTH = 16 * 1024 * 1024
_STATUS = re.compile(rb"^HTTP/1\.[01] (\d{3})(?: (.*))?$")
_TOKEN = re.compile(r"^[0-9A-Za-z'()+_,\-./:=?]{1,70}$")  # RFC 2046 boundary characters


class CameraStreamError(HilError):
    """Bytes of the camera stream that do not match the MJPEG-over-HTTP layout."""


@dataclass(frozen=True)
class StreamStart:
    """A response head: the start of one HTTP connection's stream."""

    status: int
    boundary: str
    headers: dict[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class CameraPart:
    """One multipart part: its headers (lower-case names), the JPEG bytes and the two fields."""

    headers: dict[str, str]
    jpeg: bytes
    frame_counter: int
    t_sample_s: float


def content_type(boundary: str = BOUNDARY) -> str:
    """The response Content-Type of the stream."""
    return f"multipart/x-mixed-replace; boundary={boundary}"


def boundary_from_content_type(value: str) -> str:
    """Extract the boundary from a ``multipart/x-mixed-replace`` Content-Type value."""
    kind, _, params = value.partition(";")
    if kind.strip().lower() != "multipart/x-mixed-replace":
        raise CameraStreamError(
            f"response header Content-Type: expected multipart/x-mixed-replace, got {value!r}")
    for item in params.split(";"):
        key, _, val = item.strip().partition("=")
        if key.strip().lower() == "boundary":
            b = val.strip().strip('"')
            if b.startswith("--"):  # some servers repeat the dashes in the parameter
                b = b[2:]
            if not _TOKEN.match(b):
                raise CameraStreamError(f"response header Content-Type: bad boundary {val!r}")
            return b
    raise CameraStreamError(f"response header Content-Type: no boundary parameter in {value!r}")


def encode_response_head(boundary: str = BOUNDARY) -> bytes:
    """The HTTP response head that opens a stream (status line, headers, blank line)."""
    return (f"HTTP/1.0 200 OK\r\nContent-Type: {content_type(boundary)}\r\n"
            "Cache-Control: no-cache, no-store\r\nPragma: no-cache\r\n"
            "Connection: close\r\n\r\n").encode("ascii")


def format_timestamp(t_s: float) -> str:
    """X-Timestamp text: seconds with 9 decimals (ns resolution)."""
    return f"{t_s:.9f}"


def encode_part(jpeg: bytes, frame_counter: int, t_sample_s: float,
                boundary: str = BOUNDARY) -> bytes:
    """One part: boundary line, headers, blank line, JPEG, CRLF."""
    if frame_counter < 0:
        raise ValueError(f"frame_counter must be >= 0, got {frame_counter}")
    if not math.isfinite(t_sample_s):
        raise ValueError(f"t_sample_s must be finite, got {t_sample_s}")
    head = (f"--{boundary}\r\nContent-Type: {JPEG_TYPE}\r\nContent-Length: {len(jpeg)}\r\n"
            f"X-Frame-Counter: {frame_counter}\r\nX-Timestamp: {format_timestamp(t_sample_s)}"
            "\r\n\r\n").encode("ascii")
    return head + bytes(jpeg) + b"\r\n"


def encode_jpeg(image: NDArray[np.uint8], quality: int = 85) -> bytes:
    """JPEG-compress an (H, W) or (H, W, 3) BGR uint8 image."""
    ok, buf = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise CameraStreamError("JPEG encoder failed")
    return buf.tobytes()


def decode_jpeg(jpeg: bytes, what: str = "part") -> NDArray[np.uint8]:
    """Decode JPEG bytes to a BGR image; CameraStreamError when they are not a JPEG."""
    if len(jpeg) < 4 or jpeg[:2] != b"\xff\xd8":
        raise CameraStreamError(f"{what}: payload is not a JPEG (expected SOI marker FF D8, got "
                                f"{jpeg[:2].hex() or 'nothing'})")
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise CameraStreamError(f"{what}: JPEG payload of {len(jpeg)} bytes does not decode")
    return img


def _parse_header_lines(block: bytes, what: str) -> dict[str, str]:
    try:
        text = block.decode("latin-1")
    except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes everything
        raise CameraStreamError(f"{what}: headers are not text") from None
    headers: dict[str, str] = {}
    for line in text.split("\r\n"):
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep or not name.strip() or " " in name.strip():
            raise CameraStreamError(f"{what}: header line {line[:60]!r} is not 'Name: value'")
        headers[name.strip().lower()] = value.strip()
    return headers


def parse_part_headers(block: bytes, index: int) -> tuple[dict[str, str], int | None, int, float]:
    """Headers of part ``index`` -> (headers, Content-Length or None, counter, t_sample_s)."""
    what = f"part {index}"
    headers = _parse_header_lines(block, what)
    ctype = headers.get("content-type")
    if ctype is not None and ctype.split(";")[0].strip().lower() != JPEG_TYPE:
        raise CameraStreamError(f"{what}: header Content-Type: expected {JPEG_TYPE}, got {ctype!r}")
    length: int | None = None
    if "content-length" in headers:
        raw = headers["content-length"]
        if not raw.isdigit() or int(raw) > MAX_CONTENT_LENGTH:
            raise CameraStreamError(f"{what}: header Content-Length: expected an integer "
                                    f"0..{MAX_CONTENT_LENGTH}, got {raw!r}")
        length = int(raw)
    raw_counter = headers.get("x-frame-counter")
    if raw_counter is None:
        raise CameraStreamError(f"{what}: header X-Frame-Counter is missing")
    if not raw_counter.isdigit():
        raise CameraStreamError(f"{what}: header X-Frame-Counter: expected a non-negative "
                                f"integer, got {raw_counter!r}")
    raw_t = headers.get("x-timestamp")
    if raw_t is None:
        raise CameraStreamError(f"{what}: header X-Timestamp is missing")
    try:
        t_s = float(raw_t)
    except ValueError:
        t_s = math.nan
    if not math.isfinite(t_s):
        raise CameraStreamError(f"{what}: header X-Timestamp: expected seconds as a decimal "
                                f"number, got {raw_t!r}")
    return headers, length, int(raw_counter), t_s


def parse_response_head(block: bytes) -> StreamStart:
    """Parse ``HTTP/1.x 200 OK`` + headers (without the blank line) into a StreamStart."""
    first, _, rest = block.partition(b"\r\n")
    m = _STATUS.match(first)
    if m is None:
        raise CameraStreamError(f"response status line: expected 'HTTP/1.x CODE REASON', got "
                                f"{first[:60]!r}")
    status = int(m.group(1))
    headers = _parse_header_lines(rest, "response head")
    if status != 200:
        raise CameraStreamError(f"response status: expected 200, got {status} "
                                f"{(m.group(2) or b'').decode('latin-1')!r}")
    if headers.get("transfer-encoding", "identity").lower() != "identity":
        raise CameraStreamError(f"response header Transfer-Encoding: expected none, got "
                                f"{headers['transfer-encoding']!r}")
    if "content-type" not in headers:
        raise CameraStreamError("response head: header Content-Type is missing")
    return StreamStart(status, boundary_from_content_type(headers["content-type"]), headers)


class StreamParser:
    """Incremental parser of the stream bytes, in any chunking.

    ``feed(data)`` returns the complete items found so far (`StreamStart` / `CameraPart`) and
    raises `CameraStreamError` at the first bad byte; after an error the parser skips to the
    next boundary line or response head by itself (``skipped_bytes`` counts what it threw away),
    so the caller just keeps feeding. ``finish()`` raises if the stream ended inside a part.
    """

    def __init__(self, boundary: str = BOUNDARY) -> None:
        self.boundary = boundary
        self.parts = 0
        self.skipped_bytes = 0
        self._buf = bytearray()
        self._resync = False
        self._pending: tuple[dict[str, str], int | None, int, float] | None = None

    @property
    def _delim(self) -> bytes:
        return b"--" + self.boundary.encode("ascii")

    def feed(self, data: bytes) -> list[StreamStart | CameraPart]:
        """Add bytes; return every item completed by them (raises on bad bytes)."""
        self.push(data)
        out: list[StreamStart | CameraPart] = []
        while (item := self.pop()) is not None:
            out.append(item)
        return out

    def push(self, data: bytes) -> None:
        """Add bytes without parsing them yet (then call `pop` until it returns None)."""
        self._buf += data

    def pop(self) -> StreamStart | CameraPart | None:
        """The next complete item, or None when more bytes are needed; raises on bad bytes
        (the parser then resynchronises by itself: call `pop` again)."""
        before = len(self._buf)
        try:
            return self._step()
        except CameraStreamError:
            self._pending = None
            self._resync = True
            if len(self._buf) == before and before:  # always make progress past bad bytes
                del self._buf[:1]
                self.skipped_bytes += 1
            raise

    def finish(self) -> None:
        """End of stream: raise if bytes of an unfinished part remain."""
        if self._pending is not None:
            _, length, counter, _ = self._pending
            got = len(self._buf)
            self._pending = None
            self._buf.clear()
            expected = f"{length} bytes of JPEG" if length is not None else "a closing boundary"
            raise CameraStreamError(f"part {self.parts} (X-Frame-Counter {counter}) truncated: "
                                    f"stream ended after {got} bytes, expected {expected}")
        leftover = bytes(self._buf).strip(b"\r\n")
        self._buf.clear()
        if leftover and not self._resync:
            raise CameraStreamError(f"part {self.parts}: stream ended inside its boundary line "
                                    f"or headers ({len(leftover)} bytes, no blank line)")

    # -- one step of the state machine -------------------------------------------------------
    def _skip_to_sync(self) -> bool:
        """Drop bytes up to the next line starting with the boundary or 'HTTP/'."""
        buf = self._buf
        if buf.startswith(self._delim) or buf.startswith(b"HTTP/1."):
            self._resync = False
            return True
        best = -1
        for token in (b"\r\n" + self._delim, b"\nHTTP/1."):
            i = buf.find(token)
            if i >= 0 and (best < 0 or i < best):
                best = i
        if best < 0:
            keep = len(self._delim) + 2
            drop = max(len(buf) - keep, 0)
            self.skipped_bytes += drop
            del buf[:drop]
            return False
        start = best + (2 if buf[best:best + 2] == b"\r\n" else 1)
        self.skipped_bytes += start
        del buf[:start]
        self._resync = False
        return True

    def _step(self) -> StreamStart | CameraPart | None:
        buf = self._buf
        if self._resync and not self._skip_to_sync():
            return None
        if self._pending is not None:
            return self._body()
        # Between parts: optional CRLFs, then a boundary line or a response head.
        while buf[:2] == b"\r\n":
            del buf[:2]
        if not buf or buf == b"\r":
            return None
        if len(buf) < 5 and b"HTTP/".startswith(bytes(buf)):
            return None  # maybe the start of a response head
        if buf.startswith(b"HTTP/"):
            line_end = buf.find(b"\r\n")
            if line_end >= 0 and _STATUS.match(bytes(buf[:line_end])) is None:
                first = bytes(buf[:line_end])
                del buf[:line_end + 2]
                raise CameraStreamError(f"response status line: expected 'HTTP/1.x CODE "
                                        f"REASON', got {first[:60]!r}")
            end = buf.find(b"\r\n\r\n")
            if end < 0:
                if len(buf) > MAX_HEADER_BYTES:
                    raise CameraStreamError(f"response head: no blank line within "
                                            f"{MAX_HEADER_BYTES} bytes")
                return None
            block = bytes(buf[:end])
            del buf[:end + 4]
            start = parse_response_head(block)
            self.boundary = start.boundary
            return start
        delim = self._delim
        if len(buf) < len(delim):
            if not delim.startswith(bytes(buf)):
                raise CameraStreamError(f"part {self.parts}: expected boundary line "
                                        f"{delim.decode()!r}, got {bytes(buf)[:40]!r}")
            return None
        if not buf.startswith(delim):
            raise CameraStreamError(f"part {self.parts}: expected boundary line "
                                    f"{delim.decode()!r}, got {bytes(buf)[:40]!r}")
        end = buf.find(b"\r\n\r\n")
        if end < 0:
            if len(buf) > MAX_HEADER_BYTES:
                raise CameraStreamError(f"part {self.parts}: no blank line after the headers "
                                        f"within {MAX_HEADER_BYTES} bytes")
            return None
        line_end = buf.find(b"\r\n")
        tail = bytes(buf[len(delim):line_end]).strip()
        if tail == b"--":
            raise CameraStreamError(f"part {self.parts}: closing boundary: the camera ended the "
                                    "stream")
        if tail:
            raise CameraStreamError(f"part {self.parts}: boundary line {bytes(buf[:line_end])!r}"
                                    f" does not match boundary {self.boundary!r}")
        block = bytes(buf[line_end + 2:end])
        del buf[:end + 4]
        self._pending = parse_part_headers(block, self.parts)
        return self._body()

    def _body(self) -> CameraPart | None:
        assert self._pending is not None
        headers, length, counter, t_s = self._pending
        buf = self._buf
        if length is None:  # no Content-Length: the body ends at the next boundary line
            i = buf.find(b"\r\n" + self._delim)
            if i < 0:
                if len(buf) > MAX_CONTENT_LENGTH:
                    raise CameraStreamError(f"part {self.parts}: no boundary within "
                                            f"{MAX_CONTENT_LENGTH} bytes")
                return None
            jpeg = bytes(buf[:i])
            del buf[:i + 2]
        else:
            if len(buf) < length:
                return None
            jpeg = bytes(buf[:length])
            del buf[:length]
        self._pending = None
        self.parts += 1
        return CameraPart(headers, jpeg, counter, t_s)


def decode_part(data: bytes, boundary: str = BOUNDARY) -> CameraPart:
    """Decode exactly one whole part (e.g. a unit delivered by a link)."""
    parser = StreamParser(boundary)
    items = parser.feed(data)
    parser.finish()
    parts = [i for i in items if isinstance(i, CameraPart)]
    if len(parts) != 1:
        raise CameraStreamError(f"expected one part, got {len(parts)}")
    return parts[0]
