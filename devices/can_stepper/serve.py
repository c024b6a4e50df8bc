"""``hil serve stepper --can URL [--nodes N]``: CiA 402 drives on a CAN bus, in the foreground.

The drives (node ids 1..N) join the bus of ``--can`` (``socketcand://127.0.0.1:PORT/can0``
through ``hil can-hub``, or ``virtual://CHANNEL`` in one process) and run on wall-clock time:
every received frame is handled at once, and the motion is advanced every ``TICK_S``.
Ctrl-C / SIGTERM stops cleanly with exit code 0. If the hub goes away (its TCP connection is
closed) the drives stop with a message and exit code 1: a run-time failure of the bus, like any
other CAN error here (exit code 2 is kept for bad command-line usage, found before starting).
"""

from __future__ import annotations

import argparse
import socket
import sys
import threading
import time

import can

from devices.can_stepper import codec
from devices.can_stepper.codec import CanFrame
from devices.can_stepper.emulator import DriveBus, EmulatorFaults
from hil.argtypes import non_negative_float
from hil.errors import HilError
from hil.links.can import open_bus
from hil.process import announce, stop_on_signals

TICK_S = 1e-3
#: How often the hub connection is checked for end-of-stream while the bus is quiet (s).
HUB_CHECK_S = 0.1


class HubGone(Exception):
    """The socketcand server closed the connection."""


def _hub_socket(bus: can.BusABC) -> socket.socket | None:
    """The TCP socket of a python-can socketcand bus (None for other interfaces).

    python-can offers no public handle or end-of-stream signal: after the server closes, its
    ``recv`` returns None at once, forever (a busy loop). The attribute is its private one.
    """
    sock = getattr(bus, "_SocketCanDaemonBus__socket", None)
    return sock if isinstance(sock, socket.socket) else None


def _hub_gone(exc: BaseException) -> bool:
    """Whether an error means the server went away (end of stream, broken pipe, reset)."""
    gone = (HubGone, BrokenPipeError, ConnectionResetError, ConnectionAbortedError)
    return isinstance(exc, gone) or isinstance(exc.__cause__, gone)


def hub_closed(sock: socket.socket) -> bool:
    """True if the peer closed the connection (end of stream, or reset), without reading."""
    try:
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True


def to_message(frame: CanFrame) -> can.Message:
    return can.Message(arbitration_id=frame.can_id, data=frame.data,
                       is_extended_id=frame.extended, is_remote_frame=frame.rtr)


def from_message(msg: can.Message) -> CanFrame:
    return CanFrame(msg.arbitration_id, bytes(msg.data[: msg.dlc]), msg.is_extended_id,
                    msg.is_remote_frame)


def run_drives(bus: can.BusABC, drives: DriveBus, stop: threading.Event) -> None:
    """Serve ``drives`` on ``bus`` until ``stop`` is set (wall-clock time from now)."""
    t0 = time.monotonic()

    def send(frames: list[CanFrame]) -> None:
        for f in frames:
            bus.send(to_message(f))

    send(drives.boot(0.0))
    next_tick = TICK_S
    sock = _hub_socket(bus)
    next_check = HUB_CHECK_S
    while not stop.is_set():
        now = time.monotonic() - t0
        msg = bus.recv(timeout=max(0.0, next_tick - now))
        now = time.monotonic() - t0
        if msg is None and sock is not None and now >= next_check:
            if hub_closed(sock):
                raise HubGone
            next_check = now + HUB_CHECK_S
        if msg is not None and not msg.is_error_frame:
            try:
                frame = from_message(msg)
            except codec.CanFrameError:
                drives.bad_frames += 1
            else:
                send(drives.handle(frame, now))
        if now >= next_tick:
            send(drives.advance(now))
            next_tick = now + TICK_S


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil serve stepper", description=__doc__.splitlines()[0])
    parser.add_argument("--can", default="socketcand://127.0.0.1:29536/can0",
                        help="bus URL: socketcand://HOST:PORT/CHANNEL or virtual://CHANNEL")
    parser.add_argument("--nodes", type=int, default=3, help="number of drives (ids 1..N)")
    parser.add_argument("--load", type=non_negative_float, default=0.0,
                        help="load torque / holding torque of every drive (>= 1 stalls)")
    parser.add_argument("--silent-after", type=non_negative_float, default=None, metavar="S",
                        help="stop sending anything after S seconds (heartbeat loss)")
    args = parser.parse_args(argv)
    if not 1 <= args.nodes <= 127:
        print(f"serve stepper: --nodes must be 1..127, got {args.nodes}", file=sys.stderr)
        return 2
    try:
        bus = open_bus(args.can)
    except HilError as exc:
        print(f"serve stepper: {exc}", file=sys.stderr)
        return 2
    faults = EmulatorFaults(load_fraction=args.load, silent_after_s=args.silent_after)
    drives = DriveBus(args.nodes, faults=faults)
    stop = stop_on_signals()
    announce(f"stepper: {args.nodes} CiA 402 drives (node ids 1..{args.nodes}) on {args.can}")
    announce(f'link = "{args.can}"  # [devices.NAME] of type cia402_drives')
    try:
        run_drives(bus, drives, stop)
    except (HubGone, can.CanError, OSError) as exc:
        if _hub_gone(exc):
            print(f"serve stepper: the CAN hub at {args.can} closed the connection (hub "
                  "stopped?); the drives stop", file=sys.stderr)
            return 1
        print(f"serve stepper: bus error ({exc})", file=sys.stderr)
        return 1
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
