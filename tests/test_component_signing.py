"""MAVLink 2 signing on the companion's links over 127.0.0.1, with the signing sim fleet (``--sim`` hands
it the key file): a signed ground station is answered and commands the relay; every frame the companion
sends is signed with the key; a stranger's unsigned PING, DISARM, DO_SET_MODE and DO_REPOSITION reach
neither the companion nor a vehicle (counted); the tlog holds no signed frame."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path
from typing import Any

import pytest
from gcs_support import ThreadGcs
from service_support import options, wait_for

from companion.cli import main
from companion.mavlink.dialect import MAVLinkMessage
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.signing import key_from_text
from companion.mavlink.tlog import read_tlog
from companion.service.service import Service

pytestmark = pytest.mark.timeout(180)
COMP, RELAY = (1, 191), (1, 1)
PASSPHRASE = "correct horse battery staple"


async def _peer(sysid: int, key: bytes | None) -> ThreadGcs:
    return ThreadGcs(sysid, key)


async def _heartbeats(peers: list[ThreadGcs], to: tuple[str, int]) -> None:
    """A GCS sends HEARTBEAT at 1 Hz (udpin links forget peers silent for 10 s)."""
    hb = mav.MAVLink_heartbeat_message(mav.MAV_TYPE_GCS, mav.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)
    while True:
        for p in peers:
            p.send(hb, to)
        await asyncio.sleep(1.0)


def _cmd(target: tuple[int, int], command: int, *p: float) -> MAVLinkMessage:
    params = [*p, *([0.0] * (7 - len(p)))]
    return mav.MAVLink_command_long_message(target[0], target[1], command, 0, *params)


async def test_signed_gcs_is_answered_a_strangers_unsigned_commands_reach_nothing(tmp_path: Path) -> None:
    keyfile = tmp_path / "key.txt"
    keyfile.write_text(PASSPHRASE + "\n")
    key = key_from_text(PASSPHRASE)
    tlog = tmp_path / "f.tlog"
    opts = options(
        "ci", "--sim", "--speedup", "20", "--duration", "5000", "--no-console",
        "--signing-key-file", str(keyfile), "--gcs", "udpin:127.0.0.1:0", "--tlog", str(tlog),
    )  # fmt: skip
    svc = Service(opts)
    task: asyncio.Task[dict[str, Any]] = asyncio.create_task(svc.run())
    gcs, stranger = await _peer(255, key), await _peer(250, None)
    try:
        assert await wait_for(lambda: svc.started, 60.0)
        ep = svc.links.of_kind("gcs")[0]
        to = ep.local_address  # type: ignore[attr-defined]
        beat = asyncio.create_task(_heartbeats([gcs, stranger], to))
        assert await wait_for(lambda: gcs.of("HEARTBEAT", RELAY) and gcs.of("HEARTBEAT", COMP), 60.0)
        # an unsigned PING is not answered; the signed one after it is
        stranger.send(mav.MAVLink_ping_message(1, 77, 0, 0), to)
        gcs.send(mav.MAVLink_ping_message(1, 77, 0, 0), to)
        gcs.send(mav.MAVLink_ping_message(2, 78, 0, 0), to)
        assert await wait_for(lambda: [m for m in gcs.of("PING", COMP) if m.seq == 78], 30.0)
        assert [m.target_system for m in gcs.of("PING", COMP)] == [255, 255]  # none for the stranger
        assert not stranger.of("PING", COMP)
        # a signed frame replayed (the same bytes twice) is answered once; the replay is counted
        frame = gcs.codec.encode(mav.MAVLink_ping_message(3, 90, 0, 0))
        gcs.send_raw(frame, to)
        gcs.send_raw(frame, to)
        gcs.send(mav.MAVLink_ping_message(4, 91, 0, 0), to)
        assert await wait_for(lambda: [m for m in gcs.of("PING", COMP) if m.seq == 91], 30.0)
        assert [m.seq for m in gcs.of("PING", COMP)] == [77, 78, 90, 91]
        # the parameter protocol works over the signed link
        gcs.send(mav.MAVLink_param_request_list_message(*COMP), to)
        assert await wait_for(lambda: len({m.param_index for m in gcs.of("PARAM_VALUE", COMP)}) >= 7, 30.0)
        # the stranger: disarm, RTL, reposition the flying relay - unsigned, so dropped at the companion
        stranger.send(_cmd(RELAY, mav.MAV_CMD_COMPONENT_ARM_DISARM, 0.0), to)
        stranger.send(_cmd(RELAY, mav.MAV_CMD_DO_SET_MODE, 1.0, 11.0), to)
        stranger.send(
            mav.MAVLink_command_int_message(
                *RELAY, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, mav.MAV_CMD_DO_REPOSITION, 0, 0,
                -1, 1, 0, 0, 473000000, 85000000, 500.0,
            ),
            to,
        )  # fmt: skip
        # the signed GCS's mode change reaches the relay and is ACCEPTED
        gcs.send(_cmd(RELAY, mav.MAV_CMD_DO_SET_MODE, 1.0, 12.0), to)

        def mode_ack() -> list[MAVLinkMessage]:
            return [m for m in gcs.of("COMMAND_ACK", RELAY) if m.command == mav.MAV_CMD_DO_SET_MODE]

        assert await wait_for(mode_ack, 30.0)
        assert mode_ack()[0].result == mav.MAV_RESULT_ACCEPTED
        n = len(gcs.of("HEARTBEAT", RELAY))
        assert await wait_for(lambda: len(gcs.of("HEARTBEAT", RELAY)) > n, 30.0)  # one after the ACK
        last = gcs.of("HEARTBEAT", RELAY)[-1]
        assert last.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED  # still armed: the DISARM never arrived
        assert last.custom_mode == 12  # LOITER, the signed GCS's mode; not RTL (11)
        assert not [m for m in stranger.of("COMMAND_ACK", RELAY) if m.target_system == 250]  # none of its

        # the operator took the relay (LOITER): RLY_GUIDE_EN reads 0; DO_PAUSE_CONTINUE is answered
        def guide_en() -> list[float]:
            return [float(m.param_value) for m in gcs.of("PARAM_VALUE", COMP) if m.param_id == "RLY_GUIDE_EN"]

        async def read_guide_en() -> bool:
            gcs.send(mav.MAVLink_param_request_read_message(*COMP, b"RLY_GUIDE_EN", -1), to)
            await asyncio.sleep(0.2)
            return bool(guide_en()) and guide_en()[-1] == 0.0

        for _ in range(50):
            if await read_guide_en():
                break
        assert guide_en()[-1] == 0.0
        gcs.send(_cmd(COMP, mav.MAV_CMD_DO_PAUSE_CONTINUE, 1.0), to)
        assert await wait_for(
            lambda: [m for m in gcs.of("COMMAND_ACK", COMP) if m.command == mav.MAV_CMD_DO_PAUSE_CONTINUE],
            30.0,
        )
        beat.cancel()
    finally:
        svc.stop()
        report = await asyncio.wait_for(task, 60.0)
        for p in (gcs, stranger):
            p.close()
    # every frame from the companion is signed with the key (the GCS's codec verified each one)
    ours = gcs.of("HEARTBEAT", COMP) + gcs.of("PING", COMP) + gcs.of("PARAM_VALUE", COMP)
    assert ours and all(m.get_signed() for m in ours)
    assert gcs.rx.signing_counts()["bad"] == 0
    links = report["counters"]["signing"]["links"]
    gcs_link = next(v for k, v in links.items() if k.startswith("gcs"))
    assert gcs_link["rejected"] >= 6  # the stranger's HEARTBEATs, PING and three commands; the replay
    assert gcs_link["bad"] >= 1  # the replayed frame: signed with the key, but a timestamp already seen
    assert report["counters"]["driver"]["engagements"] >= 1  # the companion signs: the relay engaged
    assert gcs_link["good"] > 0 and report["counters"]["signing"]["key_id"] not in PASSPHRASE
    assert PASSPHRASE not in str(report) and key.hex() not in str(report)
    # the tlog: no signed frame, and it still holds the run
    records = list(read_tlog(tlog))
    assert len(records) > 100 and not any(m.get_signed() for _, m in records)
    assert (keyfile.parent / "key.txt.timestamp").read_text().strip().isdigit()
    # ... and `companion replay --tlog` replays it (no key needed: the log holds no signature)
    out = tmp_path / "replay.json"
    argv = ["replay", "ci", "--tlog", str(tlog), "--report", str(out), "--no-plots"]
    assert await asyncio.to_thread(main, argv) == 0
    replayed = json.loads(out.read_text())
    assert replayed["messages_in"] > 0.9 * report["messages_in"]
    assert replayed["tlog"]["speedup_source"] == "companion"
