"""Helpers for the console's browser tests: a real ``forklift serve`` on loopback and headless Chromium.

The server is the real one (uvicorn, SQLite file, the real robot process with the simulated
forklift), started as a subprocess exactly as an operator would start it, in a temporary data
directory and on free loopback ports. The browser is Debian's chromium driven by Playwright.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[1]
SCREENSHOTS = REPO / "artifacts" / "screenshots"
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ADMIN = "console-admin-token-0123456789"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class ServerProcess:
    """``python -m server.cli serve`` on 127.0.0.1 with its own data directory; stopped by ``stop``."""

    def __init__(
        self,
        data_dir: Path,
        sim_speed: float = 6.0,
        viser: bool = True,
        map_yaml: Path | None = None,
        backend: str = "auto",
    ):
        self.port = free_port()
        self.viser_port = free_port() if viser else 0
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = data_dir / "serve.log"
        data_dir.mkdir(parents=True, exist_ok=True)
        cmd = [
            sys.executable,
            "-m",
            "server.cli",
            "serve",
            "--host",
            "127.0.0.1",
            "--port",
            str(self.port),
            "--data-dir",
            str(data_dir / "data"),
            "--viser-port",
            str(self.viser_port),
            "--mqtt-port",
            "0",
            "--sim-speed",
            str(sim_speed),
            "--backend",
            backend,
            "--log-level",
            "warning",
        ]
        if map_yaml is not None:
            cmd += ["--map", str(map_yaml)]
        env = {**os.environ, "FORKLIFT_ADMIN_TOKEN": ADMIN}
        self._log = open(self.log_path, "wb")  # noqa: SIM115 (closed in stop)
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=self._log, stderr=subprocess.STDOUT)
        self.http = httpx.Client(
            base_url=self.url, headers={"Authorization": f"Bearer {ADMIN}"}, timeout=10.0
        )

    def wait_ready(self, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"forklift serve exited with {self.proc.returncode}:\n{self.log()}")
            with contextlib.suppress(httpx.HTTPError):
                s = self.http.get("/api/robot/state").json()
                if s.get("available") and s.get("localized"):
                    return
            time.sleep(0.2)
        raise RuntimeError(f"the server did not get a localized robot within {timeout} s:\n{self.log()}")

    def state(self) -> dict:
        return self.http.get("/api/robot/state").json()

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors="replace")[-4000:]

    def stop(self) -> None:
        self.http.close()
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()


@contextlib.contextmanager
def running_server(folder: Path, **options):
    """A ``ServerProcess`` in ``folder`` (options as its own), ready, stopped afterwards: the
    module-scoped ``server`` fixture of the browser tests."""
    srv = ServerProcess(folder, **options)
    try:
        srv.wait_ready(timeout=90)
        yield srv
    finally:
        srv.stop()


def wait_for(predicate, timeout: float, what: str, period: float = 0.2):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        last = predicate()
        if last:
            return last
        time.sleep(period)
    raise AssertionError(f"timed out after {timeout} s waiting for {what} (last: {last!r})")


def shot(page, name: str) -> Path:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    page.screenshot(path=str(path))
    return path


@contextlib.contextmanager
def signed_in_page(url: str, token: str):
    """A headless Chromium page on the console at ``url``, signed in with ``token``; the page's
    script errors are collected in ``page.errors``."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        ctx = browser.new_context(viewport={"width": 1440, "height": 900})
        page = ctx.new_page()
        page.errors = []
        page.on("pageerror", lambda e: page.errors.append(str(e)))
        page.goto(url + "/")
        page.fill("#signin-token", token)
        page.click("#signin-submit")
        page.wait_for_selector("#shell:not([hidden])")
        try:
            yield page
        finally:
            ctx.close()
            browser.close()


def open_view(page, url: str, view: str) -> None:
    """Open a console view by its route and wait until it is mounted."""
    page.goto(f"{url}/#/{view}")
    page.wait_for_selector(f"#view[data-view='{view}']")
