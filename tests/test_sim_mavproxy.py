"""MAVProxy (headless: --non-interactive, no terrain module: it reaches the internet), a real peer:
it connects to the sim, fetches the parameters, shows the mode, and forwards the stream with --out."""

from __future__ import annotations

import asyncio
import socket
import sys
from pathlib import Path

import pytest
from sim_support import free_udp_port

from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import MAVLinkMessage
from companion.profiles import parse_profile
from sim_vehicles.fleet import build_fleet
from sim_vehicles.runner import SimRunner

pytestmark = pytest.mark.timeout(90)
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
# MAVProxy's default modules without terrain (it downloads tiles) and the GUI-only ones
MODULES = ",".join(
    [
        "log",
        "signing",
        "wp",
        "rally",
        "fence",
        "param",
        "relay",
        "tuneopt",
        "arm",
        "mode",
        "calibration",
        "rc",
        "auxopt",
        "misc",
        "cmdlong",
        "battery",
        "output",
    ]
)


@pytest.mark.parametrize(
    ("autopilot", "sysid_param"), [("ardupilot", "SYSID_THISMAV"), ("px4", "MAV_SYS_ID")]
)
async def test_mavproxy_connects_fetches_params_shows_mode_and_forwards(
    autopilot: str, sysid_param: str, tmp_path: Path
) -> None:
    master, out = free_udp_port(), free_udp_port()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", out))
    listener.setblocking(False)
    forwarded: list[MAVLinkMessage] = []
    codec = MavCodec(254, 190)

    def readable() -> None:
        while True:
            try:
                data = listener.recv(65536)
            except BlockingIOError:
                return
            forwarded.extend(codec.decode(data))

    profile = parse_profile(
        {
            "name": "mavproxy",
            "origin": {"lat_deg": 39.9, "lon_deg": 32.8, "alt_m": 900.0},
            "vehicles": [{"sysid": 7, "role": "relay", "autopilot": autopilot}],
        }
    )
    runner = SimRunner(build_fleet(profile), f"udpout:127.0.0.1:{master}", speedup=2.0)
    cmd = [
        sys.executable,
        str(MAVPROXY),
        f"--master=udpin:127.0.0.1:{master}",
        f"--out=udpout:127.0.0.1:{out}",
        "--non-interactive",
        f"--state-basedir={tmp_path}",
        f"--default-modules={MODULES}",
    ]
    proc = await asyncio.create_subprocess_exec(
        *cmd,
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        stdin=asyncio.subprocess.DEVNULL,
        cwd=tmp_path,
    )
    loop = asyncio.get_running_loop()
    loop.add_reader(listener.fileno(), readable)
    try:
        async with runner:
            fly = asyncio.create_task(runner.run())
            parm = tmp_path / "mav_7_1.parm"
            for _ in range(300):  # MAVProxy saves the parameters once it has them all
                await asyncio.sleep(0.1)
                if parm.exists() and sysid_param in parm.read_text():
                    break
            await asyncio.sleep(0.5)
            fly.cancel()
    finally:
        loop.remove_reader(listener.fileno())
        listener.close()
        proc.terminate()
        try:
            raw, _ = await asyncio.wait_for(proc.communicate(), timeout=15)
        except TimeoutError:
            proc.kill()
            raw, _ = await proc.communicate()
    output = raw.decode(errors="replace")
    assert "Detected vehicle 7:1" in output, output
    assert "Mode LOITER" in output  # ArduPlane LOITER (12); PX4 AUTO.LOITER is "LOITER" to mavutil too
    params = dict(line.split()[:2] for line in parm.read_text().splitlines() if line.strip())
    assert float(params[sysid_param]) == 7.0
    assert f"Received {len(params)} parameters" in output
    heartbeats = [m for m in forwarded if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 7]
    positions = [m for m in forwarded if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == 7]
    assert len(heartbeats) >= 3 and len(positions) >= 10
