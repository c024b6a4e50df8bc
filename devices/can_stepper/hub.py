"""A loopback CAN hub speaking the socketcand rawmode text protocol (``hil can-hub``).

Stock python-can (``interface="socketcand"``) and ``canopen`` connect to it as to socketcand
(research/platform.md: there is no SocketCAN here). Per client::

    hub -> "< hi >"            client -> "< open CH >"     hub -> "< ok >"
    client -> "< rawmode >"    hub -> "< ok >"
    client -> "< send ID LEN B0 B1 ... >"     (ID hex: 3 digits standard, 8 extended)
    hub -> every other client on CH: "< frame ID SEC.USEC HEXDATA >"

A frame is not echoed to its sender (SocketCAN's default). python-can reads each handshake
reply with one ``recv``, so a client only joins the bus ``JOIN_GRACE_S`` after its rawmode
``< ok >``; frames of that grace are held and delivered when it ends. Binds 127.0.0.1 only.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import re
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field

from hil.argtypes import port

JOIN_GRACE_S = 0.05
#: Longest command accepted before the client is dropped (bytes).
MAX_COMMAND = 256
SEND_RE = re.compile(r"^< send ([0-9A-Fa-f]{1,8}) ([0-9A-Fa-f]{1,2})((?: +[0-9A-Fa-f]{1,2})*) *>$")
#: A client whose unsent output exceeds this is too slow and is dropped (bytes).
MAX_BACKLOG = 4 * 1024 * 1024


@dataclass
class HubStats:
    """Counters of one hub run."""

    clients_total: int = 0
    frames_in: int = 0
    frames_out: int = 0
    bad_commands: int = 0
    dropped_clients: int = 0


@dataclass(eq=False)
class _Client:
    writer: asyncio.StreamWriter
    channel: str = ""
    rawmode: bool = False
    joined: bool = False
    backlog: list[bytes] = field(default_factory=list)
    peer: str = field(default="")


def format_frame(can_id: int, data: bytes, t_s: float, extended: bool = False) -> str:
    """``< frame ID SEC.USEC HEXDATA >`` as socketcand sends it."""
    sec = int(t_s)
    usec = int((t_s - sec) * 1e6)
    cid = f"{can_id:08X}" if extended else f"{can_id:03X}"
    return f"< frame {cid} {sec}.{usec:06d} {data.hex().upper()} >"


def parse_send(text: str) -> tuple[int, bytes, bool]:
    """(id, data, extended) of a ``< send ID LEN B0 ... >`` command; ValueError if malformed."""
    m = SEND_RE.match(text)
    if m is None:
        raise ValueError(f"not a '< send ID LEN B0 ... >' command: {text!r}")
    id_txt, len_txt, bytes_txt = m.groups()
    length = int(len_txt, 16)
    data = bytes(int(b, 16) for b in bytes_txt.split())
    if length > 8 or len(data) != length:
        raise ValueError(f"send: LEN {length} but {len(data)} data bytes in {text!r}")
    can_id = int(id_txt, 16)
    extended = len(id_txt) > 3
    if (not extended and can_id > 0x7FF) or can_id > 0x1FFFFFFF:
        raise ValueError(f"send: id {id_txt} out of range in {text!r}")
    return can_id, data, extended


class CanHub:
    """The hub as an asyncio server; `start_in_thread` runs it in the background."""

    def __init__(self, port: int = 0) -> None:
        self.requested_port = port
        self.port = 0
        self.stats = HubStats()
        self._clients: set[_Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._server: asyncio.base_events.Server | None = None
        self._stopped: asyncio.Event | None = None
        self._thread: threading.Thread | None = None

    async def serve(self, ready: threading.Event | None = None) -> None:
        """Listen on 127.0.0.1 until `stop`."""
        self._loop = asyncio.get_running_loop()
        self._stopped = asyncio.Event()
        self._server = await asyncio.start_server(self._client, "127.0.0.1", self.requested_port)
        self.port = self._server.sockets[0].getsockname()[1]
        if ready is not None:
            ready.set()
        async with self._server:
            await self._stopped.wait()
        for c in list(self._clients):
            c.writer.close()

    def stop(self) -> None:
        """Stop serving (thread-safe)."""
        if self._loop is not None and self._stopped is not None:
            self._loop.call_soon_threadsafe(self._stopped.set)
        if self._thread is not None:
            self._thread.join(timeout=2.0)

    def start_in_thread(self) -> int:
        """Run in a daemon thread; returns the bound port."""
        ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self.serve(ready)),
                                        name="can-hub", daemon=True)
        self._thread.start()
        if not ready.wait(5.0):
            raise RuntimeError("CAN hub did not start within 5 s")
        return self.port

    async def _client(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        sock = writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        client = _Client(writer, peer=str(writer.get_extra_info("peername")))
        self._clients.add(client)
        self.stats.clients_total += 1
        try:
            writer.write(b"< hi >")
            await self._session(client, reader)
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass
        finally:
            self._clients.discard(client)
            with contextlib.suppress(Exception):
                writer.close()

    async def _session(self, client: _Client, reader: asyncio.StreamReader) -> None:
        while True:
            raw = await reader.readuntil(b">")
            start = raw.find(b"<")
            if start < 0 or len(raw) - start > MAX_COMMAND:
                self.stats.bad_commands += 1
                continue
            text = raw[start:].decode("ascii", errors="replace")
            if client.rawmode:
                self._on_send(client, text)
            elif text == "< rawmode >" and client.channel:
                client.rawmode = True
                client.writer.write(b"< ok >")
                self._loop_call_later(JOIN_GRACE_S, client)
            elif text.startswith("< open ") and not client.channel:
                client.channel = text[7:-2].strip()
                client.writer.write(b"< ok >")
            elif text == "< echo >":
                client.writer.write(b"< echo >")
            else:
                self.stats.bad_commands += 1
                client.writer.write(b"< error unknown command >")

    def _loop_call_later(self, delay_s: float, client: _Client) -> None:
        assert self._loop is not None

        def join() -> None:
            client.joined = True
            for line in client.backlog:
                client.writer.write(line)
            client.backlog.clear()

        self._loop.call_later(delay_s, join)

    def _on_send(self, client: _Client, text: str) -> None:
        try:
            can_id, data, extended = parse_send(text)
        except ValueError:
            self.stats.bad_commands += 1
            return
        self.stats.frames_in += 1
        line = format_frame(can_id, data, time.time(), extended).encode("ascii")
        for other in list(self._clients):
            if other is client or not other.rawmode or other.channel != client.channel:
                continue
            if not other.joined:
                other.backlog.append(line)  # delivered when the join grace ends
                continue
            transport = other.writer.transport
            if transport.get_write_buffer_size() > MAX_BACKLOG:
                self.stats.dropped_clients += 1
                self._clients.discard(other)
                other.writer.close()
                continue
            other.writer.write(line)
            self.stats.frames_out += 1


def main(argv: list[str]) -> int:
    """``hil can-hub [--port P]``: run the hub in the foreground; prints ``127.0.0.1:PORT``."""
    parser = argparse.ArgumentParser(prog="hil can-hub", description=__doc__.splitlines()[0])
    parser.add_argument("--port", type=port, default=29536,
                        help="TCP port on 127.0.0.1 (0 = any free port; default 29536)")
    args = parser.parse_args(argv)
    hub = CanHub(args.port)

    async def run() -> None:
        loop = asyncio.get_running_loop()
        ready = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, hub.stop)
        task = asyncio.create_task(hub.serve(ready))
        while not ready.is_set() and not task.done():
            await asyncio.sleep(0.01)
        if task.done():
            task.result()
        print(f"127.0.0.1:{hub.port}", flush=True)
        print(f'link = "socketcand://127.0.0.1:{hub.port}/can0"  # [devices.NAME] of type '
              f"cia402_drives; drives: hil serve stepper --can socketcand://127.0.0.1:{hub.port}"
              "/can0", flush=True)
        await task

    try:
        asyncio.run(run())
    except OSError as exc:
        print(f"can-hub: cannot listen on 127.0.0.1:{args.port} ({exc})", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
