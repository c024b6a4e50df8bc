"""`HttpStreamLink` against a scripted loopback server: framing in awkward shapes.

A plain TCP server thread answers each connection with scripted bytes (in tiny pieces), so the
link's splitter sees parts without Content-Length, junk between parts, byte-by-byte trickles,
an HTTP error and a server that hangs up.
"""

from __future__ import annotations

import queue
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager, suppress

import numpy as np

from devices.camera import codec
from devices.camera.driver import CameraDriver
from hil.links.base import parse_link_address
from hil.links.http import HttpStreamLink

JPEG = codec.encode_jpeg(np.zeros((16, 16, 3), np.uint8))
Script = Callable[[int], list[bytes | float]]  # bytes to send, or seconds to stay silent


@contextmanager
def scripted_server(script: Script, piece: int = 0) -> Iterator[int]:
    """Serve ``script(connection_index)`` to each client (in ``piece``-byte writes), then close.

    Connections are served one at a time; a float item holds the connection open and silent.
    """
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(4)
    srv.settimeout(0.2)
    stop = threading.Event()

    def run() -> None:
        n = 0
        while not stop.is_set():
            try:
                conn, _ = srv.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            with conn:
                conn.settimeout(2.0)
                try:
                    conn.recv(4096)  # the GET request
                    for chunk in script(n):
                        if isinstance(chunk, float):
                            stop.wait(chunk)
                            continue
                        step = piece or len(chunk) or 1
                        for i in range(0, len(chunk), step):
                            conn.sendall(chunk[i:i + step])
                except OSError:
                    pass
            n += 1

    th = threading.Thread(target=run, daemon=True)
    th.start()
    try:
        yield srv.getsockname()[1]
    finally:
        stop.set()
        srv.close()
        th.join(2.0)


def collect(port: int, until: Callable[[CameraDriver], bool],
            timeout_s: float = 5.0) -> tuple[CameraDriver, HttpStreamLink, list[bytes]]:
    """Open the link, feed what it posts to a driver until ``until(driver)`` or the deadline."""
    inbox: queue.SimpleQueue[Callable[[], None]] = queue.SimpleQueue()
    link = HttpStreamLink(parse_link_address(
        f"http://127.0.0.1:{port}/stream?timeout=1&backoff=0.05&backoff_max=0.1"), inbox.put)
    units: list[bytes] = []
    drv = CameraDriver()
    link.set_receiver(lambda data: (units.append(data), drv.feed(data)))
    deadline = time.monotonic() + timeout_s
    try:
        while not until(drv) and time.monotonic() < deadline:
            with suppress(queue.Empty):
                inbox.get(timeout=0.05)()
    finally:
        link.close()
    return drv, link, units


def test_parts_without_length_junk_and_trickle() -> None:
    boundary = "frame"
    head = (b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\n"
            b"\r\n")

    def part_no_length(k: int) -> bytes:
        return (f"--frame\r\nContent-Type: image/jpeg\r\nX-Frame-Counter: {k}\r\n"
                f"X-Timestamp: {k * 0.1}\r\n\r\n").encode() + JPEG + b"\r\n"

    def script(n: int) -> list[bytes | float]:
        return [head, part_no_length(0), codec.encode_part(JPEG, 1, 0.1, boundary),
                b"some junk\r\n", part_no_length(2), codec.encode_part(JPEG, 3, 0.3, boundary),
                b"--frame\r\n"]  # a last boundary line ends part 3's length-less neighbour

    with scripted_server(script, piece=3) as port:
        drv, link, units = collect(port, lambda d: d.stats.frames >= 4)
    assert drv.stats.frames == 4 and drv.stats.last_counter == 3
    assert drv.stats.errors == 1 and "expected boundary line" in drv.stats.last_error
    assert units[0] == head  # the response head, as received
    assert b"some junk\r\n" in units  # junk is handed over, not hidden
    assert all(u.startswith(b"--frame") for u in units[1:] if u != b"some junk\r\n")


def test_reconnects_after_hang_up_and_http_error() -> None:
    def script(n: int) -> list[bytes | float]:
        if n == 1:
            return [b"HTTP/1.0 503 Service Unavailable\r\nContent-Length: 0\r\n\r\n"]
        return [codec.encode_response_head(), codec.encode_part(JPEG, 10 * n, n * 1.0),
                codec.encode_part(JPEG, 10 * n + 1, n * 1.0 + 0.1)]  # then hang up

    with scripted_server(script) as port:
        drv, link, _ = collect(port, lambda d: d.stats.frames >= 4)
    st = drv.stats
    assert st.frames >= 4 and (st.connects, st.reconnects) == (2, 1)
    assert st.dropped == 18  # counters 0, 1, then (after the 503) 20, 21
    assert link.connects == 2 and link.errors >= 2
    assert "503" in link.last_error or "closed" in link.last_error


def test_stalled_stream_times_out_and_reconnects() -> None:
    def script(n: int) -> list[bytes | float]:
        out: list[bytes | float] = [codec.encode_response_head(),
                                    codec.encode_part(JPEG, n, float(n))]
        if n == 0:
            out += [b"--hilframe\r\nContent-Len", 1.6]  # then silence beyond the 1 s timeout
        return [*out, 0.8]  # stay open while the test looks

    with scripted_server(script) as port:
        drv, link, _ = collect(port, lambda d: d.stats.reconnects >= 1 and d.stats.frames >= 2)
    assert drv.stats.reconnects == 1 and drv.stats.frames >= 2
    assert link.errors >= 1 and "no data for 1.0 s" in link.last_error


def test_byte_by_byte_stream() -> None:
    def script(n: int) -> list[bytes | float]:
        return [codec.encode_response_head(), *(codec.encode_part(JPEG, k, k / 30)
                                                for k in range(3))]

    with scripted_server(script, piece=1) as port:
        drv, _, units = collect(port, lambda d: d.stats.frames >= 3)
    assert drv.stats.frames == 3 and drv.stats.errors == 0
    assert len(units) == 4  # head + three whole parts, however the bytes arrived
