"""Several relays: one driver per relay behind the one driver interface the service knows.

Each relay has its own driver, so its own :class:`~companion.core.engagement.EngagementMachine` (the
machine is pure; one instance per relay), its own guidance stream and its own tasks: an operator who takes
relay A (a mode change, a command to A) pauses A's machine only, and relay B stays guided. The flight
host feeds each driver its own relay's fixes and path (:class:`~companion.service.host.FlightHost`
``drivers``); :class:`MultiRelayDriver` fans out what concerns them all:

* ``start`` / ``stop`` - every driver (all on the service's one context; each knows its relay's sysid);
* ``operator_command(msg)`` - to the relay the message targets (``target_system``), every relay for 0;
* ``operator_request(action, source)`` - an explicit pause / resume of the companion: every relay;
* ``identity_changed_of(sysid)`` - one relay's route moved;
* ``stats()`` - the sums (setpoints, engagements, ...) and, in ``relays``, each relay's own
  (:class:`MultiDriverStats`; ``as_dict()["relays"]`` is keyed by sysid).

:func:`relay_engagement` is one relay's engagement as ``relay/<sysid>/plan`` (MQTT) and the page show it.
"""

from __future__ import annotations

from collections import Counter, deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from companion.mavlink.dialect import MAVLinkMessage
from companion.service.drivers.base import DriverContext, DriverStats, RelayDriver
from companion.service.drivers.guidance import PlannedPath

#: the engagement fields of ``relay/<sysid>/plan`` and the page (and the report's ``per_relay``)
ENGAGEMENT_FIELDS = ("state", "guidance", "mode", "setpoints_sent", "engagements", "pauses", "resumes",
                     "mode_lost")  # fmt: skip
_SUMMED = ("setpoints_sent", "mode_requests", "mode_failures", "engagements", "mode_lost", "pauses",
           "resumes", "speed_commands")  # fmt: skip


@dataclass
class MultiDriverStats(DriverStats):
    """The relays' statistics summed (``state``: the common state, else each relay's joined by ``/``),
    and each relay's own in ``relays``."""

    relays: dict[int, DriverStats] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        out = super().as_dict()
        out["relays"] = {str(sid): st.as_dict() for sid, st in self.relays.items()}
        return out


def _joined(values: list[str]) -> str:
    return values[0] if len(set(values)) == 1 else "/".join(values)


class MultiRelayDriver:
    """k relay drivers as one (module docstring); ``drivers`` in the planner's relay order."""

    def __init__(self, drivers: Mapping[int, RelayDriver]) -> None:
        if not drivers:
            raise ValueError("MultiRelayDriver needs at least one relay driver")
        self.drivers: dict[int, RelayDriver] = dict(drivers)
        self.name = next(iter(self.drivers.values())).name

    def for_relay(self, sysid: int) -> RelayDriver:
        return self.drivers[sysid]

    @property
    def first(self) -> RelayDriver:
        return next(iter(self.drivers.values()))

    @property
    def last_target(self) -> Any:
        """The first relay's last commanded target (what a one-relay page shows)."""
        return getattr(self.first, "last_target", None)

    async def start(self, ctx: DriverContext) -> None:
        for d in self.drivers.values():
            await d.start(ctx)

    def update_plan(self, path: PlannedPath, t_s: float) -> None:
        self.first.update_plan(path, t_s)  # the host gives each relay its own path; this is the first's

    def on_relay_fix(self, t_s: float, t_in_perf: float | None = None) -> None:
        self.first.on_relay_fix(t_s, t_in_perf)

    def operator_command(self, msg: MAVLinkMessage) -> None:
        target = int(getattr(msg, "target_system", 0) or 0)
        if target == 0:
            for d in self.drivers.values():
                d.operator_command(msg)
        elif target in self.drivers:
            self.drivers[target].operator_command(msg)

    def operator_request(self, action: str, source: str) -> tuple[bool, str]:
        answers = [d.operator_request(action, source) for d in self.drivers.values()]
        return any(ok for ok, _ in answers), "; ".join(text for _, text in answers if text)

    def identity_changed(self) -> None:
        """The first relay's route moved (the one-relay hook); see :meth:`identity_changed_of`."""
        self.first.identity_changed()

    def identity_changed_of(self, sysid: int) -> None:
        if sysid in self.drivers:
            self.drivers[sysid].identity_changed()

    async def stop(self) -> None:
        for d in self.drivers.values():
            await d.stop()

    def stats(self) -> MultiDriverStats:
        return combined_stats({sid: d.stats() for sid, d in self.drivers.items()})


def combined_stats(per: Mapping[int, DriverStats]) -> MultiDriverStats:
    """Several relays' statistics as one (:class:`MultiDriverStats`), each relay's kept in ``relays``."""
    rows = list(per.values())
    out = MultiDriverStats(relays=dict(per))
    out.state = _joined([st.state for st in rows])
    out.guidance = _joined([st.guidance for st in rows])
    out.mode = _joined([st.mode for st in rows])
    for name in _SUMMED:
        setattr(out, name, sum(getattr(st, name) for st in rows))
    out.acks = sum((st.acks for st in rows), Counter())
    lat: deque[float] = deque(maxlen=20_000)
    for st in rows:
        lat.extend(st.latencies_s)
    out.latencies_s = lat
    return out


def relay_engagement(driver: Any, sysid: int) -> dict[str, Any] | None:
    """Relay ``sysid``'s engagement (:data:`ENGAGEMENT_FIELDS`) and ``target_m`` [x, y] (ENU m): the
    target its driver last commanded while it streams guidance, None while it sends nothing (paused,
    waiting, stopped). None when ``driver`` (one relay's, or a :class:`MultiRelayDriver`) has no such
    relay."""
    d = driver.drivers.get(sysid) if isinstance(driver, MultiRelayDriver) else driver
    if d is None:
        return None
    st = d.stats()
    out: dict[str, Any] = {k: getattr(st, k) for k in ENGAGEMENT_FIELDS}
    machine = getattr(d, "machine", None)
    streaming = bool(machine.streaming) if machine is not None else st.state == "engaged"
    target = getattr(d, "last_target", None)
    out["target_m"] = None
    if streaming and target is not None and hasattr(target, "x_m"):
        out["target_m"] = [round(float(target.x_m), 1), round(float(target.y_m), 1)]
    return out
