"""The Rerun web viewer, served by ``cpuav view --serve`` on a flight, opened in headless Chromium.

Slow (``make test-all``): needs the viewer extra, playwright (PyPI) and Debian's ``chromium``.
It asserts that the page loads the viewer and the recording without errors and writes the
screenshot that docs/devkit.md shows (docs/img/rerun_view.png).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("rerun", reason="the viewer extra (rerun-sdk) is not installed")
sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    # Without a GPU, WebGL needs SwiftShader, which Chromium 137+ enables only on request.
    "--enable-unsafe-swiftshader",
]
#: Console errors of the viewer's own calls out (analytics, the welcome screen's example list):
#: this machine has no network; they do not concern the recording.
OFFLINE = ("ERR_NAME_NOT_RESOLVED", "Failed to fetch")
WEB_PORT, WS_PORT = 9090, 9877  # rerun.serve_web's defaults
SCREENSHOT = Path(__file__).resolve().parents[2] / "docs" / "img" / "rerun_view.png"


def _wait_for_port(port: int, process: subprocess.Popen, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if process.poll() is not None:
            raise AssertionError(f"cpuav view --serve exited with {process.returncode}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.5)
    raise AssertionError(f"nothing listens on port {port} after {timeout_s} s")


@pytest.mark.slow
@pytest.mark.skipif(not Path(CHROMIUM).exists(), reason="Debian's chromium is not installed")
def test_web_viewer_loads_the_recording(tiny_dataset: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
    server = subprocess.Popen(
        [sys.executable, "-m", "coperception_uavs", "view", str(tiny_dataset), "--serve"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        _wait_for_port(WEB_PORT, server)
        _wait_for_port(WS_PORT, server)
        errors = _open_and_screenshot(f"http://127.0.0.1:{WEB_PORT}/?url=ws://127.0.0.1:{WS_PORT}")
    finally:
        server.terminate()
        output = server.communicate(timeout=30)[0]
    assert not errors, f"page errors: {errors}\nserver: {output[-2000:]}"
    assert SCREENSHOT.stat().st_size > 100_000


def _open_and_screenshot(url: str) -> list[str]:
    """Open ``url``, wait for the viewer's canvas and its connection to the recording's stream,
    screenshot; returns the page's errors (uncaught exceptions, console errors but OFFLINE's)."""
    errors: list[str] = []
    messages: list[str] = []

    def on_console(message) -> None:
        messages.append(message.text)
        if message.type == "error" and not any(o in message.text for o in OFFLINE):
            errors.append(message.text)

    with sync_api.sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        page = browser.new_page(viewport={"width": 1280, "height": 720})
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("console", on_console)
        page.goto(url, wait_until="load", timeout=120_000)
        page.wait_for_selector("canvas", timeout=120_000)
        for _ in range(120):
            if any("established" in m and "9877" in m for m in messages):
                break
            page.wait_for_timeout(1_000)
        else:
            errors.append("the viewer never connected to the recording's stream")
        page.wait_for_timeout(30_000)  # the wasm viewer receives the recording, then draws it
        SCREENSHOT.parent.mkdir(parents=True, exist_ok=True)
        page.screenshot(path=str(SCREENSHOT), timeout=240_000)
        browser.close()
    return errors
