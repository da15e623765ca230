"""The asyncio runner: vehicle-time stream rates, time_boot_ms per boot offset, commands in and replies
out, shared udpin routing by target_system, per-vehicle source addresses, truth CSV, signing, stop."""

from __future__ import annotations

import asyncio
import itertools
import socket
import time
from collections import defaultdict
from collections.abc import Callable

import pytest
from sim_support import PROFILES, free_udp_port

from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.endpoints import MemoryEndpoint
from companion.profiles import load_profile, parse_profile
from companion.tracks_io import load_tracks_csv
from sim_vehicles.fleet import build_fleet
from sim_vehicles.runner import SimRunner
from sim_vehicles.truth import TruthWriter

pytestmark = pytest.mark.timeout(60)


def two_vehicle_profile() -> object:
    return parse_profile({
        "name": "two", "origin": {"lat_deg": 39.9, "lon_deg": 32.8},
        "vehicles": [{"sysid": 1, "role": "relay"}, {"sysid": 2, "role": "tracker", "autopilot": "px4",
                                                      "start": {"x_m": 5000.0}}],
    })  # fmt: skip


async def until(cond: Callable[[], bool], what: str, timeout_s: float = 30.0) -> None:
    """Wait (polling) until ``cond()``: the tests wait for events, not for fixed wall times."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.01)


class Gcs:
    """A GCS on the far side of memory endpoints: collects decoded messages per system id."""

    def __init__(self) -> None:
        self.codec = MavCodec(255, 190)
        self.rx = MavCodec(255, 190)
        self.got: dict[int, list[MAVLinkMessage]] = defaultdict(list)
        self.peers: dict[int, object] = {}

    def sink(self, data: bytes, peer: object) -> None:
        for m in self.rx.decode(data):
            self.got[m.get_srcSystem()].append(m)
            self.peers[m.get_srcSystem()] = peer

    def of(self, sysid: int, name: str) -> list[MAVLinkMessage]:
        return [m for m in self.got[sysid] if m.get_type() == name]


async def test_streams_run_at_vehicle_rates_with_per_vehicle_boot_times() -> None:
    fleet = build_fleet(two_vehicle_profile(), seed=1, boot_spread_s=60.0)  # type: ignore[arg-type]
    pairs = [MemoryEndpoint.pair(f"veh{ap.sysid}", f"gcs{ap.sysid}") for ap in fleet.autopilots]
    gcs = Gcs()
    for _, far in pairs:
        await far.start(gcs.sink)
    runner = SimRunner(fleet, None, speedup=40.0, endpoints=[near for near, _ in pairs])
    async with runner:
        stats = await runner.run(duration_s=20.0)
        await asyncio.sleep(0.01)  # memory endpoints deliver with call_soon
    assert stats.processed_until_s == pytest.approx(20.0)
    for sysid in (1, 2):
        gpi = gcs.of(sysid, "GLOBAL_POSITION_INT")
        assert len(gpi) == 101  # 5 Hz of vehicle time over [0, 20] s
        steps = {b.time_boot_ms - a.time_boot_ms for a, b in itertools.pairwise(gpi)}
        assert steps == {200}
        assert len(gcs.of(sysid, "HEARTBEAT")) == 21
        assert len(gcs.of(sysid, "ATTITUDE")) == 41
    boots = [gcs.of(s, "GLOBAL_POSITION_INT")[0].time_boot_ms for s in (1, 2)]
    offsets = [-ap.boot_t_s * 1000 for ap in fleet.autopilots]
    assert boots == [round(o) for o in offsets] and boots[0] != boots[1]
    assert gcs.of(2, "HEARTBEAT")[0].autopilot == mav.MAV_AUTOPILOT_PX4


async def test_commands_are_answered_to_the_sender_and_rates_change() -> None:
    fleet = build_fleet(two_vehicle_profile(), seed=1)  # type: ignore[arg-type]
    pairs = [MemoryEndpoint.pair(f"veh{ap.sysid}", f"gcs{ap.sysid}") for ap in fleet.autopilots]
    gcs = Gcs()
    for _, far in pairs:
        await far.start(gcs.sink)
    runner = SimRunner(fleet, None, speedup=40.0, endpoints=[near for near, _ in pairs])
    stop = asyncio.Event()

    def fast_steps() -> int:
        gpi = gcs.of(1, "GLOBAL_POSITION_INT")
        return sum(b.time_boot_ms - a.time_boot_ms == 50 for a, b in itertools.pairwise(gpi))

    async with runner:
        task = asyncio.create_task(runner.run(duration_s=1000.0, stop=stop))
        await until(lambda: len(gcs.of(1, "GLOBAL_POSITION_INT")) >= 12, "12 position messages at 5 Hz")
        cmd = mav.MAVLink_command_long_message(
            1,
            1,
            mav.MAV_CMD_SET_MESSAGE_INTERVAL,
            0,
            mav.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
            50_000,
            0,
            0,
            0,
            0,
            0,
        )
        pairs[0][1].send(gcs.codec.encode(cmd))
        await until(lambda: fast_steps() >= 12, "12 position messages at 20 Hz")
        stop.set()
        await task
        await asyncio.sleep(0.01)
    acks = gcs.of(1, "COMMAND_ACK")
    assert [(a.command, a.result) for a in acks] == [
        (mav.MAV_CMD_SET_MESSAGE_INTERVAL, mav.MAV_RESULT_ACCEPTED)
    ]
    gpi = gcs.of(1, "GLOBAL_POSITION_INT")
    steps = [b.time_boot_ms - a.time_boot_ms for a, b in itertools.pairwise(gpi)]
    assert steps[:10] == [200] * 10 and steps[-10:] == [50] * 10
    first = steps.index(50)
    assert set(steps[: first - 1]) == {200} and set(steps[first:]) == {50}  # one switch, at most one odd gap
    other = gcs.of(2, "GLOBAL_POSITION_INT")  # the other vehicle is unaffected
    assert {b.time_boot_ms - a.time_boot_ms for a, b in itertools.pairwise(other)} == {200}


async def test_shared_udpin_endpoint_routes_by_target_system() -> None:
    port = free_udp_port()
    fleet = build_fleet(two_vehicle_profile(), seed=1)  # type: ignore[arg-type]
    runner = SimRunner(fleet, f"udpin:127.0.0.1:{port}", speedup=20.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.setblocking(False)
    tx, rx = MavCodec(255, 190), MavCodec(255, 190)
    got: list[MAVLinkMessage] = []
    loop = asyncio.get_running_loop()

    def readable() -> None:
        while True:
            try:
                data = sock.recv(65536)
            except BlockingIOError:
                return
            got.extend(rx.decode(data))

    loop.add_reader(sock.fileno(), readable)
    try:
        async with runner:
            stop = asyncio.Event()
            task = asyncio.create_task(runner.run(duration_s=1000.0, stop=stop))
            sock.sendto(tx.encode(mav.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), ("127.0.0.1", port))
            await until(lambda: {m.get_srcSystem() for m in got} == {1, 2}, "telemetry of both vehicles")
            for target in (2, 99):
                cmd = mav.MAVLink_command_long_message(
                    target, 1, mav.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0
                )
                sock.sendto(tx.encode(cmd), ("127.0.0.1", port))
            await until(lambda: runner.stats.unrouted_in == 1, "the unroutable command")
            await until(lambda: any(m.get_type() == "AUTOPILOT_VERSION" for m in got), "AUTOPILOT_VERSION")
            await asyncio.sleep(0.1)
            stop.set()
            await task
    finally:
        loop.remove_reader(sock.fileno())
        sock.close()
    acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
    assert [a.get_srcSystem() for a in acks] == [2]
    assert {m.get_srcSystem() for m in got if m.get_type() == "HEARTBEAT"} == {1, 2}
    assert runner.stats.unrouted_in == 1


async def test_each_vehicle_sends_from_its_own_address_and_signs_when_keyed() -> None:
    key = bytes(range(32))
    port = free_udp_port()
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port))
    sock.setblocking(False)
    strict = MavCodec(255, 190, signing_key=key)  # no allow_unsigned: only signed frames pass
    sources: dict[int, set[tuple[str, int]]] = defaultdict(set)
    fleet = build_fleet(two_vehicle_profile(), seed=1, signing_required=True)  # type: ignore[arg-type]
    runner = SimRunner(fleet, f"udpout:127.0.0.1:{port}", speedup=20.0, signing_key=key)
    loop = asyncio.get_running_loop()
    replies: list[MAVLinkMessage] = []

    def readable() -> None:
        while True:
            try:
                data, addr = sock.recvfrom(65536)
            except BlockingIOError:
                return
            for m in strict.decode(data):
                sources[m.get_srcSystem()].add(addr)
                replies.append(m)

    loop.add_reader(sock.fileno(), readable)
    try:
        async with runner:
            stop = asyncio.Event()
            task = asyncio.create_task(runner.run(duration_s=1000.0, stop=stop))
            await until(lambda: bool(sources[1] and sources[2]), "telemetry of both vehicles")
            addr1 = next(iter(sources[1]))
            unsigned = MavCodec(255, 190)
            signed = MavCodec(255, 190, signing_key=key)
            arm = mav.MAVLink_command_long_message(
                1, 1, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
            )
            sock.sendto(unsigned.encode(arm), addr1)
            await until(lambda: fleet.by_sysid(1).stats.unsigned_dropped == 1, "the unsigned command dropped")
            sock.sendto(signed.encode(arm), addr1)
            await until(lambda: any(m.get_type() == "COMMAND_ACK" for m in replies), "the COMMAND_ACK")
            await until(lambda: strict.stats.messages > 300, "300 signed messages")
            stop.set()
            await task
    finally:
        loop.remove_reader(sock.fileno())
        sock.close()
    assert len(sources[1]) == 1 and len(sources[2]) == 1 and sources[1] != sources[2]
    assert strict.stats.bad_signature == 0 and strict.stats.messages > 300  # everything it sent was signed
    assert [m.result for m in replies if m.get_type() == "COMMAND_ACK"] == [mav.MAV_RESULT_ACCEPTED]
    assert any("unsigned COMMAND_LONG" in str(m.text) for m in replies if m.get_type() == "STATUSTEXT")
    ap1 = fleet.by_sysid(1)
    assert ap1.stats.unsigned_dropped == 1 and not ap1.armed


async def test_truth_csv_is_a_uniform_grid_that_tracks_io_reads(tmp_path: object) -> None:
    profile = load_profile(PROFILES / "sim_small.yaml")
    fleet = build_fleet(profile, profile_path=PROFILES / "sim_small.yaml")
    path = tmp_path / "truth.csv"  # type: ignore[operator]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    runner = SimRunner(fleet, f"udpout:127.0.0.1:{sink.getsockname()[1]}", speedup=50.0,
                       truth=TruthWriter(path, roles=["tracker"]), truth_period_s=2.0)  # fmt: skip
    async with runner:
        await runner.run(duration_s=60.0)
    sink.close()
    tracks = load_tracks_csv(path)
    assert tracks.names == ("tracker-2", "tracker-3", "tracker-4", "tracker-5")
    assert tracks.step_s == pytest.approx(2.0) and tracks.t_s[0] == 0.0 and tracks.t_s[-1] == 60.0
    from companion.core.scenario import chapter5_scenario

    ref = chapter5_scenario(3, duration_s=60.0)
    assert tracks.pos_m[0] == pytest.approx(ref.pos_m[0], abs=1e-3)  # tracker-2 flies scenario 3, index 0


async def test_stop_event_ends_the_run_promptly() -> None:
    fleet = build_fleet(two_vehicle_profile(), seed=1)  # type: ignore[arg-type]
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    runner = SimRunner(fleet, f"udpout:127.0.0.1:{sink.getsockname()[1]}", speedup=1.0)
    stop = asyncio.Event()
    async with runner:
        task = asyncio.create_task(runner.run(None, stop))
        await asyncio.sleep(0.3)
        t0 = time.monotonic()
        stop.set()
        await task
        assert time.monotonic() - t0 < 0.5
    sink.close()
