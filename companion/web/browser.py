"""A headless browser kept open on the operator's page (``companion bench ingest --browser PATH``).

The bench measures the flight loop with a real browser attached: ``PATH --headless --no-sandbox
--disable-gpu URL`` as a plain child process (chromium / chrome; its own throw-away profile directory, no
background networking, so it asks nothing of anyone but the page), in its own process group so that
:meth:`HeadlessBrowser.stop` ends it and its renderer and helper processes together. Whether it really
holds the page's WebSocket is not taken on trust: the bench reads the page server's count of connected
clients (:attr:`companion.web.app.PageApp.clients`) and of snapshots sent.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from companion.errors import ParameterError

FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-quic",
)
STOP_WAIT_S = 5.0


def browser_path(text: str, flag: str = "--browser") -> str:
    """The executable ``text`` names (a path, or a name on PATH); ParameterError naming ``flag`` otherwise."""
    found = shutil.which(text)
    if found is None:
        p = Path(text)
        why = "is not executable" if p.is_file() else "is not a file" if p.exists() else "no such file"
        raise ParameterError(flag, f"{text}: {why}; expected a chromium or chrome executable")
    return found


class HeadlessBrowser:
    """One headless browser process on ``url`` (see the module docstring)."""

    def __init__(self, path: str) -> None:
        self.path = browser_path(path)
        self.proc: subprocess.Popen[bytes] | None = None
        self._profile: tempfile.TemporaryDirectory[str] | None = None

    def start(self, url: str) -> None:
        self._profile = tempfile.TemporaryDirectory(prefix="companion-browser-", ignore_cleanup_errors=True)
        args = [self.path, *FLAGS, f"--user-data-dir={self._profile.name}", url]
        self.proc = subprocess.Popen(
            args,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,  # its own process group: stop() ends the renderers with it
        )

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def stop(self) -> None:
        proc, self.proc = self.proc, None
        if proc is not None:
            for sig in (signal.SIGTERM, signal.SIGKILL):
                with contextlib.suppress(ProcessLookupError, PermissionError):
                    os.killpg(proc.pid, sig)
                try:
                    proc.wait(STOP_WAIT_S)
                    break
                except subprocess.TimeoutExpired:
                    continue
            with contextlib.suppress(ProcessLookupError, PermissionError):
                os.killpg(proc.pid, signal.SIGKILL)  # helpers that outlived the main process
            deadline = time.monotonic() + STOP_WAIT_S
            while time.monotonic() < deadline:  # until they are gone (reaped), not just signalled
                try:
                    os.killpg(proc.pid, 0)
                except (ProcessLookupError, PermissionError):
                    break
                time.sleep(0.02)
        if self._profile is not None:
            self._profile.cleanup()
            self._profile = None
