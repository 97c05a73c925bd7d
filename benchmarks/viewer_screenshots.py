"""What a person sees first when they open a recording in rerun's web viewer: a screenshot of each.

    python benchmarks/viewer_screenshots.py [--out DIR]      # needs chromium (Debian: apt-get install chromium)

Records a `batch` (500 vehicles, H2, seed 3, dt = 0.05: the fleet tabs) and a small `tune` (the tuning
tab), serves each with `rerun --serve-web`, loads the web viewer in headless chromium (software WebGL:
SwiftShader) and saves the page after `--wait` seconds (DevTools' Page.captureScreenshot; chromium's own
--screenshot fires before the viewer's bundle has loaded) as DIR/batch.png and DIR/tune.png
(default DIR: benchmarks/results/screenshots). tests/test_viewer.py runs it in the slow suite where
chromium is installed, and skips it, saying so, where it is not.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BROWSERS = ("chromium", "chromium-browser", "google-chrome")
RECORDINGS = {
    "batch": ["batch", "--samples", "500", "--controller", "h2", "--seed", "3", "--dt", "0.05"],
    "tune": ["tune", "--samples", "16", "--held-out", "16", "--max-iterations", "2", "--landscape", "off"],
}
"""The recordings looked at, as `remus-jax` arguments."""


def browser() -> str | None:
    """The chromium on PATH, or None."""
    return next((path for path in map(shutil.which, BROWSERS) if path), None)


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def record(name: str, folder: Path) -> Path:
    """Run the command into `folder` and return its run.rrd."""
    argv = [sys.executable, "-m", "experiments.cli", *RECORDINGS[name], "--out", str(folder)]
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True)
    if done.returncode not in (0, 3):
        raise SystemExit(f"{' '.join(argv)} failed:\n{done.stderr[-2000:]}")
    return folder / "run.rrd"


def _websocket(url: str) -> socket.socket:
    """A client websocket to `url` (ws://host:port/path): the handshake only; frames by `_send` and `_receive`."""
    host, _, path = url.removeprefix("ws://").partition("/")
    name, _, port = host.partition(":")
    connection = socket.create_connection((name, int(port)), timeout=120)
    key = base64.b64encode(os.urandom(16)).decode()
    connection.sendall((f"GET /{path} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                        f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
    response = b""
    while b"\r\n\r\n" not in response:
        response += connection.recv(4096)
    if b" 101 " not in response.split(b"\r\n", 1)[0]:
        raise SystemExit(f"the browser refused the DevTools connection: {response[:200]!r}")
    return connection


def _send(connection: socket.socket, text: str) -> None:
    payload, mask = text.encode(), os.urandom(4)
    header = bytes([0x81]) + (bytes([0x80 | len(payload)]) if len(payload) < 126 else
                              bytes([0x80 | 126]) + struct.pack(">H", len(payload)))
    connection.sendall(header + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(payload)))


def _exactly(connection: socket.socket, count: int) -> bytes:
    data = b""
    while len(data) < count:
        chunk = connection.recv(count - len(data))
        if not chunk:
            raise SystemExit("the DevTools connection closed")
        data += chunk
    return data


def _receive(connection: socket.socket) -> str:
    """One whole message (continuation frames joined)."""
    message = b""
    while True:
        first, second = _exactly(connection, 2)
        length = second & 0x7F
        if length == 126:
            length = struct.unpack(">H", _exactly(connection, 2))[0]
        elif length == 127:
            length = struct.unpack(">Q", _exactly(connection, 8))[0]
        message += _exactly(connection, length)
        if first & 0x80:
            return message.decode()


def screenshot(recording: Path, image: Path, wait_s: float, chromium: str) -> None:
    """Serve `recording` in the web viewer, load it in headless chromium and, after `wait_s` of real time,
    save the page (DevTools' Page.captureScreenshot)."""
    web, grpc, devtools = free_port(), free_port(), free_port()
    server = subprocess.Popen([shutil.which("rerun") or "rerun", "--serve-web", "--web-viewer-port", str(web),
                               "--port", str(grpc), str(recording)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    url = f"http://127.0.0.1:{web}?url=rerun%2Bhttp%3A%2F%2Flocalhost%3A{grpc}%2Fproxy"
    profile = tempfile.TemporaryDirectory()
    browser_process = None
    try:
        time.sleep(3)
        browser_process = subprocess.Popen(
            [chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
             f"--user-data-dir={profile.name}", "--window-size=1600,1000", f"--remote-debugging-port={devtools}", url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        pages = None
        for _ in range(60):
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{devtools}/json", timeout=5) as answer:
                    pages = [page for page in json.load(answer) if page.get("type") == "page"]
                if pages:
                    break
            except OSError:
                pass
            time.sleep(1)
        if not pages:
            raise SystemExit("headless chromium opened no page")
        time.sleep(wait_s)
        connection = _websocket(pages[0]["webSocketDebuggerUrl"])
        _send(connection, json.dumps({"id": 1, "method": "Page.captureScreenshot", "params": {"format": "png"}}))
        while True:
            reply = json.loads(_receive(connection))
            if reply.get("id") == 1:
                break
        connection.close()
        image.write_bytes(base64.b64decode(reply["result"]["data"]))
    finally:
        # Each in a session of its own: `rerun` is a launcher whose viewer server is its child, and chromium
        # starts helpers; ending the whole group leaves none of them running.
        for process in (browser_process, server):
            if process is not None:
                try:
                    os.killpg(process.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
                process.wait(timeout=20)
        profile.cleanup()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "screenshots")
    parser.add_argument("--wait", type=float, default=60.0, help="seconds the page loads before the shot")
    args = parser.parse_args()
    chromium = browser()
    if chromium is None:
        raise SystemExit(f"no chromium on PATH (looked for {', '.join(BROWSERS)}); e.g. apt-get install chromium")
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        for name in RECORDINGS:
            image = args.out / f"{name}.png"
            screenshot(record(name, Path(scratch) / name), image, args.wait, chromium)
            print(f"{name}: {image} ({image.stat().st_size if image.exists() else 0} bytes)", flush=True)
    os.sync()


if __name__ == "__main__":
    main()
