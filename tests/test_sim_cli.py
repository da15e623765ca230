"""``companion sim`` and ``companion bench sim``: bad input is one line and exit 2, a short run writes the
truth CSV, SIGTERM stops it cleanly, the bench saves its JSON."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from sim_support import PROFILES

from companion.cli import main
from companion.mavlink.codec import MavCodec
from companion.tracks_io import load_tracks_csv

pytestmark = pytest.mark.timeout(120)


def run_cli(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        ([str(PROFILES / "sim_bad.yaml")], "vehicles.0.kind"),
        ([str(PROFILES / "no_such_profile.yaml")], "cannot read profile"),
        ([str(PROFILES / "sim_small.yaml"), "--connect", "bogus:1"], "unknown endpoint type 'bogus'"),
        (
            [str(PROFILES / "sim_small.yaml"), "--connect", "udpout:127.0.0.1:99999"],
            "port 99999 out of range",
        ),
        ([str(PROFILES / "sim_small.yaml"), "--speedup", "-3"], "--speedup"),
        ([str(PROFILES / "sim_small.yaml"), "--duration", "nan"], "--duration"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(
    args: list[str], expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = run_cli(["sim", *args], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("companion: error:") and expected in lines[0]
    assert "Traceback" not in err + out


def test_short_run_writes_the_truth_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    truth = tmp_path / "truth.csv"
    args = [
        "sim",
        str(PROFILES / "sim_small.yaml"),
        "--connect",
        f"udpout:127.0.0.1:{sink.getsockname()[1]}",
        "--speedup",
        "50",
        "--duration",
        "40",
        "--truth",
        str(truth),
        "--truth-roles",
        "tracker",
        "--quiet",
    ]
    code, out, _ = run_cli(args, capsys)
    sink.close()
    assert code == 0
    assert "sim: 5 vehicles, 40.0 s vehicle time" in out and "truth:" in out
    tracks = load_tracks_csv(truth)
    assert tracks.n == 4 and tracks.t_s[-1] == 40.0


def test_sigterm_stops_the_sim_cleanly(tmp_path: Path) -> None:
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    sink.settimeout(20.0)
    truth = tmp_path / "truth.csv"
    cmd = [
        sys.executable,
        "-m",
        "companion",
        "sim",
        str(PROFILES / "sim_small.yaml"),
        "--connect",
        f"udpout:127.0.0.1:{sink.getsockname()[1]}",
        "--speedup",
        "10",
        "--truth",
        str(truth),
        "--quiet",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    codec = MavCodec(255, 190)
    first: dict[int, int] = {}
    try:
        flown_ms = 0
        while flown_ms < 6000:  # wait until a vehicle has flown 6 s of vehicle time (by its time_boot_ms)
            for m in codec.decode(sink.recv(65536)):
                if m.get_type() == "GLOBAL_POSITION_INT":
                    first.setdefault(m.get_srcSystem(), m.time_boot_ms)
                    flown_ms = max(flown_ms, m.time_boot_ms - first[m.get_srcSystem()])
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
        sink.close()
    assert proc.returncode == 0, err
    assert "sim: 5 vehicles" in out
    tracks = load_tracks_csv(truth)  # flushed and complete up to the stop
    assert tracks.n == 5 and tracks.t_s[-1] >= 4.0  # rows up to the last truth period flown


def test_bench_sim_saves_json(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_json = tmp_path / "bench.json"
    args = [
        "bench",
        "sim",
        "--vehicles",
        "2",
        "--speedups",
        "5,10",
        "--seconds",
        "0.5",
        "--repeats",
        "1",
        "--out",
        str(out_json),
    ]
    code, out, _ = run_cli(args, capsys)
    assert code == 0 and "ceiling for 2 vehicles" in out
    data = json.loads(out_json.read_text())
    (fleet,) = data["fleets"]
    assert fleet["vehicles"] == 2 and fleet["steps"][0]["speedup"] == 5.0
    step = fleet["steps"][0]["median"]
    assert step["gpi_per_wall_s"] > 0 and step["ratio"] > 0
