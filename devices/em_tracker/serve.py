"""`hil serve em-tracker`: the emulated Aurora as its own process on a pty (and optionally TCP).

Prints one line: the pty slave path a client opens (``/dev/pts/N``), followed by
``socket://127.0.0.1:PORT`` when ``--tcp`` is given (ndicapy ``ndiOpenNetwork`` or pyserial
``socket://``). ``--link PATH`` also creates a symlink to the pty. Ctrl-C / SIGTERM exit 0.

It must be a separate process from any ndicapy client: ndicapy holds the GIL while it waits
on the port (research/platform.md). No plant runs here, so each sensor follows
`devices.physics.em_field.standalone_path` at t = frame / 40 Hz, counted from process start.

Baud rate on the pty: after ``COMM`` the emulator writes OKAY at the old rate, then sets the
new rate on the pty (termios; master and slave share it on Linux). A pty cannot carry a
serial break, so a host that sets 9600 baud while the emulator runs faster is taken as a host
that re-opened the port after a break: the emulator resets to its power-up state. Bytes that
arrive while host and emulator disagree on any other rate are discarded (a real UART would
read garbage) -- disable with ``--no-baud-check``.

Fault and scenario options (times are seconds after the session's first TSTART):
``--unplug K:START:END``, ``--out-of-volume K:START:END``, ``--corrupt-every N``,
``--corrupt-probability P``, ``--command-corrupt-probability P``, ``--latency-ms``.
``--pace`` times the pty like a UART (10 bits per byte at the current rate), so that round
trips include the serial transfer a real Aurora has (a 4-sensor BX reply is 171 bytes, 15 ms
at 115200 baud).
"""

from __future__ import annotations

import argparse
import contextlib
import heapq
import itertools
import os
import select
import socket
import sys
import termios
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from devices.em_tracker.emulator import AuroraConfig, AuroraEmulator, EmFaults
from devices.physics.em_field import standalone_path
from hil.argtypes import non_negative_float, port, positive_float, probability
from hil.process import announce, stop_on_signals

_BAUD_CONST = {9600: termios.B9600, 19200: termios.B19200, 38400: termios.B38400,
               57600: termios.B57600, 115200: termios.B115200, 230400: termios.B230400,
               921600: termios.B921600}
_CONST_BAUD = {v: k for k, v in _BAUD_CONST.items()}


@dataclass(frozen=True)
class Window:
    """A fault window for sensor ``index`` from ``start_s`` to ``end_s`` after TSTART."""

    index: int
    start_s: float
    end_s: float


def _window(text: str) -> Window:
    try:
        k, a, b = text.split(":")
        return Window(int(k), float(a), float(b))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected K:START_S:END_S, got {text!r}") from None


@dataclass
class Session:
    """One host connection (the pty, or one TCP client) with its own emulator state."""

    emulator: AuroraEmulator
    fd: int | None = None
    sock: socket.socket | None = None
    is_pty: bool = False
    tstart_s: float | None = None
    discarded_bytes: int = 0
    unplugged: set[int] = field(default_factory=set)
    line_free_s: float = 0.0  # --pace: when the device's transmitter is idle again


def _standalone_poses(n: int) -> Callable[[float], list[tuple[np.ndarray, np.ndarray]]]:
    def source(t_s: float) -> list[tuple[np.ndarray, np.ndarray]]:
        return [standalone_path(t_s, sensor_index=k) for k in range(n)]
    return source


def _pty_baud(fd: int) -> int | None:
    return _CONST_BAUD.get(termios.tcgetattr(fd)[5])


def _set_pty_baud(fd: int, baud: int) -> None:
    const = _BAUD_CONST.get(baud)
    if const is None:
        return  # not representable on a pty (14400, 1228739): keep the line as is
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = const
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="hil serve em-tracker", description=__doc__.splitlines()[0])
    p.add_argument("--tcp", type=port, default=None, metavar="PORT",
                   help="also listen on TCP 127.0.0.1:PORT (0 = any free port)")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--link", default=None, metavar="PATH", help="symlink PATH -> pty slave")
    p.add_argument("--sensors", type=int, default=1, help="number of 6-DoF sensors (1..4)")
    p.add_argument("--rate-hz", type=positive_float, default=40.0)
    p.add_argument("--freeze-tag", default=AuroraConfig.freeze_tag,
                   help="VER 0 'Freeze Tag:' value ('AURORA Rev 007' makes sksurgery use TX)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--position-rms-mm", type=non_negative_float, default=0.7)
    p.add_argument("--orientation-rms-deg", type=non_negative_float, default=0.3)
    p.add_argument("--unplug", type=_window, action="append", default=[])
    p.add_argument("--out-of-volume", type=_window, action="append", default=[])
    p.add_argument("--corrupt-every", type=int, default=0)
    p.add_argument("--corrupt-probability", type=probability, default=0.0)
    p.add_argument("--command-corrupt-probability", type=probability, default=0.0)
    p.add_argument("--latency-ms", type=non_negative_float, default=0.0)
    p.add_argument("--no-baud-check", action="store_true")
    p.add_argument("--pace", action="store_true",
                   help="time the pty like a UART: 10 bits per byte at the current baud rate")
    return p


class Server:
    """select() loop over the pty master and TCP sockets; replies are written when due."""

    def __init__(self, args: argparse.Namespace) -> None:
        from devices.physics.em_field import EmNoise

        self.args = args
        self.config = AuroraConfig(
            n_sensors=args.sensors, rate_hz=args.rate_hz, freeze_tag=args.freeze_tag,
            noise=EmNoise(position_rms_mm=args.position_rms_mm,
                          orientation_rms_deg=args.orientation_rms_deg))
        self.faults = EmFaults(corrupt_reply_probability=args.corrupt_probability,
                               corrupt_command_probability=args.command_corrupt_probability,
                               corrupt_every_n=args.corrupt_every,
                               latency_s=args.latency_ms / 1000.0)
        self.t0 = time.monotonic()
        self._seeds = itertools.count(args.seed)
        self._queue: list[tuple[float, int, Session, bytes, int | None]] = []
        self._seq = itertools.count()
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)
        _set_pty_baud(self.slave, 9600)
        self.slave_path = os.ttyname(self.slave)
        self.pty_session = Session(self._emulator(), fd=self.master, is_pty=True)
        self.listener: socket.socket | None = None
        self.tcp_sessions: list[Session] = []
        if args.tcp is not None:
            self.listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            self.listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            self.listener.bind((args.host, args.tcp))
            self.listener.listen(4)

    def _emulator(self) -> AuroraEmulator:
        rng = np.random.default_rng(next(self._seeds))
        return AuroraEmulator(self.config, self.faults, rng,
                              pose_source=_standalone_poses(self.config.n_sensors))

    def now(self) -> float:
        return time.monotonic() - self.t0

    def link_urls(self) -> list[str]:
        """The ``link`` values a scenario can use: the pty, and the TCP port if there is one."""
        urls = [f"serial://{self.slave_path}"]
        if self.listener is not None:
            host, port = self.listener.getsockname()[:2]
            urls.append(f"socket://{host}:{port}")
        return urls

    def address_line(self) -> str:
        line = self.slave_path
        if self.listener is not None:
            host, port = self.listener.getsockname()[:2]
            line += f" socket://{host}:{port}"
        return line

    # -- faults on the time line -----------------------------------------------------------
    def _apply_schedule(self, s: Session, t: float) -> None:
        if s.tstart_s is None:
            return
        rel = t - s.tstart_s
        for w in self.args.unplug:
            if w.index >= self.config.n_sensors:
                continue
            inside = w.start_s <= rel < w.end_s
            if inside and w.index not in s.unplugged:
                s.emulator.unplug(w.index)
                s.unplugged.add(w.index)
            elif not inside and w.index in s.unplugged and rel >= w.end_s:
                s.emulator.replug(w.index)
                s.unplugged.discard(w.index)
        for w in self.args.out_of_volume:
            if w.index < self.config.n_sensors:
                s.emulator.set_out_of_volume(w.index, w.start_s <= rel < w.end_s)

    # -- I/O -------------------------------------------------------------------------------
    def _on_bytes(self, s: Session, data: bytes) -> None:
        t = self.now()
        emu = s.emulator
        if s.is_pty and not self.args.no_baud_check:
            host_baud = _pty_baud(self.master)
            if host_baud is not None and host_baud != emu.baud:
                if host_baud == 9600:
                    emu.reset()  # host re-opened the port (break substitute, see module doc)
                    s.tstart_s = None
                else:
                    s.discarded_bytes += len(data)
                    return
        self._apply_schedule(s, t)
        baud = emu.baud  # replies go out at the rate in force when the command arrived
        for out in emu.receive(data, t):
            due = t + out.delay_s
            if self.args.pace and s.is_pty:
                start = max(due + len(data) * 10.0 / baud, s.line_free_s)
                s.line_free_s = due = start + len(out.data) * 10.0 / baud
            heapq.heappush(self._queue, (due, next(self._seq), s, out.data, out.new_baud))
        if emu.tracking and s.tstart_s is None:
            s.tstart_s = t

    def _flush_due(self) -> None:
        t = self.now()
        while self._queue and self._queue[0][0] <= t:
            _, _, s, data, new_baud = heapq.heappop(self._queue)
            try:
                if s.fd is not None:
                    os.write(s.fd, data)
                elif s.sock is not None:
                    s.sock.sendall(data)
            except OSError:
                continue
            if new_baud is not None and s.is_pty:
                _set_pty_baud(self.master, new_baud)

    def serve_forever(self, stop: threading.Event) -> None:
        while not stop.is_set():
            rlist: list[int | socket.socket] = [self.master]
            if self.listener is not None:
                rlist.append(self.listener)
            rlist += [s.sock for s in self.tcp_sessions if s.sock is not None]
            timeout = 0.05
            if self._queue:
                timeout = max(0.0, min(timeout, self._queue[0][0] - self.now()))
            try:
                ready, _, _ = select.select(rlist, [], [], timeout)
            except InterruptedError:
                continue
            for r in ready:
                if r is self.master:
                    try:
                        data = os.read(self.master, 4096)
                    except OSError:
                        time.sleep(0.01)
                        continue
                    self._on_bytes(self.pty_session, data)
                elif r is self.listener:
                    conn, _ = self.listener.accept()
                    conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                    self.tcp_sessions.append(Session(self._emulator(), sock=conn))
                else:
                    s = next(x for x in self.tcp_sessions if x.sock is r)
                    try:
                        data = r.recv(4096)  # type: ignore[union-attr]
                    except OSError:
                        data = b""
                    if not data:
                        r.close()  # type: ignore[union-attr]
                        self.tcp_sessions.remove(s)
                        continue
                    self._on_bytes(s, data)
            self._flush_due()

    def close(self) -> None:
        for s in self.tcp_sessions:
            if s.sock is not None:
                s.sock.close()
        if self.listener is not None:
            self.listener.close()
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    if not 1 <= args.sensors <= 4:
        print("hil serve em-tracker: --sensors must be 1..4", file=sys.stderr)
        return 2
    try:
        server = Server(args)
    except OSError as exc:
        print(f"hil serve em-tracker: cannot open the transport: {exc}", file=sys.stderr)
        return 2
    stop = stop_on_signals()
    if args.link:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(args.link)
        os.symlink(server.slave_path, args.link)
    announce(server.address_line())
    for url in server.link_urls():
        announce(f'link = "{url}"  # [devices.NAME] of type ndi_aurora')
    try:
        server.serve_forever(stop)
    finally:
        server.close()
        if args.link:
            with contextlib.suppress(OSError):
                os.unlink(args.link)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
