"""The burst bench's readings (companion/bench/burst.py): guidance gaps and the relay's late or lost fixes
from a tlog, and a socket's kernel receive queue from /proc/net/udp.

Correctness only: the burst figures come from ``companion bench reliability --only burst``.
"""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from companion.bench.burst import guidance_gaps, relay_fixes, udp_queue
from companion.mavlink.codec import MavCodec
from companion.mavlink.dialect import mavlink as mav
from companion.mavlink.tlog import TlogWriter

T0 = 1_800_000_000.0  # unix s of the first record


def _fix(boot_ms: int) -> mav.MAVLink_global_position_int_message:
    return mav.MAVLink_global_position_int_message(boot_ms, 473977420, 85455940, 1488000, 10**6, 0, 0, 0, 0)


def _target() -> mav.MAVLink_set_position_target_global_int_message:
    return mav.MAVLink_set_position_target_global_int_message(
        0, 1, 1, mav.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b0000_1111_1111_1000, 473977420, 85455940, 1000.0,
        0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip


def _tlog(path: Path, *, late_s: float, late_at: int, lost_at: int) -> None:
    """The relay (1, 1) sends a fix every 0.2 s (read 2 ms after its boot time; fix ``late_at`` read
    ``late_s`` late; fix ``lost_at`` never arrives); the companion (1, 191) a target after each fix read."""
    relay, own = MavCodec(1, 1), MavCodec(1, 191)
    w = TlogWriter(path, now=lambda: T0)
    for k in range(40):
        frame = relay.encode(_fix(k * 200))
        if k == lost_at:
            continue  # sent, never read: its sequence number is missing
        t = T0 + k * 0.2 + 0.002 + (late_s if k == late_at else 0.0)
        w.write(frame, t)
        w.write(own.encode(_target()), t + 0.001)
    w.close()


def test_a_late_and_a_lost_relay_fix_are_read_from_the_tlog(tmp_path: Path) -> None:
    path = tmp_path / "burst.tlog"
    _tlog(path, late_s=0.13, late_at=25, lost_at=30)
    t_base = T0 + 4.0  # the "burst": fixes before it set the floor of the read-minus-boot offset
    got = relay_fixes(str(path), 1, T0 + 4.0, T0 + 8.0, t_base)
    assert got["relay_fixes"] == 19  # 20 fixes from 4.0 s on, one lost
    assert got["relay_fix_late_max_s"] == pytest.approx(0.13, abs=1e-3)
    assert got["relay_fix_late_max_at_s"] == pytest.approx(25 * 0.2 + 0.002 + 0.13 - 4.0, abs=1e-3)
    assert got["relay_fix_late_median_s"] == pytest.approx(0.0, abs=1e-3)
    assert got["relay_datagrams_lost"] == 1
    assert got["relay_first_lost_at_s"] == pytest.approx(31 * 0.2 + 0.002 - 4.0, abs=1e-3)


def test_guidance_gaps_name_the_longest_and_when_it_ended(tmp_path: Path) -> None:
    path = tmp_path / "burst.tlog"
    _tlog(path, late_s=0.13, late_at=25, lost_at=30)
    got = guidance_gaps(str(path), (1, 191), T0 + 4.0, T0 + 8.0)
    assert got["gap_median_s"] == pytest.approx(0.2, abs=1e-3)
    assert got["gap_max_s"] == pytest.approx(0.4, abs=1e-3)  # the lost fix: no target for 0.4 s
    assert got["gap_max_end_unix_s"] == pytest.approx(T0 + 31 * 0.2 + 0.003, abs=1e-3)
    clean = relay_fixes(str(path), 1, T0 + 0.5, T0 + 3.9, T0 + 0.5)
    assert clean["relay_datagrams_lost"] == 0
    assert clean["relay_fix_late_max_s"] == pytest.approx(0.0, abs=1e-3)


def test_the_kernel_queue_of_a_socket_is_read_from_proc() -> None:
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        rx.bind(("127.0.0.1", 0))
        port = rx.getsockname()[1]
        assert udp_queue(port) == (0, 0)
        for _ in range(3):
            tx.sendto(b"x" * 100, ("127.0.0.1", port))
        queued, drops = udp_queue(port) or (0, -1)
        assert queued >= 300 and drops == 0  # the kernel counts its own overhead per datagram too
        rx.setblocking(False)
        for _ in range(3):
            rx.recv(2048)
        assert udp_queue(port) == (0, 0)
    finally:
        rx.close()
        tx.close()
