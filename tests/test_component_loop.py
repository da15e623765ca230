"""The companion as a MAVLink component over 127.0.0.1: a raw pymavlink ground station on ``--gcs`` and the
sim fleet (``--sim``): PING, ACKs, REQUEST_MESSAGE, the whole parameter list, a live RANGE change that the
reported network follows, and a refused value."""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from gcs_support import ThreadGcs
from service_support import free_udp_port, options, wait_for

from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.signing import key_from_text
from companion.service.service import Service

pytestmark = pytest.mark.timeout(180)
COMP = (1, 191)  # the ci profile's relay system id, the onboard-computer component


def _from_companion(peer: ThreadGcs, name: str) -> list[MAVLinkMessage]:
    return [
        m for m in peer.received if m.get_type() == name and (m.get_srcSystem(), m.get_srcComponent()) == COMP
    ]


def _connected(peer: ThreadGcs, after: int) -> list[float]:
    vals = [m for m in peer.received[after:] if m.get_type() == "NAMED_VALUE_FLOAT" and m.name == "connected"]
    return [float(m.value) for m in vals]


async def _start(
    *flags: str, key: bytes | None = None
) -> tuple[Service, asyncio.Task[dict[str, Any]], ThreadGcs, tuple[str, int]]:
    gcs_port = free_udp_port()
    gcs = ThreadGcs(255, key, port=gcs_port)
    opts = options(
        "ci", "--sim", "--speedup", "25", "--duration", "5000", "--no-console",
        "--gcs", f"udpout:127.0.0.1:{gcs_port}", *flags,
    )  # fmt: skip
    svc = Service(opts)
    task = asyncio.create_task(svc.run())
    assert await wait_for(lambda: gcs.last_from is not None and _from_companion(gcs, "HEARTBEAT"), 60.0)
    assert gcs.last_from is not None
    return svc, task, gcs, gcs.last_from


async def _stop(svc: Service, task: asyncio.Task[dict[str, Any]], gcs: ThreadGcs) -> dict[str, Any]:
    svc.stop()
    report = await asyncio.wait_for(task, 60.0)
    gcs.close()
    return report


async def _param_set(gcs: ThreadGcs, to: tuple[str, int], name: bytes, value: float) -> MAVLinkMessage:
    """PARAM_SET until the PARAM_VALUE echo arrives (a GCS retries: UDP may lose either datagram)."""
    n = len(gcs.received)

    def echo() -> list[MAVLinkMessage]:
        return [m for m in gcs.received[n:] if m.get_type() == "PARAM_VALUE" and m.param_id == name.decode()]

    for _ in range(6):
        gcs.send(mav.MAVLink_param_set_message(*COMP, name, value, mav.MAV_PARAM_TYPE_REAL32), to)
        if await wait_for(echo, 5.0):
            return echo()[0]
    raise AssertionError(f"no PARAM_VALUE echo for {name!r}")


@pytest.mark.parametrize("signed", [False, True], ids=["unsigned", "signed"])
async def test_a_ground_station_sees_tunes_and_commands_the_companion(tmp_path: Path, signed: bool) -> None:
    flags = ["--report", str(tmp_path / "r.json")]
    key = None
    if signed:
        (tmp_path / "key").write_text("a-shared-passphrase\n")
        flags += ["--signing-key-file", str(tmp_path / "key")]
        key = key_from_text("a-shared-passphrase")
    svc, task, gcs, to = await _start(*flags, key=key)
    try:
        # PING, broadcast
        gcs.send(mav.MAVLink_ping_message(111, 5, 0, 0), to)
        assert await wait_for(lambda: [m for m in _from_companion(gcs, "PING") if m.seq == 5], 20.0)
        pong = next(m for m in _from_companion(gcs, "PING") if m.seq == 5)
        assert (pong.time_usec, pong.target_system, pong.target_component) == (111, 255, 190)
        # an undefined command id: UNSUPPORTED
        gcs.send(mav.MAVLink_command_long_message(*COMP, 31999, 0, 0, 0, 0, 0, 0, 0, 0), to)
        # REQUEST_MESSAGE(HEARTBEAT): ACCEPTED
        n_hb = len(_from_companion(gcs, "HEARTBEAT"))
        gcs.send(
            mav.MAVLink_command_long_message(*COMP, mav.MAV_CMD_REQUEST_MESSAGE, 0, 0, 0, 0, 0, 0, 0, 0), to
        )

        def acks() -> dict[int, int]:
            return {int(m.command): int(m.result) for m in _from_companion(gcs, "COMMAND_ACK")}

        assert await wait_for(lambda: 31999 in acks() and mav.MAV_CMD_REQUEST_MESSAGE in acks(), 20.0)
        assert acks()[31999] == mav.MAV_RESULT_UNSUPPORTED
        assert acks()[mav.MAV_CMD_REQUEST_MESSAGE] == mav.MAV_RESULT_ACCEPTED
        assert len(_from_companion(gcs, "HEARTBEAT")) > n_hb
        # the whole parameter list
        gcs.send(mav.MAVLink_param_request_list_message(*COMP), to)

        def params() -> dict[int, MAVLinkMessage]:
            return {int(m.param_index): m for m in _from_companion(gcs, "PARAM_VALUE")}

        assert await wait_for(
            lambda: params() and len(params()) == next(iter(params().values())).param_count, 20.0
        )
        count = next(iter(params().values())).param_count
        assert sorted(params()) == list(range(count))
        by_name = {m.param_id: float(m.param_value) for m in params().values()}
        assert by_name["RLY_RANGE_M"] == 50_000.0
        # the network is connected at 50 km ...
        assert await wait_for(lambda: 1.0 in _connected(gcs, 0), 60.0)
        # ... -1 is refused, the echo keeps the old value
        refused = await _param_set(gcs, to, b"RLY_RANGE_M", -1.0)
        assert float(refused.param_value) == 50_000.0
        # 1 % of the range: the companion reports the network disconnected ...
        echo = await _param_set(gcs, to, b"RLY_RANGE_M", 500.0)
        assert float(echo.param_value) == 500.0
        # (a change applies at the next plan: wait for it, or a 0 the network had at 50 km passes for it
        # and the next set joins this one, one reconfiguration)
        def applied(n: int) -> Callable[[], bool]:
            return lambda: svc.mission.counts["reconfigured"] >= n

        assert await wait_for(applied(1), 60.0)
        mark = len(gcs.received)
        assert await wait_for(lambda: 0.0 in _connected(gcs, mark), 60.0)
        # ... and connected again once it is set back
        await _param_set(gcs, to, b"RLY_RANGE_M", 50_000.0)
        assert await wait_for(applied(2), 60.0)
        mark = len(gcs.received)
        assert await wait_for(lambda: 1.0 in _connected(gcs, mark), 60.0)
    finally:
        report = await _stop(svc, task, gcs)
    if signed:  # every frame the companion sent was signed with the key and verified by the GCS
        assert all(m.get_signed() for m in gcs.received if m.get_srcComponent() == COMP[1])
        assert gcs.rx.signing_counts()["bad"] == 0 and gcs.rx.signing_counts()["good"] > 100
    comp = report["counters"]["component"]
    assert (
        comp["ping"] >= 1
        and comp["param_list"] == 1
        and comp["param_refused"] >= 1
        and comp["param_set"] >= 2
    )
    assert report["counters"]["mission"]["reconfigured"] >= 2
