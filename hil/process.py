"""Emulators as their own processes: start one, read where it listens, stop it cleanly.

Used by `hil serve` emulators (signal handling), by ``hil bench`` and by the integration tests,
which all start ``python -m devices.<family>.serve ...`` and read its first printed line.
"""

from __future__ import annotations

import contextlib
import selectors
import signal
import subprocess
import sys
import threading
from collections.abc import Iterator

from hil.errors import HilError


def spawn_module(module: str, *args: str, what: str = "", deadline_s: float = 10.0,
                 stderr: int | None = None) -> tuple[subprocess.Popen[str], str]:
    """Start ``python -m module args``; return it and the first line it prints (stripped).

    Raises HilError (and stops the process) if no line arrives within ``deadline_s``.
    """
    proc = subprocess.Popen([sys.executable, "-m", module, *args], stdout=subprocess.PIPE,
                            stderr=stderr, text=True)
    assert proc.stdout is not None
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        ready = sel.select(deadline_s)
    line = proc.stdout.readline().strip() if ready else ""
    if not line:
        stop_process(proc)
        raise HilError(f"{what or module}: printed no address within {deadline_s} s "
                       f"(exit code {proc.returncode})")
    return proc, line


def stop_process(proc: subprocess.Popen[str], timeout_s: float = 5.0) -> int | None:
    """SIGTERM, wait, then SIGKILL if needed; returns the exit code."""
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout_s)
    return proc.returncode


@contextlib.contextmanager
def served(module: str, *args: str, what: str = "", deadline_s: float = 10.0,
           stderr: int | None = None) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """``with served("devices.fbg.serve", "--dest", ...) as (proc, line):`` — always stopped."""
    proc, line = spawn_module(module, *args, what=what, deadline_s=deadline_s, stderr=stderr)
    try:
        yield proc, line
    finally:
        stop_process(proc)


def stop_on_signals() -> threading.Event:
    """An event set by SIGINT or SIGTERM, so a `hil serve` loop can end cleanly (exit 0)."""
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    return stop


def announce(line: str) -> None:
    """Print where to connect, flushed at once (clients wait for this line)."""
    print(line, flush=True)
