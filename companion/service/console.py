"""The live console view (rich ``Live``): one row per vehicle and a status line, refreshed in wall time.

Rendering reads the service's state and never blocks the flight loop: it runs in its own task at
``refresh_hz`` of wall time (4 Hz), whatever the speed-up. With ``enabled=False`` (not a terminal, or
``--no-console``) it prints a one-line summary every ``log_every_s`` of wall time instead.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable
from typing import Any

from rich.console import Console, Group
from rich.live import Live
from rich.table import Table
from rich.text import Text

from companion.service.fleet import Fleet

StatusFn = Callable[[], dict[str, Any]]
_SHORT = {"ardupilot": "AP", "px4": "PX4", "generic": "MAV", "fixed_wing": "FW", "multirotor": "MC",
          "ground": "GND", "other": "?"}  # fmt: skip


def _age(now: float, t: float) -> str:
    return "-" if not math.isfinite(t) else f"{max(0.0, now - t):.1f}s"


def render(fleet: Fleet, status: dict[str, Any]) -> Group:
    now = float(status.get("t_s", 0.0))
    t = Table(expand=False, pad_edge=False)
    for col in ("sys", "role", "vehicle", "mode", "arm", "last msg", "east km", "north km", "state"):
        t.add_column(col, no_wrap=True)
    for v in sorted(fleet, key=lambda v: v.sysid):
        fix = v.fix
        east, north = (f"{fix.x_m / 1e3:.2f}", f"{fix.y_m / 1e3:.2f}") if fix is not None else ("-", "-")
        state = "[red]stale[/red]" if v.stale else "[green]live[/green]"
        t.add_row(
            str(v.sysid),
            v.role,
            f"{_SHORT.get(v.family, v.family)}-{_SHORT.get(v.vehicle_class, v.vehicle_class)}",
            v.mode_name(),
            "yes" if v.armed else "no",
            _age(now, v.last_msg_s),
            east,
            north,
            state,
        )
    prob = status.get("probability")
    conn = status.get("connected")
    line = Text.assemble(
        (f"t {now:8.1f}s ", "bold"),
        f"x{status.get('speedup', 1):g}  ",
        "connected ",
        ("yes" if conn else "no" if conn is not None else "-", "green" if conn else "red"),
        f"  p={prob:.3f}" if isinstance(prob, float) and math.isfinite(prob) else "  p=-",
        f"  plans {status.get('plans', 0)}  relay {status.get('driver_state', '-')}"
        f"  setpoints {status.get('setpoints_sent', 0)}  in {status.get('messages_in', 0)}"
        f"  out {status.get('messages_out', 0)}  bad {status.get('bad_data', 0)}",
    )
    return Group(t, line)


def summary_line(status: dict[str, Any]) -> str:
    conn = status.get("connected")
    return (
        f"t={float(status.get('t_s', 0.0)):.1f}s connected={'-' if conn is None else int(bool(conn))} "
        f"plans={status.get('plans', 0)} relay={status.get('driver_state', '-')} "
        f"setpoints={status.get('setpoints_sent', 0)} in={status.get('messages_in', 0)}"
    )


async def run_console(
    fleet: Fleet,
    status: StatusFn,
    *,
    enabled: bool,
    refresh_hz: float = 4.0,
    log_every_s: float = 10.0,
    console: Console | None = None,
) -> None:
    """Until cancelled: a Live view (``enabled``) or periodic summary lines on stderr."""
    con = console or Console(stderr=True)
    if not enabled:
        out = con.file
        while True:
            await asyncio.sleep(log_every_s)
            # plain text, not con.print: rich caches the cell width of every word it wraps (4096 entries),
            # and each line's numbers are new words: 0.67 MB an hour of the soak's RSS creep
            out.write(summary_line(status()) + "\n")
            out.flush()
    with Live(render(fleet, status()), console=con, refresh_per_second=refresh_hz, transient=False) as live:
        while True:
            await asyncio.sleep(1.0 / refresh_hz)
            live.update(render(fleet, status()))
