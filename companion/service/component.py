"""The companion's MAVLink component inside the live service: the handler's replies sent, parameters
applied, the parameter file, signing on every link and the GCS-link admission rules.

* Requests from GCS links (not from an attach link: the MAVSDK bridge is the companion's own) that
  :class:`~companion.component.handler.Component` wants are answered on the link and peer they came
  from (packed, signed and logged like everything the companion sends); its STATUSTEXTs go to the GCS
  links through the announcer.
* Parameters: ``RLY_RANGE_M`` / ``RLY_MODE`` / ``RLY_ALGO`` / ``RLY_HORIZON`` -> ``Mission.reconfigure``
  (next plan); ``RLY_GUIDE_EN`` -> the operator hook (pause / resume); ``RLY_TASK_EN`` -> the tasker;
  ``RLY_SP_RATE_HZ`` -> the relay driver's stream rate. With ``service.param_file`` every accepted set is
  saved there (JSON, atomically) and loaded at the next start (not ``RLY_GUIDE_EN`` / ``RLY_TASK_EN``: a
  run always starts guiding, and tasking as its profile says).
* Admission of GCS-link traffic (:meth:`ServiceComponent.admit`): with a signing key nothing unsigned
  goes further (the allow-listed RADIO_STATUS / RADIO are heard, never forwarded to a vehicle); with
  ``--gcs-sysid`` only those system ids are heard.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import os
import time
import zlib
from pathlib import Path
from typing import Any

from companion.component.catalog import ALGORITHMS, MODES, companion_params
from companion.component.handler import Component
from companion.component.params import ParamTable
from companion.errors import InputError
from companion.mavlink.base import Address, Endpoint
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.signing import Signing
from companion.service.gcs import heartbeat
from companion.service.ports import ComponentHost

log = logging.getLogger("companion.service")
_NOT_PERSISTED = frozenset({"RLY_GUIDE_EN", "RLY_TASK_EN"})
_LOOPBACK = ("127.", "localhost", "::1", "[::1]")


def make_signing(key_file: str | None) -> Signing | None:
    """The signing state for ``--signing-key-file`` (None without one); InputError for a bad file."""
    return Signing.from_key_file(key_file) if key_file else None


class ServiceComponent:
    """See the module docstring; built by the service in ``__init__`` (after its mission and links)."""

    def __init__(self, svc: ComponentHost, signing: Signing | None) -> None:
        self.svc = svc
        self.signing = signing
        p = svc.profile
        self.param_file = Path(p.service.param_file) if p.service.param_file else None
        self.table = ParamTable(companion_params(p), self._apply)
        self.driver_ctx: Any = None  # the relay driver's DriverContext once it started
        self._stream_hz: float | None = None
        self.gcs_sysids = frozenset(svc.opt.gcs_sysids)
        self.handler = Component(
            svc.own,
            self.table,
            operator=svc.operator_request,
            heartbeat=heartbeat,
            boot_us=lambda: int(max(0.0, svc.clock.now_s()) * 1e6),
            wall_s=time.time,
            uid=zlib.crc32(f"{p.name}:{svc.own}".encode()),
        )
        if self.param_file is not None and self.param_file.exists():
            self._load(self.param_file)

    # --- receive ----------------------------------------------------------------------------------------
    def admit(self, msg: MAVLinkMessage, kind: str) -> str:
        """'' when a message from a GCS/attach link may go on; else why not (ingest counts it)."""
        if kind != "gcs":
            return ""
        if self.signing is not None and not msg.get_signed():
            return "unsigned"  # only the allow-listed ids get this far unsigned
        if self.gcs_sysids and msg.get_srcSystem() not in self.gcs_sysids:
            return "sysid_not_allowed"
        return ""

    def receive(self, msg: MAVLinkMessage, endpoint: Endpoint, peer: Address) -> bool:
        """Answer ``msg`` if it is a request for the companion; True when answered."""
        if self.svc.links.kind_of(endpoint) != "gcs" or not self.handler.wants(msg):
            return False  # an attach link (the MAVSDK bridge) is the companion's own: not answered
        self._sync_guidance()
        reply = self.handler.handle(msg)
        links = self.svc.links
        for out in reply.messages:
            if not endpoint.send(links.pack(out), peer):
                links.counts["reply_dropped"] += 1
        for text, severity in reply.texts:
            self.svc.announcer.event(text, severity)
        if msg.get_type() == "PARAM_SET" and self.param_file is not None:
            self._save(self.param_file)
        return True

    # --- parameters -------------------------------------------------------------------------------------
    def _sync_guidance(self) -> None:
        """RLY_GUIDE_EN says what the engagement machine says (an operator may have paused the relay from
        the web page or by changing its mode): 0 while paused, else 1."""
        if self.svc.relay_sysid is not None:
            paused = self.svc.driver.stats().state == "paused"
            self.table.values["RLY_GUIDE_EN"] = 0.0 if paused else 1.0

    def _apply(self, name: str, value: float) -> str:
        svc = self.svc
        if name == "RLY_RANGE_M":
            svc.mission.reconfigure(range_m=value)
        elif name == "RLY_MODE":
            svc.mission.reconfigure(mode=MODES[int(value)])
        elif name == "RLY_ALGO":
            svc.mission.reconfigure(algorithm=ALGORITHMS[int(value)])
        elif name == "RLY_HORIZON":
            svc.mission.reconfigure(horizon_steps=int(value))
        elif name == "RLY_GUIDE_EN":
            ok, text = svc.operator_request("resume" if value else "pause", "parameter RLY_GUIDE_EN")
            return "" if ok else text
        elif name == "RLY_TASK_EN":
            if svc.tasking is None:
                return "" if not value else "no tasker in this run (profile ilp.enabled is false)"
            svc.tasking.enabled = bool(value)
        elif name == "RLY_SP_RATE_HZ":
            self._stream_hz = value
            self.attach_driver(self.driver_ctx)
        return ""

    def attach_driver(self, ctx: Any) -> None:
        """The relay driver's context (its stream rate follows ``RLY_SP_RATE_HZ``)."""
        self.driver_ctx = ctx
        if ctx is not None and self._stream_hz is not None:
            ctx.settings = dataclasses.replace(ctx.settings, stream_hz=self._stream_hz)

    def _load(self, path: Path) -> None:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise InputError(f"{path}: cannot read the parameter file: {exc}") from None
        if not isinstance(data, dict) or not all(isinstance(v, int | float) for v in data.values()):
            raise InputError(f"{path}: expected a JSON object of parameter names to numbers")
        values = {k: float(v) for k, v in data.items() if k not in _NOT_PERSISTED}
        try:
            self.table.load(values)
        except ValueError as exc:
            raise InputError(f"{path}: {exc}") from None
        for name, value in values.items():
            why = self._apply(name, value)
            if why:
                raise InputError(f"{path}: {name}: {why}")
        log.info("parameters loaded from %s: %s", path, ", ".join(f"{k}={v:g}" for k, v in values.items()))

    def _save(self, path: Path) -> None:
        data = {k: v for k, v in self.table.values.items() if k not in _NOT_PERSISTED}
        tmp = path.with_name(path.name + ".tmp")
        try:
            tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
            os.replace(tmp, path)
        except OSError as exc:
            log.warning("%s: parameters not saved: %s", path, exc.strerror or exc)

    # --- lifecycle --------------------------------------------------------------------------------------
    def warn_insecure(self, gcs_urls: list[str]) -> None:
        """Start-up warning: a GCS link off loopback without signing (anyone reaching it commands)."""
        if self.signing is not None:
            log.info("MAVLink 2 signing on every link (key %s)", self.signing.key_id)
            return
        for url in gcs_urls:
            host = url.split(":", 2)[1] if url.count(":") >= 2 else ""
            if not host.startswith(_LOOPBACK):
                log.warning(
                    "GCS link %s is not loopback and unsigned: anyone who reaches it can command the fleet "
                    "through the companion (use --signing-key-file, --gcs-sysid)",
                    url,
                )

    def tick(self) -> None:
        """From the supervisor: persist the signing timestamp now and then."""
        if self.signing is not None:
            self.signing.maybe_save()

    def close(self) -> None:
        if self.signing is not None:
            self.signing.save()

    def counters(self) -> dict[str, Any]:
        """For the report: the handler's counts and, with signing, the signing counters per link."""
        out: dict[str, Any] = {"component": dict(self.handler.counts), "params": dict(self.table.values)}
        if self.svc.tlog is not None:
            out["tlog"] = dataclasses.asdict(self.svc.tlog.stats)
        if self.signing is not None:
            out["signing"] = {"key_id": self.signing.key_id, "links": signing_by_link(self.svc)}
        return out


def signing_by_link(svc: ComponentHost) -> dict[str, dict[str, int]]:
    """Signing counters summed over the codecs of each link (peers of one link added)."""
    by_id = {id(lk.endpoint): f"{lk.kind} {lk.endpoint.spec.url}" for lk in svc.links.links}
    out: dict[str, dict[str, int]] = {}
    codecs = svc.ingest.codecs
    for peer in codecs.peers():
        key = by_id.get(peer[0], "other") if isinstance(peer, tuple) else "other"
        totals = out.setdefault(key, {})
        for name, n in codecs.codec(peer).signing_counts().items():
            totals[name] = totals.get(name, 0) + n
    return out
