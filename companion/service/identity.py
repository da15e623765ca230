"""Who a vehicle is: the (system id, component, address) that sent its autopilot HEARTBEAT, and when another
source may take that identity over.

The receive path (:mod:`companion.service.ingest`) gives the vehicle's messages to the fleet only when they
come from its *holder*: its bound component (:attr:`FleetVehicle.compid`) at the address the router holds.
Anything else claiming the system id - a second component, a second address - is a *claimant*: counted,
reported once (a ``conflict`` :class:`~companion.service.fleet.FleetEvent`), and never merged. Its messages
only feed :class:`Claims`, which moves the identity to it on evidence that it is the same vehicle:

* ``signed``: a frame whose MAVLink 2 signature the codec verified (only when a signing key is set);
* ``autopilot``: an autopilot HEARTBEAT from component 1 (MAV_COMP_ID_AUTOPILOT1, where ArduPilot and
  PX4 autopilots speak) for a vehicle held by another component: a second component that claimed the
  vehicle first - even with positions - yields to the autopilot;
* ``reboot`` / ``link``: the holder is silent (``silent_s`` of service time), and the claimant sent an
  autopilot HEARTBEAT and ``min_positions`` plausible positions that are continuous with each other and with
  the vehicle's last accepted fix, its ``time_boot_ms`` either reset (a reboot) or continuing the old stamps
  (the same vehicle on another link);
* ``unconfirmed``: the holder never gave one usable position in ``silent_s`` since it was discovered (a
  HEARTBEAT-only claim made before the real vehicle booted) while the claimant did as above.

A claimant that sends plausible positions for a vehicle whose holder also does so is never preferred: an
unsigned link cannot tell two such senders apart (that is what signing, or ``--pin-routes`` plus a
firewall, are for). With ``pinned`` no identity ever moves. State is bounded: at most ``max_claims``
claimants are followed (oldest forgotten first), at most ``max_reported`` remembered as reported.
"""

from __future__ import annotations

import math
from collections.abc import Hashable
from dataclasses import dataclass, field

from companion.core.plausibility import ClassLimits, check_report, limits_for, reachable_m
from companion.service.fleet import FleetVehicle


@dataclass(slots=True)
class _Claim:
    heartbeat: bool = False
    boot_s: list[float] = field(default_factory=list)
    track: list[tuple[float, float, float]] = field(default_factory=list)  # (service t_s, x_m, y_m)


@dataclass(frozen=True, slots=True)
class Verdict:
    """What one claimant message led to: ``report`` the conflict (first time), ``move`` (with why)."""

    report: bool
    move: str | None = None  # "signed" | "autopilot" | "reboot" | "link" | "unconfirmed"


class Claims:
    """Claimants of fleet vehicles and the evidence they brought (see the module docstring)."""

    def __init__(
        self,
        *,
        silent_s: float,
        min_positions: int = 3,
        pinned: bool = False,
        max_claims: int = 64,
        max_reported: int = 1024,
    ) -> None:
        self.silent_s = silent_s
        self.min_positions = min_positions
        self.pinned = pinned
        self.max_claims = max_claims
        self.max_reported = max_reported
        self._claims: dict[Hashable, _Claim] = {}
        self._reported: dict[Hashable, None] = {}

    def __len__(self) -> int:
        return len(self._claims)

    def _claim(self, key: Hashable) -> _Claim:
        c = self._claims.get(key)
        if c is None:
            if len(self._claims) >= self.max_claims:
                del self._claims[next(iter(self._claims))]
            c = self._claims[key] = _Claim()
        return c

    def _first_report(self, key: Hashable) -> bool:
        if key in self._reported:
            return False
        if len(self._reported) >= self.max_reported:
            del self._reported[next(iter(self._reported))]
        self._reported[key] = None
        return True

    def forget(self, key: Hashable) -> None:
        self._claims.pop(key, None)

    def observe(
        self,
        v: FleetVehicle,
        key: Hashable,
        now_s: float,
        *,
        signed: bool = False,
        heartbeat: bool = False,
        autopilot: bool = False,
        position: tuple[float, float, float, float, float, float, float, float] | None = None,
        boot_ms: int | None = None,
    ) -> Verdict:
        """One message of claimant ``key`` for ``v``; a position report comes as ``position`` = (lat, lon deg,
        alt m AMSL, vn, ve, vd m/s, x_m, y_m in the service frame) with its ``boot_ms``."""
        report = self._first_report(key)
        if self.pinned:
            return Verdict(report)
        if signed:
            self.forget(key)
            return Verdict(report, "signed")
        if autopilot and heartbeat:
            self.forget(key)
            return Verdict(report, "autopilot")
        c = self._claim(key)
        c.heartbeat = c.heartbeat or heartbeat
        if boot_ms is None or position is None:
            return Verdict(report)
        boot_s = boot_ms / 1000.0
        lim = limits_for(v.vehicle_class)
        lat, lon, alt, vn, ve, vd, x_m, y_m = position
        if check_report(lat, lon, alt, vn, ve, vd, 65535, lim) is not None:
            c.track.clear()
            c.boot_s.clear()
            return Verdict(report)
        t_s = boot_s  # the claimant's own clock: continuity between its reports
        if c.track and (
            boot_s <= c.boot_s[-1]
            or math.hypot(x_m - c.track[-1][1], y_m - c.track[-1][2]) > reachable_m(lim, t_s - c.track[-1][0])
        ):
            c.track.clear()
            c.boot_s.clear()
        c.track.append((t_s, x_m, y_m))
        c.boot_s.append(boot_s)
        del c.track[: -self.min_positions], c.boot_s[: -self.min_positions]
        why = self._evidence(v, c, now_s, lim, x_m, y_m)
        if why is not None:
            self.forget(key)
        return Verdict(report, why)

    def _evidence(
        self, v: FleetVehicle, c: _Claim, now_s: float, lim: ClassLimits, x_m: float, y_m: float
    ) -> str | None:
        if not c.heartbeat or len(c.track) < self.min_positions:
            return None
        silent = not (now_s - v.last_msg_s <= self.silent_s)  # NaN (never heard) counts as silent
        if v.counts["positions"] == 0:
            discovered_ago = now_s - v.discovered_s
            return "unconfirmed" if not discovered_ago < self.silent_s else None
        if not silent or v.fix is None:
            return None
        gap_s = now_s - v.fix.t_s
        if math.hypot(x_m - v.fix.x_m, y_m - v.fix.y_m) > reachable_m(lim, gap_s):
            return None  # not where the vehicle can be: not the same vehicle
        last_boot = v.timebase.last_boot_s
        if last_boot is not None and c.boot_s[0] < last_boot - 1.0:
            return "reboot"
        return "link"
