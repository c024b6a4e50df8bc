"""The rerun viewer as a child process: the web viewer on 127.0.0.1 only, or the native one.

The rerun CLI binary (shipped in the ``rerun_cli`` package) is started directly, in its own
session, so it is one process that `WebViewer.stop` ends by its PID. Rerun's analytics are
turned off (``rerun analytics disable``, its documented switch) before the first use, unless
``HIL_RERUN_ANALYTICS=1``.
"""

from __future__ import annotations

import json
import os
import queue
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import quote

from hil.errors import HilError

HOST = "127.0.0.1"
READY_TIMEOUT_S = 20.0


def rerun_binary() -> str:
    """Path of the rerun CLI binary of the installed rerun-sdk."""
    import rerun_cli

    exe = Path(rerun_cli.__file__).parent / ("rerun.exe" if sys.platform == "win32" else "rerun")
    if not exe.exists():
        raise HilError(f"rerun viewer: no rerun binary at {exe} (reinstall rerun-sdk)")
    return str(exe)


def _analytics_config() -> Path:
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "rerun" / "analytics.json"


def analytics_off() -> None:
    """Switch rerun's analytics off unless the user opted in (``HIL_RERUN_ANALYTICS=1``)."""
    if os.environ.get("HIL_RERUN_ANALYTICS") == "1":
        return
    try:
        if json.loads(_analytics_config().read_text()).get("analytics_enabled") is False:
            return
    except (OSError, ValueError):
        pass
    try:
        subprocess.run([rerun_binary(), "analytics", "disable"], stdout=subprocess.DEVNULL,
                       stderr=subprocess.DEVNULL, timeout=30, check=False)
    except (OSError, subprocess.TimeoutExpired) as exc:
        raise HilError(f"rerun: could not turn analytics off ({exc})") from None


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


class WebViewer:
    """``rerun [FILES] --serve-web --bind 127.0.0.1``: a gRPC proxy + the web viewer.

    ``url`` is the page to open; ``grpc_url`` is where an SDK sends a live recording.
    """

    def __init__(self, files: list[str] | None = None, *, web_port: int = 0,
                 memory_limit: str = "1GiB") -> None:
        analytics_off()
        self.web_port = web_port or free_port()
        self.grpc_port = free_port()
        cmd = [rerun_binary(), *(files or []), "--serve-web", "--bind", HOST,
               "--web-viewer-port", str(self.web_port), "--port", str(self.grpc_port),
               "--server-memory-limit", memory_limit, "--memory-limit", memory_limit]
        self.process = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        stdin=subprocess.DEVNULL, start_new_session=True,
                                        text=True, errors="replace")
        self._lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()
        try:
            self._wait_ready()
        except BaseException:
            self.stop()
            raise

    @property
    def grpc_url(self) -> str:
        return f"rerun+http://{HOST}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def _read(self) -> None:
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self._lines.put(line)

    def _wait_ready(self) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        seen: list[str] = []
        while time.monotonic() < deadline:
            try:
                line = self._lines.get(timeout=0.2)
            except queue.Empty:
                if self.process.poll() is not None:
                    break
                continue
            seen.append(line.strip())
            if "Hosting a web-viewer" in line:
                return
        tail = " | ".join(seen[-3:]) or "no output"
        raise HilError(f"rerun web viewer did not start on {HOST}:{self.web_port} ({tail})")

    def stop(self, timeout_s: float = 5.0) -> None:
        """End the viewer process (by its PID) and wait for it."""
        if self.process.poll() is not None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout_s)

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def native_viewer(files: list[str], memory_limit: str) -> int:
    """Open the native viewer on ``files`` and wait until it is closed."""
    analytics_off()
    process = subprocess.Popen([rerun_binary(), *files, "--memory-limit", memory_limit],
                               start_new_session=True)
    try:
        return process.wait()
    finally:
        if process.poll() is None:
            process.terminate()
            process.wait(5)
