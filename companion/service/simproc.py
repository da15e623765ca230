"""``--sim``: the profile's sim vehicles as a ``companion sim`` child process in the service's process group.

Why a child and not a task on the service's loop: asyncio reads one datagram per socket per loop pass,
so a sim sharing the loop (its wakes emit a whole batch of every vehicle's telemetry) stretches every pass,
queues the service's input and overflows the vehicles' receive buffers at large speed-ups. As a child it
has its own loop and core, and the service sees it exactly as it would see hardware: UDP on 127.0.0.1.

* The child flies the *effective* profile (flags applied), written to a YAML file beside the report
  (CSV track paths made absolute), with ``--connect`` = the service's first ``udpin`` endpoint (its bound
  address, so ``udpin:127.0.0.1:0`` works), the same ``--speedup``, ``--duration`` (plus a margin: the
  service stops it), and ``--truth`` for scoring.
* The child inherits the process group: a terminal's Ctrl-C reaches both. :meth:`SimProcess.stop` sends
  SIGTERM, waits up to ``stop_wall_s`` and kills.
* Sim time 0 is when the child's clock started; its vehicles send their first HEARTBEAT at sim time 0, so
  the service time of the first HEARTBEAT heard gives the sim -> service offset (to the transport latency,
  a few ms of wall time) for the estimator-error figure.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import sys
from pathlib import Path
from typing import Any

import yaml

from companion.errors import CompanionError, ParameterError
from companion.profiles import CsvMotion, Profile

log = logging.getLogger("companion.service")

DURATION_MARGIN_S = 60.0


def effective_profile_yaml(profile: Profile, profile_path: str | None, out: Path) -> Path:
    """Write ``profile`` as YAML to ``out`` with CSV motion files made absolute (relative to the profile)."""
    data: dict[str, Any] = profile.model_dump(mode="json")
    base = Path(profile_path).resolve().parent if profile_path else Path.cwd()
    for v, model in zip(data["vehicles"], profile.vehicles, strict=True):
        if isinstance(model.motion, CsvMotion):
            v["motion"]["file"] = str((base / model.motion.file).resolve())
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return out


class SimProcess:
    """One ``companion sim`` child (see the module docstring)."""

    def __init__(
        self,
        profile_yaml: Path,
        connect: str,
        *,
        speedup: float,
        duration_s: float | None,
        truth: Path,
        log_path: Path,
        stop_wall_s: float = 1.0,
        signing_key_file: str | None = None,
    ) -> None:
        self.cmd = [
            sys.executable, "-m", "companion", "sim", str(profile_yaml), "--connect", connect,
            "--speedup", repr(float(speedup)), "--truth", str(truth), "--quiet",
        ]  # fmt: skip
        if duration_s is not None:
            self.cmd += ["--duration", repr(float(duration_s) + DURATION_MARGIN_S * 1.0)]
        if signing_key_file is not None:  # the path, never the key, on the command line
            self.cmd += ["--signing-key-file", str(signing_key_file)]
        self.truth = truth
        self.log_path = log_path
        self.stop_wall_s = stop_wall_s
        self.proc: asyncio.subprocess.Process | None = None
        self.returncode: int | None = None

    async def start(self) -> None:
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        logf = self.log_path.open("wb")
        try:
            self.proc = await asyncio.create_subprocess_exec(*self.cmd, stdout=logf, stderr=logf)
        except OSError as exc:
            raise ParameterError("--sim", f"cannot start the sim ({exc.strerror or exc})") from exc
        finally:
            logf.close()

    def exited(self) -> bool:
        return self.proc is not None and self.proc.returncode is not None

    def log_tail(self, lines: int = 3) -> str:
        try:
            text = self.log_path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
        except OSError:
            return ""
        return " | ".join(text[-lines:])

    async def wait_started(self, started: asyncio.Event, timeout_wall_s: float = 60.0) -> None:
        """Until ``started`` is set (the service heard a sim vehicle); CompanionError if the child died."""
        assert self.proc is not None
        waiter = asyncio.ensure_future(started.wait())
        dead = asyncio.ensure_future(self.proc.wait())
        try:
            await asyncio.wait({waiter, dead}, timeout=timeout_wall_s, return_when=asyncio.FIRST_COMPLETED)
        finally:
            waiter.cancel()
            dead.cancel()
        if started.is_set():
            return
        await self.stop()
        why = (
            f"exit status {self.returncode}"
            if self.returncode is not None
            else f"silent for {timeout_wall_s:g} s"
        )
        raise CompanionError(f"--sim: the sim vehicles did not start ({why}): {self.log_tail()}")

    async def stop(self) -> None:
        p = self.proc
        if p is None:
            return
        if p.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
            try:
                await asyncio.wait_for(p.wait(), self.stop_wall_s)
            except TimeoutError:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
                await p.wait()
        self.returncode = p.returncode
