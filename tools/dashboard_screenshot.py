#!/usr/bin/env python3
"""Dev tool: screenshot of the live dashboard (`hil run SCENARIO --serve`) in headless Chromium.

    .venv/bin/python tools/dashboard_screenshot.py [--scenario scenarios/ch6-occlusion.toml]
        [--out docs/dashboard.png] [--set duration_s=20] [--rrd saved.rrd]

Starts ``hil run ... --serve`` (viewer on 127.0.0.1 only), or ``hil view saved.rrd`` with
``--rrd``, waits until the run has finished and the viewer serves it, points Debian's
``chromium`` at the printed URL, then stops hil with Ctrl-C (which stops its viewer child).
``--max-kb`` re-encodes the PNG with a reduced palette when it is larger (needs Pillow, which
matplotlib brings). Needs ``apt-get install -y chromium``; no test uses it.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SERVING = re.compile(r"dashboard: serving (http://127\.0\.0\.1:\d+/\S+)")


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default=str(ROOT / "scenarios" / "ch6-occlusion.toml"))
    p.add_argument("--rrd", help="serve this saved recording (hil view) instead of a run")
    p.add_argument("--out", default=str(ROOT / "docs" / "dashboard.png"))
    p.add_argument("--set", dest="overrides", action="append", default=[])
    p.add_argument("--window-size", default="1600,1000")
    p.add_argument("--max-kb", type=float, default=400.0,
                   help="re-encode the PNG with fewer colours when it is larger (kB)")
    p.add_argument("--wait-s", type=float, default=40.0,
                   help="real seconds to let the wasm viewer load and stream before the shot")
    args = p.parse_args()
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        print("error: no chromium (apt-get install -y chromium)", file=sys.stderr)
        return 2
    hil = str(ROOT / ".venv" / "bin" / "hil")
    cmd = [hil, "view", args.rrd] if args.rrd else [
        hil, "run", args.scenario, "--serve", *(a for s in args.overrides for a in ("--set", s))]
    run = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True,
                           start_new_session=True)
    try:
        url = _wait_for_url(run, timeout_s=600)
        print(f"dashboard at {url}")
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as profile:
            flags = ["--headless", "--no-sandbox", "--disable-gpu",
                     "--disable-background-networking", "--no-first-run",
                     "--enable-unsafe-swiftshader", f"--user-data-dir={profile}",
                     f"--window-size={args.window_size}"]
            out.write_bytes(_shrink(_screenshot(chromium, flags, url, args.wait_s),
                                    int(args.max_kb * 1000)))
        print(f"screenshot -> {out} ({out.stat().st_size / 1000:.0f} kB)")
        return 0
    finally:
        if run.poll() is None:
            os.killpg(run.pid, signal.SIGINT)  # hil's own group: hil stops its viewer child
            try:
                run.wait(20)
            except subprocess.TimeoutExpired:
                run.kill()
                run.wait(5)


def _screenshot(chromium: str, flags: list[str], url: str, wait_s: float) -> bytes:
    """PNG of ``url`` after ``wait_s`` real seconds, over the DevTools pipe (fd 3 in, 4 out).

    ``--screenshot`` alone shoots at the load event (virtual time does not wait for the wasm
    viewer to compile), so the page is driven through the DevTools protocol instead.
    """
    to_chrome_r, to_chrome_w = os.pipe()
    from_chrome_r, from_chrome_w = os.pipe()

    def child_fds() -> None:
        os.dup2(to_chrome_r, 3)
        os.dup2(from_chrome_w, 4)

    proc = subprocess.Popen([chromium, *flags, "--remote-debugging-pipe", url],
                            pass_fds=(to_chrome_r, from_chrome_w, 3, 4), preexec_fn=child_fds,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(to_chrome_r)
    os.close(from_chrome_w)
    buf = b""
    ids = iter(range(1, 1000))

    def call(method: str, session: str | None = None, **params: object) -> dict:
        nonlocal buf
        msg_id = next(ids)
        msg: dict[str, object] = {"id": msg_id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(to_chrome_w, json.dumps(msg).encode() + b"\0")
        while True:
            while b"\0" not in buf:
                chunk = os.read(from_chrome_r, 1 << 20)
                if not chunk:
                    raise SystemExit(f"error: chromium closed the DevTools pipe ({method})")
                buf += chunk
            raw, buf = buf.split(b"\0", 1)
            reply = json.loads(raw)
            if reply.get("id") == msg_id:
                if "error" in reply:
                    raise SystemExit(f"error: chromium {method}: {reply['error']}")
                return dict(reply.get("result", {}))

    try:
        page = next(t for t in call("Target.getTargets")["targetInfos"] if t["type"] == "page")
        session = call("Target.attachToTarget", targetId=page["targetId"],
                       flatten=True)["sessionId"]
        time.sleep(wait_s)
        shot = call("Page.captureScreenshot", session, format="png")["data"]
        call("Browser.close")
        return base64.b64decode(shot)
    finally:
        os.close(to_chrome_w)
        os.close(from_chrome_r)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)


def _shrink(png: bytes, max_bytes: int) -> bytes:
    """``png`` as is when small enough, else re-encoded with a 256- then 128-colour palette."""
    if len(png) <= max_bytes:
        return png
    import io

    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    for colours in (256, 128, 64):
        buf = io.BytesIO()
        image.quantize(colours, dither=Image.Dither.NONE).save(buf, "PNG", optimize=True)
        if buf.tell() <= max_bytes:
            break
    return buf.getvalue()


def _wait_for_url(run: subprocess.Popen[str], timeout_s: float) -> str:
    assert run.stderr is not None
    deadline = time.monotonic() + timeout_s
    for line in run.stderr:
        found = SERVING.search(line)
        if found:
            return found.group(1)
        if time.monotonic() > deadline:
            break
    raise SystemExit(f"error: hil run --serve printed no URL (exit {run.poll()})")


if __name__ == "__main__":
    raise SystemExit(main())
