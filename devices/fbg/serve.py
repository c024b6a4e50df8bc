"""``hil serve fbg``: the SmartScan emulator as its own process, streaming real UDP datagrams.

    hil serve fbg [--dest HOST:PORT] [--rate HZ] [--maintenance-port P] [--fiber NAME] ...

Sends continuous peak data to 127.0.0.1:30002 (the SmartScan host data port) from a socket
bound to 127.0.0.1:30070 (the interrogator's maintenance port), where it also receives
maintenance messages and answers each one to its sender. Prints one line saying both.

No plant runs in this process, so the fiber follows a documented demo motion: a constant-
curvature bend whose bend angle swings sinusoidally, theta(t) = 60° sin(2 pi t / 4 s), while
the bending plane turns slowly, phi(t) = 2 pi t / 20 s, with t the UTC scan timestamp of the
datagram (so any client can recompute the expected wavelengths from the packet alone).
Ctrl-C or SIGTERM stops it with exit status 0.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import select
import socket
import sys
import threading
import time

import numpy as np

from devices.fbg import codec
from devices.fbg.emulator import (
    FbgEmulator,
    FbgEmulatorConfig,
    FbgEmulatorState,
    FbgFaults,
    scan_interval_us,
)
from devices.physics.fiber import FIBERS, CurvatureProfile
from hil.argtypes import non_negative_float, port, probability
from hil.process import announce, stop_on_signals

#: Backbone length of the demo motion per fiber (mm): the 90 mm pneumatic robot, the 63.4 mm
#: bendable catheter section.
DEMO_LENGTH_MM = {"helical_16": 90.0, "multicore_3x21": 63.4}
DEMO_BEND_DEG = 60.0
DEMO_BEND_PERIOD_S = 4.0
DEMO_PHI_PERIOD_S = 20.0


def demo_profile(fiber: str, t_s: float) -> CurvatureProfile:
    """The stand-alone demo bend at time ``t_s`` (s, UTC): a CC arc (see the module doc)."""
    length = DEMO_LENGTH_MM[fiber]
    bend = math.radians(DEMO_BEND_DEG) * math.sin(
        2 * math.pi * math.fmod(t_s, DEMO_BEND_PERIOD_S) / DEMO_BEND_PERIOD_S)
    phi = 2 * math.pi * math.fmod(t_s, DEMO_PHI_PERIOD_S) / DEMO_PHI_PERIOD_S
    return CurvatureProfile.constant(bend / length, phi, length)


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    return host or "127.0.0.1", int(port)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="hil serve fbg", description=__doc__.split("\n\n")[0])
    ap.add_argument("--dest", type=_host_port, default=("127.0.0.1", codec.DATA_PORT),
                    help="where peak datagrams go (default 127.0.0.1:30002)")
    ap.add_argument("--rate", type=float, default=1000.0, help="scan rate Hz (<= 5000)")
    ap.add_argument("--maintenance-port", type=port, default=codec.MAINTENANCE_PORT,
                    help="UDP port for maintenance messages (default 30070; 0 = any free)")
    ap.add_argument("--bind", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    ap.add_argument("--fiber", choices=sorted(FIBERS), default="helical_16")
    ap.add_argument("--scans-per-datagram", type=int, default=0, help="0 = most that fit")
    ap.add_argument("--noise-pm", type=non_negative_float, default=1.0,
                    help="wavelength noise RMS (pm)")
    ap.add_argument("--temperature-drift", type=float, default=0.0, help="°C per second")
    ap.add_argument("--drop", type=probability, default=0.0, help="datagram drop probability")
    ap.add_argument("--duplicate", type=probability, default=0.0, help="duplicate probability")
    ap.add_argument("--reorder", type=probability, default=0.0, help="reorder probability")
    ap.add_argument("--stuck-channel", type=int, default=-1, help="channel whose peaks freeze")
    ap.add_argument("--standby", action="store_true", help="start in standby (no data)")
    ap.add_argument("--duration", type=non_negative_float, default=0.0,
                    help="stop after S seconds (0: never)")
    ap.add_argument("--seed", type=int, default=0, help="noise/fault seed")
    return ap


def main(argv: list[str]) -> int:
    """Run the emulator until Ctrl-C, SIGTERM or --duration; returns the exit status."""
    args = build_parser().parse_args(argv)
    try:
        config = FbgEmulatorConfig(
            fiber=args.fiber, scan_interval_us=scan_interval_us(args.rate),
            scans_per_datagram=args.scans_per_datagram, noise_pm=args.noise_pm,
            temperature_drift_c_per_s=args.temperature_drift,
            start_state=codec.STATE_STANDBY if args.standby else codec.STATE_OPERATIONAL,
            faults=FbgFaults(args.drop, args.duplicate, args.reorder, args.stuck_channel))
    except (ValueError, codec.FbgPacketError) as exc:
        print(f"hil serve fbg: {exc}", file=sys.stderr)
        return 2
    try:  # an unknown host would drop every datagram silently (the sends' errors are ignored)
        socket.getaddrinfo(args.dest[0], args.dest[1], socket.AF_INET, socket.SOCK_DGRAM)
    except OSError as exc:
        print(f"hil serve fbg: --dest {args.dest[0]}:{args.dest[1]}: cannot resolve the host "
              f"({exc})", file=sys.stderr)
        return 2
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((args.bind, args.maintenance_port))
    except OSError as exc:
        print(f"hil serve fbg: cannot bind {args.bind}:{args.maintenance_port}: {exc}",
              file=sys.stderr)
        sock.close()
        return 2
    sock.setblocking(False)
    stop = stop_on_signals()
    emu = FbgEmulator(config)
    st = emu.initial_state()
    rng = np.random.default_rng(args.seed)
    host, port = sock.getsockname()[:2]
    dest = args.dest
    announce(f"fbg: SmartScan peak data -> udp://{dest[0]}:{dest[1]}; maintenance <- "
             f"udp://{host}:{port}; {args.fiber} {st.channels}x{st.gratings}, "
             f"{1e6 / st.scan_interval_us:g} Hz scan, {st.scans_per_datagram} scans/datagram, "
             f"{'standby' if args.standby else 'operational'}")
    announce(f'link = "udp://{dest[0]}:{dest[1]}?remote={host}:{port}"  # [devices.NAME] of type '
             'fbg_interrogator')
    try:
        _serve(sock, dest, emu, st, rng, args.fiber, args.duration, stop)
    finally:
        sock.close()
        print(f"fbg: stopped after {st.datagrams_sent} datagrams ({st.dropped} dropped, "
              f"{st.duplicated} duplicated, {st.reordered} reordered)", file=sys.stderr,
              flush=True)
    return 0


def _serve(sock: socket.socket, dest: tuple[str, int], emu: FbgEmulator,
           st: FbgEmulatorState, rng: np.random.Generator, fiber: str, duration_s: float,
           stop: threading.Event) -> None:
    t_start = time.time()
    next_us = int(t_start * 1e6)
    clean = emu.clean_wavelengths_nm(None)
    while not stop.is_set():
        now = time.time()
        if duration_s > 0 and now - t_start >= duration_s:
            return
        now_us = int(now * 1e6)
        while next_us <= now_us:
            t_scan = next_us * 1e-6
            if st.transmitting and st.scan_index % st.tx_every_n_scans == 0:
                clean = emu.clean_wavelengths_nm(demo_profile(fiber, t_scan))
            for data in emu.scan(st, t_scan, clean, rng):
                # OSError: e.g. an ICMP port-unreachable from an earlier send
                with contextlib.suppress(OSError):
                    sock.sendto(data, dest)
            next_us += st.scan_interval_us
        if st.transmitting:
            left = (st.scans_per_datagram - len(st.batch)) * st.tx_every_n_scans
            wait = (next_us + (left - 1) * st.scan_interval_us) * 1e-6 - time.time()
        else:
            wait = 0.05
        readable, _, _ = select.select([sock], [], [], min(max(wait, 0.0), 0.05))
        if readable:
            _maintenance(sock, emu, st)


def _maintenance(sock: socket.socket, emu: FbgEmulator, st: FbgEmulatorState) -> None:
    for _ in range(64):
        try:
            data, peer = sock.recvfrom(codec.MAINT_MAX_BYTES + 64)
        except (BlockingIOError, InterruptedError):
            return
        except OSError:  # ICMP errors from earlier sends surface here on Linux
            continue
        reply = emu.handle_maintenance(st, data)
        if reply is not None:
            with contextlib.suppress(OSError):
                sock.sendto(reply, peer)


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
