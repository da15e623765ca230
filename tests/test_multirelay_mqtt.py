"""Several relays on MQTT, through a real mosquitto: ``companion run two_relays --sim --mqtt`` publishes
each relay's plan, engagement and next guidance point on ``relay/<sysid>/plan`` (and every relay's under
``relays`` of ``relay/plan``). A ground station on ``--gcs`` takes relay 1 (LOITER): relay 1's topic says
paused with no guidance point, relay 11's stays engaged and guided. Payloads are checked against the
shipped JSON Schemas."""

from __future__ import annotations

import asyncio
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import aiomqtt
import jsonschema
import pytest
from conftest_mqtt import Broker, mosquitto_fixture  # noqa: F401
from pymavlink import mavutil
from service_support import OWN_PORT, free_udp_port

from companion.mavlink.dialect import mavlink as mav
from companion.schemas import schema_for

pytestmark = pytest.mark.timeout(300)
A, B = 1, 11
LOITER = 12  # ArduPlane
# x5, not the profile's x20: PX4's offboard-loss failsafe (COM_OF_LOSS_T 1 s of vehicle time) trips when
# relay 11's setpoints stop for that long - 50 ms of wall time at x20, less than a joint plan can block the
# service's event loop on a loaded machine (tests/test_multirelay_live.py)
SPEEDUP = 5.0


class _Gcs(threading.Thread):
    """A pymavlink ground station: once ``go`` is set, asks relay 1 for LOITER until a HEARTBEAT shows it."""

    def __init__(self, port: int) -> None:
        super().__init__(daemon=True)
        self.conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255,
                                               source_component=190)  # fmt: skip
        self.go, self.done, self.quit = threading.Event(), threading.Event(), threading.Event()

    def run(self) -> None:
        next_send = 0.0
        while not self.quit.is_set():
            m = self.conn.recv_match(type="HEARTBEAT", blocking=True, timeout=0.05)
            relay1 = m is not None and m.get_srcSystem() == A and m.get_srcComponent() == 1
            if relay1 and self.go.is_set() and m.custom_mode == LOITER:  # LOITER before GUIDED: not ours
                self.done.set()
            if self.go.is_set() and not self.done.is_set() and time.monotonic() >= next_send:
                flag = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
                self.conn.mav.command_long_send(A, 1, mav.MAV_CMD_DO_SET_MODE, 0, flag, LOITER, 0, 0, 0, 0, 0)
                next_send = time.monotonic() + 0.25  # again, as ground stations do, until it shows
        self.conn.close()


async def _collect(broker: Broker, pattern: str, out: list[tuple[str, Any]], ready: asyncio.Event) -> None:
    async with aiomqtt.Client(broker.host, broker.port) as client:
        await client.subscribe(pattern, qos=1)
        ready.set()
        async for m in client.messages:
            raw = m.payload
            assert isinstance(raw, bytes)
            out.append((m.topic.value, json.loads(raw) if raw else None))


async def _until(pred: Any, what: str, proc: asyncio.subprocess.Process, timeout_s: float = 120.0) -> Any:
    end = time.monotonic() + timeout_s
    while (found := pred()) is None:
        assert proc.returncode is None, f"the run ended before {what}"
        assert time.monotonic() < end, f"{what} never happened"
        await asyncio.sleep(0.05)
    return found


async def test_each_relay_has_its_plan_engagement_and_guidance(mosquitto: Broker, tmp_path: Path) -> None:
    msgs: list[tuple[str, Any]] = []
    ready = asyncio.Event()
    sub = asyncio.create_task(_collect(mosquitto, "k2/#", msgs, ready))
    await asyncio.wait_for(ready.wait(), 10)
    gcs_port = free_udp_port()
    gcs = _Gcs(gcs_port)
    gcs.start()
    proc = await asyncio.create_subprocess_exec(
        sys.executable, "-m", "companion", "run", "two_relays", "--sim", "--duration", "300",
        "--speedup", str(SPEEDUP), "--mqtt", mosquitto.url + "/k2", "--gcs", f"udpout:127.0.0.1:{gcs_port}",
        "--no-console", "--report", str(tmp_path / "r.json"), *OWN_PORT,
        stdout=asyncio.subprocess.DEVNULL, stderr=asyncio.subprocess.PIPE)  # fmt: skip
    err = b""
    try:

        def plan(sysid: int, pred: Any, since: int = 0) -> Any:
            return next((p for t, p in msgs[since:] if t == f"k2/relay/{sysid}/plan" and pred(p)), None)

        def engaged(p: Any) -> bool:
            return bool(p["engagement"]["state"] == "engaged" and p["guidance_m"] is not None)

        await _until(lambda: plan(A, engaged) and plan(B, engaged), "both relays engaged on MQTT", proc)
        gcs.go.set()
        taken = lambda p: p["engagement"]["state"] == "paused"  # noqa: E731
        paused = await _until(lambda: plan(A, taken), "relay 1 paused", proc)
        mark = len(msgs)
        await _until(lambda: plan(B, engaged, mark), "relay 11 guided after relay 1 was taken", proc)

        def plans(sysid: int) -> int:
            return sum(t == f"k2/relay/{sysid}/plan" for t, _ in msgs)

        await _until(lambda: (plans(A) > 30 and plans(B) > 30) or None, "30 plans of each relay", proc)
        proc.send_signal(signal.SIGTERM)  # what is to see has been seen: stop as a user would, not at 300 s
        _out, err = await asyncio.wait_for(proc.communicate(), 120)
        assert proc.returncode == 0, err.decode()[-2000:]
        await asyncio.sleep(0.5)  # the last publishes reach the subscriber
    finally:
        if proc.returncode is None:
            proc.kill()
            await proc.wait()
        gcs.quit.set()
        sub.cancel()
        await asyncio.gather(sub, return_exceptions=True)
    assert gcs.done.is_set()
    # relay 1, taken by the operator, sends nothing: no guidance point, its pause counted
    assert paused["guidance_m"] is None and paused["guidance_deg"] is None
    assert paused["engagement"]["pauses"] >= 1
    per: dict[int, list[Any]] = {A: [], B: []}
    whole = []
    for topic, payload in msgs:
        bus_topic = topic.removeprefix("k2/")
        schema = schema_for(bus_topic)
        assert schema is not None, topic
        errors = [e.message for e in jsonschema.Draft202012Validator(schema).iter_errors(payload)]
        assert not errors, (topic, errors)
        if bus_topic.startswith("relay/") and bus_topic.endswith("/plan") and bus_topic != "relay/plan":
            sysid = int(bus_topic.split("/")[1])
            assert payload["sysid"] == sysid
            per[sysid].append(payload)
        elif bus_topic == "relay/plan":
            whole.append(payload)
    assert len(per[A]) > 20 and len(per[B]) > 20 and len(whole) > 20
    # one joint plan: both relays' plans at the same instants, each its own path; relay/plan carries both
    # (the outbox keeps the latest per topic, so a slow broker may skip one: compare what arrived)
    at = {sid: {p["t_s"]: p for p in rows} for sid, rows in per.items()}
    common = sorted(set(at[A]) & set(at[B]))
    assert len(common) > 20
    assert sum(at[A][t]["path_m"] != at[B][t]["path_m"] for t in common) > len(common) // 2
    for p in whole:
        assert p["relay"] == A and set(p["relays"]) == {str(A), str(B)}
        assert p["path_m"] == p["relays"][str(A)]["path_m"]
        for sid in (A, B):
            if p["t_s"] in at[sid]:
                one = {k: v for k, v in at[sid][p["t_s"]].items() if k != "wall_unix_s"}
                assert p["relays"][str(sid)] == one
    # after the takeover relay 11 keeps being guided (its guidance point is near its own position)
    taken_t = paused["t_s"]
    later = [p for p in per[B] if p["t_s"] > taken_t]
    assert later and all(p["engagement"]["state"] == "engaged" and p["guidance_m"] for p in later)
    assert later[-1]["engagement"]["setpoints_sent"] > later[0]["engagement"]["setpoints_sent"]
    a_later = [p for p in per[A] if p["t_s"] > taken_t]
    assert a_later and all(p["engagement"]["state"] == "paused" and p["guidance_m"] is None for p in a_later)
    assert len({p["engagement"]["setpoints_sent"] for p in a_later}) == 1  # relay 1's count stands still
    for p in later:
        gx, gy = p["guidance_m"]
        px, py = p["path_m"][0]
        assert abs(gx - px) + abs(gy - py) < 5_000.0, (p["guidance_m"], p["path_m"][0])
