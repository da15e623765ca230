"""The service closed loop over 127.0.0.1 with real components: sim vehicles (a `companion sim` child),
pymavlink and MAVProxy as ground stations, the tlog read back by pymavlink, and the live score against
the offline bench for the same Chapter 5 scenario and algorithm."""

from __future__ import annotations

import asyncio
import json
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from service_support import free_udp_port, options

from companion.bench.relay import BenchSettings, RunSpec, Task, run_task
from companion.mavlink.dialect import mavlink as mav
from companion.service.report import load_truth
from companion.service.service import Service

SCENARIO_1 = [f"--set=vehicles.{k}.motion.scenario=1" for k in (1, 2, 3)]


@pytest.mark.timeout(240)
async def test_live_run_scores_what_the_offline_bench_scores(tmp_path: Path) -> None:
    """Chapter 5 scenario 1, 50 km multi-hop, centre of mass (the most path-sensitive algorithm: any
    guidance the relay did not fly would show) for 40 min: live within 2 percentage points of the bench."""
    duration = 2400.0
    report = tmp_path / "live.json"
    opts = options(
        "thesis_relay",
        "--sim",
        "--speedup",
        "50",
        "--duration",
        str(duration),
        "--range-km",
        "50",
        "--mode",
        "multi",
        "--algorithm",
        "center_of_mass",
        "--no-console",
        "--report",
        str(report),
        "--mavlink",
        "udpin:127.0.0.1:0",
        *SCENARIO_1,
    )
    live = await Service(opts).run()
    bench = run_task(
        Task(1, 50.0, "multi", (RunSpec("center_of_mass", 0),), BenchSettings(duration_s=duration))
    )[0]
    health = live["health"]
    if health["clock_rate_mismatch"] is not None or health["episode_count"] > 2:
        # a machine too busy for x50 (the sim itself slower than x50): the run is not the scenario the bench
        # flies, and the service must have said so, by how much (the agreement is measured when it keeps up)
        assert health["max_lag_s"] > 0.0 and live["counters"]["events"] > 0, health
        return
    assert live["ideal_s"] == pytest.approx(bench["ideal_s"], abs=4.0)  # the same scenario, the same grid
    assert live["ratio"] == pytest.approx(bench["ratio"], abs=0.02), (live["ratio"], bench["ratio"])
    assert bench["ratio"] < 0.95  # a run where the relay's path decides the score
    drv = live["counters"]["driver"]
    assert drv["state"] == "stopped" and drv["engagements"] >= 1 and drv["guidance"] == "reposition"
    # streamed above 2 Hz of vehicle time - or the service said it fell behind (a loaded machine at x50)
    assert live["setpoints_sent"] > duration * 2.0 or live["health"]["episode_count"] > 0, live["health"]
    assert live["plans"] >= duration / 2.0 * 0.95
    assert json.loads(report.read_text())["ratio"] == live["ratio"]
    truth = load_truth(live["files"]["truth"])
    relay = truth.pos_m[1]
    assert np.hypot(*(relay[-1] - relay[0])) > 10_000.0  # it flew the plans (a loitering relay stays put)
    plot = Path(live["files"]["plots"][0])
    assert plot.name.endswith("_trajectory.png") and plot.stat().st_size > 10_000  # noqa: ASYNC240


def _gcs_session(port: int, relay: int, deadline_s: float) -> dict[str, object]:
    """A pymavlink GCS (mavutil, blocking, in a thread): what it saw, and whether commands went through."""
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255, source_component=190)
    seen: dict[str, object] = {
        "heartbeats": set(),
        "values": set(),
        "texts": [],
        "param": None,
        "mode_ack": None,
    }
    end = time.monotonic() + deadline_s
    asked = commanded = False
    try:
        while time.monotonic() < end:
            m = gcs.recv_match(blocking=True, timeout=0.2)
            if m is None:
                continue
            t = m.get_type()
            src = (m.get_srcSystem(), m.get_srcComponent())
            if t == "HEARTBEAT":
                seen["heartbeats"].add((src, m.type))  # type: ignore[attr-defined]
            elif t == "NAMED_VALUE_FLOAT":
                seen["values"].add(m.name)  # type: ignore[attr-defined]
            elif t == "STATUSTEXT" and src[1] == 191:
                seen["texts"].append(m.text)  # type: ignore[attr-defined]
            elif t == "PARAM_VALUE" and src[0] == 3:
                seen["param"] = (m.param_id, m.param_value)
            elif t == "COMMAND_ACK" and src[0] == relay and m.command == mav.MAV_CMD_DO_SET_MODE:
                seen["mode_ack"] = m.result
            hb = seen["heartbeats"]
            if not asked and any(s == (3, 1) for s, _ in hb):  # type: ignore[attr-defined]
                gcs.mav.param_request_read_send(3, 1, b"SYSID_THISMAV", -1)
                asked = True
            engaged = any("engaged" in x for x in seen["texts"])  # type: ignore[attr-defined]
            if not commanded and engaged and seen["param"] is not None and "conn_prob" in seen["values"]:  # type: ignore[operator]
                gcs.mav.command_long_send(
                    relay, 1, mav.MAV_CMD_DO_SET_MODE, 0, 1, 12, 0, 0, 0, 0, 0
                )  # LOITER
                commanded = True
            if commanded and seen["mode_ack"] is not None and any("operator" in x for x in seen["texts"]):  # type: ignore[attr-defined]
                break
    finally:
        gcs.close()
    return seen


@pytest.mark.timeout(120)
async def test_gcs_sees_the_fleet_and_the_companion_commands_pass_and_the_tlog_reopens(
    tmp_path: Path,
) -> None:
    gcs_port = free_udp_port()
    tlog = tmp_path / "run.tlog"
    opts = options(
        "ci",
        "--sim",
        "--speedup",
        "10",
        "--duration",
        "600",
        "--gcs",
        f"udpout:127.0.0.1:{gcs_port}",
        "--tlog",
        str(tlog),
        "--no-console",
        "--mavlink",
        "udpin:127.0.0.1:0",
    )
    svc = Service(opts)
    run = asyncio.create_task(svc.run())
    seen = await asyncio.to_thread(_gcs_session, gcs_port, 1, 60.0)
    await asyncio.sleep(0.5)  # let the relay's HEARTBEAT show the operator's mode
    svc.stop()
    report = await asyncio.wait_for(run, 30)
    hb = seen["heartbeats"]
    assert {((s, 1), mav.MAV_TYPE_FIXED_WING) for s in (1, 2, 3, 4)} <= hb, hb  # forwarded vehicles
    assert ((1, 191), mav.MAV_TYPE_ONBOARD_CONTROLLER) in hb  # the companion itself
    assert {"conn_prob", "connected", "plan_ms", "trackers"} <= seen["values"]  # type: ignore[operator]
    assert seen["param"] == ("SYSID_THISMAV", 3.0)  # GCS -> router -> vehicle 3 -> back to the GCS
    assert seen["mode_ack"] == mav.MAV_RESULT_ACCEPTED
    assert any("discovered" in t for t in seen["texts"])  # type: ignore[attr-defined]
    assert report["counters"]["service"]["operator_commands"] >= 1
    assert report["counters"]["driver"]["state"] == "stopped"
    # the tlog: pymavlink reads every record back, ours (component 191) and the vehicles'
    log = mavutil.mavlink_connection(str(tlog))
    srcs: set[tuple[int, int]] = set()
    types: set[str] = set()
    n = 0
    while (m := log.recv_match()) is not None:
        n += 1
        srcs.add((m.get_srcSystem(), m.get_srcComponent()))
        types.add(m.get_type())
    assert n >= report["messages_in"] * 0.99
    assert {(1, 191), (1, 1), (2, 1), (3, 1), (4, 1), (255, 190)} <= srcs
    assert {
        "SET_POSITION_TARGET_GLOBAL_INT",
        "COMMAND_INT",
        "NAMED_VALUE_FLOAT",
        "GLOBAL_POSITION_INT",
    } <= types


MAVPROXY = Path(sys.executable).parent / "mavproxy.py"
MODULES = "log,param,mode,cmdlong,misc,output,arm,wp,rally,fence,signing,relay,battery,rc"  # no terrain


@pytest.mark.timeout(120)
async def test_mavproxy_headless_sees_forwarded_traffic_and_the_companion_values(tmp_path: Path) -> None:
    port = free_udp_port()
    opts = options(
        "ci",
        "--sim",
        "--speedup",
        "5",
        "--gcs",
        f"udpout:127.0.0.1:{port}",
        "--no-console",
        "--mavlink",
        "udpin:127.0.0.1:0",
    )
    proc = await asyncio.create_subprocess_exec(
        sys.executable,
        str(MAVPROXY),
        f"--master=udpin:127.0.0.1:{port}",
        "--daemon",
        "--non-interactive",
        f"--state-basedir={tmp_path}",
        f"--default-modules={MODULES}",
        "--logfile=mavproxy.tlog",
        stdout=asyncio.subprocess.PIPE,
        stderr=asyncio.subprocess.STDOUT,
        stdin=asyncio.subprocess.DEVNULL,
        cwd=tmp_path,
    )
    svc = Service(opts)
    run = asyncio.create_task(svc.run())
    try:
        logs = tmp_path / "mavproxy.tlog"
        for _ in range(200):
            await asyncio.sleep(0.1)
            if logs.exists() and logs.stat().st_size > 20_000:
                break
        await asyncio.sleep(1.0)
    finally:
        svc.stop()
        await asyncio.wait_for(run, 30)
        proc.terminate()
        try:
            raw, _ = await asyncio.wait_for(proc.communicate(), timeout=15)
        except TimeoutError:
            proc.kill()
            raw, _ = await proc.communicate()
    output = raw.decode(errors="replace")
    assert "Detected vehicle" in output, output
    log = mavutil.mavlink_connection(str(tmp_path / "mavproxy.tlog"))
    values, srcs = set(), set()
    while (m := log.recv_match()) is not None:
        srcs.add((m.get_srcSystem(), m.get_srcComponent(), m.get_type()))
        if m.get_type() == "NAMED_VALUE_FLOAT":
            values.add(m.name)
    assert {"conn_prob", "connected", "plan_ms"} <= values, values
    assert {(s, 1, "GLOBAL_POSITION_INT") for s in (1, 2, 3, 4)} <= srcs
    assert (1, 191, "HEARTBEAT") in srcs


async def test_a_signal_while_the_plots_draw_keeps_the_report(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A run ended by --duration draws its plots after the tasks stopped; the service keeps SIGINT/SIGTERM
    until the report is written (the default action would kill it there), and the report is on disk before
    the first plot (a stop while they draw loses no recorded data)."""
    import signal

    from companion.service import runtime

    report_path = tmp_path / "report.json"
    seen: list[tuple[bool, bool]] = []
    draw = runtime.save_plots

    def save_plots(*args: object, **kwargs: object) -> list[str]:
        seen.append((signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL, report_path.exists()))
        return draw(*args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(runtime, "save_plots", save_plots)
    opts = options("ci", "--sim", "--speedup", "50", "--duration", "120", "--no-console",
                   "--report", str(report_path))  # fmt: skip
    report = await asyncio.wait_for(Service(opts).run(), 120)
    assert seen == [(True, True)]
    assert json.loads(report_path.read_text())["files"]["plots"] == report["files"]["plots"]
