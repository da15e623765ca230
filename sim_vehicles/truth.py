"""True trajectories as CSV, for scoring: ``t_s,vehicle,x_m,y_m`` plus the rest of the true state.

Rows are time-major on a uniform grid (every vehicle at every ``k * period_s``), which is what
``companion.tracks_io.load_tracks_csv`` needs, so a truth file (filtered to the trackers with ``roles``)
feeds ``companion bench relay --tracks`` directly. Columns::

    t_s,vehicle,x_m,y_m,up_m,vx_mps,vy_mps,vz_mps,speed_mps,heading_deg,sysid,role,mode,armed

(ENU metres about the profile origin, m/s, compass heading in degrees). The file is flushed at least
once per ``flush_wall_s`` of wall time and on close, so a crash loses at most that much.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TextIO

from companion.errors import InputError
from sim_vehicles.autopilot import Autopilot

COLUMNS = (
    "t_s",
    "vehicle",
    "x_m",
    "y_m",
    "up_m",
    "vx_mps",
    "vy_mps",
    "vz_mps",
    "speed_mps",
    "heading_deg",
    "sysid",
    "role",
    "mode",
    "armed",
)


class TruthWriter:
    """Append truth rows to ``path`` (created, parent directories too; existing file replaced)."""

    def __init__(
        self, path: str | Path, *, roles: Sequence[str] | None = None, flush_wall_s: float = 1.0
    ) -> None:
        self.path = Path(path)
        self.roles = None if roles is None else frozenset(roles)
        self._flush_wall_s = flush_wall_s
        self.rows = 0
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._fh: TextIO | None = open(self.path, "w", encoding="utf-8", newline="")  # noqa: SIM115
        except OSError as exc:
            raise InputError(f"{self.path}: cannot write truth CSV: {exc.strerror or exc}") from exc
        self._fh.write(",".join(COLUMNS) + "\n")
        self._fh.flush()  # a sim stopped (or killed) before its first flush still leaves a truth file
        self._last_flush = time.monotonic()

    def write(self, t_s: float, autopilots: Iterable[Autopilot]) -> None:
        """One row per vehicle (in the given order) of its true state, the vehicle advanced to ``t_s``."""
        fh = self._fh
        if fh is None:
            return
        lines = []
        for ap in autopilots:
            spec = ap.vehicle.spec
            if self.roles is not None and spec.role not in self.roles:
                continue
            ap.vehicle.advance_to(t_s)
            tr = ap.vehicle.truth()
            heading = math.degrees(math.pi / 2.0 - tr.yaw_rad) % 360.0
            lines.append(
                f"{t_s:.3f},{spec.name},{tr.x_m:.3f},{tr.y_m:.3f},{tr.up_m:.3f},{tr.vx_mps:.4f},"
                f"{tr.vy_mps:.4f},{tr.vz_mps:.4f},{tr.speed_mps:.4f},{heading:.3f},{spec.sysid},{spec.role},"
                f"{ap.mode.name},{int(ap.armed)}\n"
            )
        fh.writelines(lines)
        self.rows += len(lines)
        now = time.monotonic()
        if now - self._last_flush >= self._flush_wall_s:
            fh.flush()
            self._last_flush = now

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None
