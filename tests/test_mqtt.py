"""MQTT publisher against a real mosquitto (started by the fixture on a free 127.0.0.1 port)."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import sys
import textwrap
import time
from collections.abc import Callable
from typing import Any

import aiomqtt
import numpy as np
import pytest
from conftest_mqtt import Broker, free_port, mosquitto_fixture, mosquitto_stopped_fixture  # noqa: F401

from companion.errors import EndpointError
from companion.mavlink.base import Backoff
from companion.service.bus import Bus
from companion.service.mqtt import (
    MqttPublisher,
    MqttStats,
    Outbox,
    default_prefix,
    encode_payload,
    parse_mqtt_url,
)

Message = tuple[str, Any, bool]


def _local(payload: dict[str, Any]) -> dict[str, Any]:
    """The payload without the wall clock the publisher adds to every one (checked once, below)."""
    wall = payload.pop("wall_unix_s")
    assert isinstance(wall, float) and abs(wall - time.time()) < 3600.0
    return payload


class Watcher:
    """A subscriber on PREFIX/# collecting (topic, json payload, retain flag)."""

    def __init__(self, broker: Broker, pattern: str) -> None:
        self.broker = broker
        self.pattern = pattern
        self.messages: list[Message] = []
        self._task: asyncio.Task[None] | None = None
        self._ready = asyncio.Event()
        self._changed = asyncio.Event()

    async def __aenter__(self) -> Watcher:
        self._task = asyncio.create_task(self._run())
        await asyncio.wait_for(self._ready.wait(), 10)
        return self

    async def __aexit__(self, *exc: object) -> None:
        assert self._task is not None
        self._task.cancel()
        await asyncio.gather(self._task, return_exceptions=True)

    async def _run(self) -> None:
        async with aiomqtt.Client(self.broker.host, self.broker.port) as client:
            await client.subscribe(self.pattern, qos=1)
            self._ready.set()
            async for m in client.messages:
                raw = m.payload
                assert isinstance(raw, bytes)
                payload = json.loads(raw) if raw else None
                self.messages.append((m.topic.value, payload, bool(m.retain)))
                self._changed.set()

    async def wait_for(self, pred: Callable[[Message], bool], timeout_s: float = 10.0) -> Message:
        """The first collected message satisfying ``pred`` (waits for it)."""
        async def _find() -> Message:
            while True:
                for m in self.messages:
                    if pred(m):
                        return m
                self._changed.clear()
                await self._changed.wait()
        return await asyncio.wait_for(_find(), timeout_s)


async def _until(cond: Callable[[], bool], timeout_s: float = 10.0) -> None:
    async def _poll() -> None:
        while not cond():  # noqa: ASYNC110 - polls the publisher's plain counters
            await asyncio.sleep(0.01)
    await asyncio.wait_for(_poll(), timeout_s)


def _fast_backoff() -> Backoff:
    return Backoff(initial_s=0.05, max_s=0.3, seed=1)


# --- pure parts ---------------------------------------------------------------------------------------
def test_parse_url_forms() -> None:
    u = parse_mqtt_url("mqtt://127.0.0.1:1884/fleet/a")
    assert (u.host, u.port, u.prefix) == ("127.0.0.1", 1884, "fleet/a")
    u = parse_mqtt_url("mqtt://broker.local")
    assert (u.host, u.port, u.prefix) == ("broker.local", 1883, "")
    assert default_prefix("demo profile/x") == "companion/demo_profile_x"


@pytest.mark.parametrize("url", ["http://h:1", "mqtt://:1883", "mqtt://h:99999", "mqtt://h:abc",
                                 "mqtt://h/a/+/b", "mqtt://h/a#", "mqtt://u:p@h", "mqtt://h?x=1", "h:1883"])
def test_parse_url_rejects(url: str) -> None:
    with pytest.raises(EndpointError, match="--mqtt"):
        parse_mqtt_url(url)


def test_encode_payload_is_strict_json() -> None:
    data = encode_payload({"a": math.nan, "b": [1.0, math.inf], "c": np.float64(2.5), "d": np.arange(2)})
    assert json.loads(data) == {"a": None, "b": [1.0, None], "c": 2.5, "d": [0, 1]}
    with pytest.raises(TypeError):
        encode_payload({"x": object()})


def test_outbox_keeps_latest_per_topic_and_bounds_itself() -> None:
    st = MqttStats()
    box = Outbox(st, max_topics=2, event_queue=2)
    box.put("vehicle/2/estimate", {"n": 1}, False)
    box.put("network", {"n": 1}, False)
    box.put("vehicle/2/estimate", {"n": 2}, False)  # replaces, keeps its place
    assert st.coalesced == 1 and len(box) == 2
    box.put("relay/plan", {"n": 1}, False)  # third topic: the oldest pending topic goes
    assert st.dropped_overflow == 1
    for i in range(3):
        box.put("service/event", {"i": i}, False)  # events: FIFO, oldest dropped
    assert st.dropped_overflow == 2
    out = [box.pop() for _ in range(len(box))]
    assert out == [("service/event", {"i": 1}, False), ("service/event", {"i": 2}, False),
                   ("network", {"n": 1}, False), ("relay/plan", {"n": 1}, False)]
    assert box.pop() is None
    box.put("network", {"n": 5}, False)
    box.put_back("network", {"n": 4}, False)  # a newer payload is pending: the failed one is not re-queued
    assert box.pop() == ("network", {"n": 5}, False) and box.pop() is None


# --- against mosquitto --------------------------------------------------------------------------------
ESTIMATE = {"t_s": 12.5, "sysid": 2, "role": "tracker", "x_m": 100.0, "y_m": -50.0, "vx_mps": 30.0,
            "vy_mps": 0.0, "lat_deg": 47.4, "lon_deg": 8.5, "alt_m": 1000.0, "stale": False, "sigma_m": 3.0}
NETWORK = {"t_s": 12.5, "mode": "multi", "range_m": 50000.0, "probability": 0.97, "connected": True,
           "nodes": [1, 2, 3], "edges": [[1, 2], [1, 3]]}
PLAN = {"t_s": 12.5, "algorithm": "lookahead", "speed_mps": 30.0, "yaw_rad": 0.1, "probability": 0.97,
        "latency_ms": 1.2, "path": [[47.4, 8.5]], "path_m": [[0.0, 0.0]]}
ASSIGN = {"t_s": 12.5, "waypoints": {"2": [47.5, 8.6]}, "covered_targets": 7, "status": "Optimal"}


async def test_topics_and_payloads_arrive(mosquitto: Broker) -> None:
    bus = Bus()
    pub = MqttPublisher(bus, mosquitto.url + "/t1", profile="demo", backoff=_fast_backoff())
    async with Watcher(mosquitto, "t1/#") as w:
        task = asyncio.create_task(pub.run())
        status = await w.wait_for(lambda m: m[0] == "t1/service/status")
        assert status[1]["state"] == "online" and status[1]["profile"] == "demo"  # the publisher's own
        bus.publish("service/status", {"state": "online", "profile": "demo", "t_s": 0.0, "speedup": 20.0},
                    retain=True)
        bus.publish("vehicle/2/estimate", {**ESTIMATE, "sigma_m": math.nan})
        bus.publish("network", NETWORK)
        bus.publish("relay/plan", PLAN)
        bus.publish("ilp/assignment", ASSIGN)
        bus.publish("service/event", {"t_s": 1.0, "severity": "INFO", "text": "relay in OFFBOARD"})
        est = await w.wait_for(lambda m: m[0] == "t1/vehicle/2/estimate")
        assert _local(est[1]) == {**ESTIMATE, "sigma_m": None} and est[2] is False
        assert _local((await w.wait_for(lambda m: m[0] == "t1/network"))[1]) == NETWORK
        assert _local((await w.wait_for(lambda m: m[0] == "t1/relay/plan"))[1]) == PLAN
        assert _local((await w.wait_for(lambda m: m[0] == "t1/ilp/assignment"))[1]) == ASSIGN
        ev = await w.wait_for(lambda m: m[0] == "t1/service/event")
        assert ev[1]["text"] == "relay in OFFBOARD"
        await w.wait_for(lambda m: m[0] == "t1/service/status" and m[1].get("speedup") == 20.0)
        pub.stop()
        await asyncio.wait_for(task, 5)
        off = await w.wait_for(lambda m: m[0] == "t1/service/status" and m[1]["state"] == "offline")
        assert off[1]["reason"] == "stopped"
    assert pub.stats.published >= 7 and pub.stats.connects == 1 and pub.stats.encode_errors == 0
    assert not pub.stats.connected


async def test_status_is_retained_for_late_subscribers(mosquitto: Broker) -> None:
    bus = Bus()
    bus.publish("service/status", {"state": "online", "profile": "ret", "t_s": 3.0}, retain=True)
    bus.publish("vehicle/4/state", {"sysid": 4, "role": "relay", "mode": "OFFBOARD"}, retain=True)
    pub = MqttPublisher(bus, mosquitto.url, profile="ret", backoff=_fast_backoff())
    task = asyncio.create_task(pub.run())
    await _until(lambda: pub.stats.published >= 2)
    async with Watcher(mosquitto, "companion/ret/#") as late:  # subscribes after the publish
        st = await late.wait_for(lambda m: m[0] == "companion/ret/service/status")
        assert st[2] is True and _local(st[1]) == {"state": "online", "profile": "ret", "t_s": 3.0}
        vs = await late.wait_for(lambda m: m[0] == "companion/ret/vehicle/4/state")
        assert vs[2] is True and vs[1]["mode"] == "OFFBOARD"
    pub.stop()
    await asyncio.wait_for(task, 5)
    async with Watcher(mosquitto, "companion/ret/service/status") as later:
        st = await later.wait_for(lambda m: True)
        assert st[2] is True and st[1]["state"] == "offline" and st[1]["reason"] == "stopped"


PUBLISHER_SCRIPT = textwrap.dedent("""
    import asyncio, sys
    from companion.service.bus import Bus
    from companion.service.mqtt import MqttPublisher

    async def main():
        bus = Bus()
        pub = MqttPublisher(bus, sys.argv[1], profile="will")
        task = asyncio.create_task(pub.run())
        bus.publish("service/status", {"state": "online", "profile": "will", "t_s": 0.0}, retain=True)
        while pub.stats.published < 2:
            await asyncio.sleep(0.01)
        print("published", flush=True)
        await task

    asyncio.run(main())
""")


async def test_last_will_when_the_process_dies(mosquitto: Broker) -> None:
    async with Watcher(mosquitto, "companion/will/service/status") as w:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-c", PUBLISHER_SCRIPT, mosquitto.url,
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        try:
            assert proc.stdout is not None and proc.stderr is not None
            line = await asyncio.wait_for(proc.stdout.readline(), 30)
            assert line.strip() == b"published", await proc.stderr.read()
            await w.wait_for(lambda m: m[1]["state"] == "online")
            proc.send_signal(signal.SIGKILL)  # no DISCONNECT packet: the broker must send the will
            await asyncio.wait_for(proc.wait(), 10)
        finally:
            if proc.returncode is None:
                proc.kill()
                await proc.wait()
        will = await w.wait_for(lambda m: m[1]["state"] == "offline")
        assert _local(will[1]) == {"state": "offline", "profile": "will", "reason": "connection lost"}
    async with Watcher(mosquitto, "companion/will/service/status") as late:  # and it is retained
        st = await late.wait_for(lambda m: True)
        assert st[2] is True and st[1]["reason"] == "connection lost"


async def test_broker_down_at_start_then_appears(mosquitto_stopped: Broker) -> None:
    broker = mosquitto_stopped
    bus = Bus()
    pub = MqttPublisher(bus, broker.url, profile="late", backoff=_fast_backoff())
    task = asyncio.create_task(pub.run())
    for i in range(200):  # the flight loop keeps publishing while nobody listens
        bus.publish("vehicle/2/estimate", {**ESTIMATE, "t_s": float(i)})
        bus.publish("network", {**NETWORK, "t_s": float(i)})
        await asyncio.sleep(0.005)
    assert not task.done()
    assert pub.stats.connect_failures >= 2 and pub.stats.connects == 0 and not pub.stats.connected
    assert pub.stats.received == 400 and pub.stats.coalesced >= 390  # latest per topic kept, not a backlog
    broker.start()
    async with Watcher(broker, "companion/late/#") as w:
        await _until(lambda: pub.stats.connected)
        bus.publish("vehicle/2/estimate", {**ESTIMATE, "t_s": 999.0})
        est = await w.wait_for(lambda m: m[0].endswith("/estimate") and m[1]["t_s"] == 999.0)
        assert est[1]["sysid"] == 2
    assert pub.stats.connects == 1
    pub.stop()
    await asyncio.wait_for(task, 5)


async def test_broker_restart_mid_run(mosquitto: Broker) -> None:
    bus = Bus()
    pub = MqttPublisher(bus, mosquitto.url, profile="rs", backoff=_fast_backoff())
    task = asyncio.create_task(pub.run())
    bus.publish("service/status", {"state": "online", "profile": "rs", "t_s": 0.0}, retain=True)
    async with Watcher(mosquitto, "companion/rs/#") as w:
        bus.publish("network", {**NETWORK, "t_s": 1.0})
        await w.wait_for(lambda m: m[0].endswith("/network") and m[1]["t_s"] == 1.0)
    mosquitto.stop()
    await _until(lambda: not pub.stats.connected)
    for i in range(50):
        bus.publish("network", {**NETWORK, "t_s": 100.0 + i})
        await asyncio.sleep(0.01)
    mosquitto.start()  # same port; no persistence: the broker has forgotten the retained status
    await _until(lambda: pub.stats.connects == 2)
    async with Watcher(mosquitto, "companion/rs/#") as w:
        st = await w.wait_for(lambda m: m[0].endswith("/service/status"))
        assert st[2] is True and st[1]["state"] == "online"  # re-published at reconnect
        bus.publish("network", {**NETWORK, "t_s": 200.0})
        await w.wait_for(lambda m: m[0].endswith("/network") and m[1]["t_s"] == 200.0)
    assert pub.stats.disconnects == 1 and pub.stats.last_error
    pub.stop()
    await asyncio.wait_for(task, 5)


async def test_stuck_broker_never_blocks_the_flight_loop(mosquitto: Broker) -> None:
    """A broker that accepts TCP but never answers (SIGSTOP): connects time out, the caller never waits."""
    assert mosquitto.proc is not None
    os.kill(mosquitto.proc.pid, signal.SIGSTOP)
    try:
        bus = Bus()
        pub = MqttPublisher(bus, mosquitto.url, profile="stuck", connect_timeout_s=0.3,
                            backoff=_fast_backoff(), stop_timeout_s=0.5)
        task = asyncio.create_task(pub.run())
        ticks = 0
        for i in range(300):  # a 100 Hz "flight loop": every iteration runs, the publisher never holds it
            bus.publish("vehicle/3/estimate", {**ESTIMATE, "t_s": float(i)})
            ticks += 1
            await asyncio.sleep(0.01)
        assert ticks == 300 and pub.stats.connect_failures >= 1 and pub.stats.connects == 0
        assert len(pub._outbox) <= 1
        pub.stop()
        await asyncio.wait_for(task, 5)  # stop returns although the broker never answers
    finally:
        os.kill(mosquitto.proc.pid, signal.SIGCONT)


async def test_cancelled_publisher_says_offline(mosquitto: Broker) -> None:
    bus = Bus()
    pub = MqttPublisher(bus, mosquitto.url, profile="cx", backoff=_fast_backoff())
    task = asyncio.create_task(pub.run())
    await _until(lambda: pub.stats.published >= 1)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    async with Watcher(mosquitto, "companion/cx/service/status") as w:
        st = await w.wait_for(lambda m: True)
        assert st[1]["state"] == "offline"


async def test_bus_close_stops_the_publisher(mosquitto: Broker) -> None:
    bus = Bus()
    pub = MqttPublisher(bus, mosquitto.url, profile="bc", backoff=_fast_backoff())
    task = asyncio.create_task(pub.run())
    await _until(lambda: pub.stats.connected)
    bus.publish("network", NETWORK)
    bus.close()
    await asyncio.wait_for(task, 5)
    assert pub.stats.published >= 3  # online, network, offline


def test_unused_port_helper() -> None:
    assert 0 < free_port() < 65536


async def test_live_service_publishes_the_documented_schema(mosquitto: Broker, tmp_path: Any) -> None:
    """``companion run ci --sim --mqtt``: every documented topic arrives with its documented fields."""
    from companion.service.bus import topic_matches
    from companion.service.mqtt import TOPIC_FIELDS

    async with Watcher(mosquitto, "e2e/#") as w:
        proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "companion", "run", "ci", "--sim", "--duration", "90", "--speedup", "20",
            "--mqtt", mosquitto.url + "/e2e", "--no-console", "--report", str(tmp_path / "r.json"),
            stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)  # fmt: skip
        _out, err = await asyncio.wait_for(proc.communicate(), 120)
        assert proc.returncode == 0, err.decode()[-2000:]
        await w.wait_for(lambda m: m[0] == "e2e/service/status" and m[1]["state"] == "offline")
    seen: set[str] = set()
    for topic, payload, _retain in w.messages:
        bus_topic = topic.removeprefix("e2e/")
        for pattern, fields in TOPIC_FIELDS.items():
            if topic_matches(pattern, bus_topic):
                seen.add(pattern)
                if pattern == "service/status" and payload.get("reason"):
                    assert payload["state"] == "offline"  # the publisher's own offline status
                    continue
                assert fields <= set(payload), (topic, sorted(fields - set(payload)))
    assert seen >= {"service/status", "service/event", "vehicle/+/estimate", "vehicle/+/state", "network",
                    "relay/plan"}, seen  # fmt: skip
    est = [p for t, p, _ in w.messages if t == "e2e/vehicle/2/estimate"]
    assert len(est) >= 10 and all(isinstance(p["x_m"], float) for p in est)
    states = [p["state"] for t, p, _ in w.messages if t == "e2e/service/status"]
    assert "online" in states and states[-1] == "offline"
    fixes = json.loads((tmp_path / "r.json").read_text())["on_fixes"]  # running in the status, <= the end
    last = [p for t, p, _ in w.messages if t == "e2e/service/status" and p["state"] == "online"][-1]
    assert 0 < last["on_fixes_scored_s"] <= fixes["scored_steps"] * 2.0, (last, fixes)
    assert 0 <= last["on_fixes_connected_s"] <= fixes["connected_s"], (last, fixes)
    _check_schemas(w.messages, "e2e/", seen)
    # the relay's retained state is its mode while the service runs, and says so when the service is gone
    relay = [p for t, p, _ in w.messages if t == "e2e/vehicle/1/state"]
    assert relay[-1]["service_online"] is False and relay[-1]["stale"] is True
    assert all(p["service_online"] for p in relay[:-1]) and relay[-1]["mode"] == "GUIDED"
    async with Watcher(mosquitto, "e2e/vehicle/+/state") as late:  # what a subscriber sees afterwards
        got = await late.wait_for(lambda m: m[0] == "e2e/vehicle/1/state")
    assert got[2] is True and got[1]["service_online"] is False


def _check_schemas(messages: list[Message], prefix: str, patterns: set[str]) -> None:
    """Every payload valid against its topic's shipped JSON Schema; wall time beside service time."""
    import jsonschema

    from companion.schemas import TOPIC_SCHEMAS, schema_for

    assert set(TOPIC_SCHEMAS) >= patterns
    checked = 0
    for topic, payload, _retain in messages:
        schema = schema_for(topic.removeprefix(prefix))
        assert schema is not None, topic
        errors = list(jsonschema.Draft202012Validator(schema).iter_errors(payload))
        assert not errors, (topic, payload, [e.message for e in errors])
        checked += 1
    walls = [p["wall_unix_s"] for _, p, _ in messages]
    assert checked == len(messages) > 100 and max(walls) - min(walls) < 600.0
    assert abs(max(walls) - time.time()) < 600.0
