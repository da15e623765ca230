"""MAVProxy (headless, stdin commands) on the companion's component: it fetches the whole parameter list
of 1:191 and sets RLY_RANGE_M, which the running service takes, and it commands the relay through the
companion's forward; the same over a signed link, with MAVProxy's ``signing key`` and the sim fleet
signing with the same passphrase."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest
from service_support import free_udp_port, options, wait_for

from companion.service.service import Service

pytestmark = pytest.mark.timeout(180)
MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
MODULES = "log,param,mode,cmdlong,misc,output,arm,signing,relay,battery,rc"  # no terrain (it downloads)
PASSPHRASE = "mavproxy-shares-this"  # MAVProxy's `signing key` takes one word (args[0])


def _saved_params(base: Path) -> dict[str, str]:
    """The parameters MAVProxy saved (its .parm files: one per component, written when complete)."""
    out: dict[str, str] = {}
    for p in base.rglob("*.parm"):
        for line in p.read_text().splitlines():
            words = line.split()
            if len(words) >= 2:
                out[words[0]] = words[1]
    return out


async def _mavproxy_session(tmp_path: Path, signed: bool) -> None:
    port = free_udp_port()
    flags = ["--gcs", f"udpout:127.0.0.1:{port}", "--tlog", str(tmp_path / "companion.tlog")]
    if signed:
        key = tmp_path / "key.txt"
        key.write_text(PASSPHRASE + "\n")
        flags += ["--signing-key-file", str(key)]
    opts = options("ci", "--sim", "--speedup", "10", "--duration", "5000", "--no-console", *flags)
    proc = await asyncio.create_subprocess_exec(
        sys.executable, str(MAVPROXY), f"--master=udpin:127.0.0.1:{port}", "--target-system=1",
        "--target-component=191", f"--state-basedir={tmp_path}", f"--default-modules={MODULES}",
        "--logfile=mavproxy.tlog",
        stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.STDOUT, stdin=asyncio.subprocess.PIPE,
        cwd=tmp_path,
    )  # fmt: skip
    assert proc.stdin is not None
    if signed:
        proc.stdin.write(f"signing key {PASSPHRASE}\n".encode())
        await proc.stdin.drain()
    svc = Service(opts)
    run = asyncio.create_task(svc.run())
    output = b""
    try:
        for _ in range(600):  # MAVProxy fetches the target's parameters and saves them when complete
            await asyncio.sleep(0.1)
            if "RLY_RANGE_M" in _saved_params(tmp_path):
                break
        proc.stdin.write(b"param set RLY_RANGE_M 60000\n")
        await proc.stdin.drain()
        assert await wait_for(lambda: svc.component.table.get("RLY_RANGE_M") == 60000.0, 60.0)
        proc.stdin.write(b"param set RLY_MODE 7\n")  # out of range: refused, the value stays
        await proc.stdin.drain()
        assert await wait_for(lambda: svc.component.handler.counts["param_refused"] >= 1, 60.0)
        assert svc.component.table.get("RLY_MODE") == 1.0
        # ... and commands the fleet through the companion: the relay (1:1) to LOITER
        proc.stdin.write(b"set target_component 1\nlong DO_SET_MODE 1 12\n")
        await proc.stdin.drain()
        relay = svc.fleet.get(1)
        assert relay is not None
        assert await wait_for(lambda: relay.mode_name() == "LOITER", 60.0), relay.mode_name()
    finally:
        svc.stop()
        report = await asyncio.wait_for(run, 60)
        proc.stdin.write(b"exit\n")
        proc.terminate()
        try:
            output, _ = await asyncio.wait_for(proc.communicate(), timeout=15)
        except TimeoutError:
            proc.kill()
            output, _ = await proc.communicate()
    text = output.decode(errors="replace")
    values = _saved_params(tmp_path)
    assert float(values["RLY_RANGE_M"]) == 50000.0 and float(values["RLY_MODE"]) == 1.0, text
    # MAVProxy writes the .parm file once it holds every index 0..count-1
    assert set(values) == {spec.name for spec in svc.component.table.specs}, text
    assert report["counters"]["component"]["param_list"] >= 1
    if signed:
        gcs_link = next(v for k, v in report["counters"]["signing"]["links"].items() if k.startswith("gcs"))
        assert gcs_link["good"] > 0  # MAVProxy signed, and the companion took it
        assert report["counters"]["component"]["param_set"] >= 1


async def test_mavproxy_fetches_and_sets_the_companion_parameters(tmp_path: Path) -> None:
    await _mavproxy_session(tmp_path, signed=False)


async def test_mavproxy_with_the_key_on_a_signed_link(tmp_path: Path) -> None:
    await _mavproxy_session(tmp_path, signed=True)
