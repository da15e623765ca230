"""Bus payloads of the service's state (built only when someone subscribes; see :mod:`.bus` for topics)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.core.frames import LocalFrame
from companion.service.fleet import Fleet, FleetVehicle
from companion.service.mission import Mission, NetworkState


def vehicle_state_payload(v: FleetVehicle, *, service_online: bool = True) -> dict[str, Any]:
    """The retained ``vehicle/<sysid>/state`` payload. ``service_online`` False: the companion stopped,
    so nothing here is current any more (the last retained state says so, with ``stale`` true)."""
    return {
        "sysid": v.sysid,
        "role": v.role,
        "autopilot": v.family,
        "mav_type": v.vehicle_class,
        "mode": v.mode_name(),
        "armed": v.armed,
        "stale": v.stale or not service_online,
        "boots": v.boots,
        "service_online": service_online,
    }


class VehicleStates:
    """Keeps the retained ``vehicle/<sysid>/state`` true: :meth:`changed` gives the payloads that differ
    from the last published one (a mode, armed, stale or boot change; the status tick calls it), and
    :meth:`offline` the final ones when the service stops."""

    def __init__(self) -> None:
        self._last: dict[int, dict[str, Any]] = {}

    def note(self, payload: dict[str, Any]) -> None:
        """A state published elsewhere (a fleet event): not published again until it changes."""
        self._last[int(payload["sysid"])] = payload

    def changed(self, fleet: Fleet) -> list[tuple[str, dict[str, Any]]]:
        out = []
        for v in fleet:
            p = vehicle_state_payload(v)
            if self._last.get(v.sysid) != p:
                self._last[v.sysid] = p
                out.append((f"vehicle/{v.sysid}/state", p))
        return out

    def offline(self, fleet: Fleet) -> list[tuple[str, dict[str, Any]]]:
        return [(f"vehicle/{v.sysid}/state", vehicle_state_payload(v, service_online=False)) for v in fleet]


def network_payload(net: NetworkState, mission: Mission) -> dict[str, Any]:
    return {
        "t_s": net.t_s,
        "mode": mission.mode,
        "range_m": mission.range_m,
        "probability": None if math.isnan(net.probability) else net.probability,
        "connected": net.connected,
        "nodes": list(net.nodes),
        "edges": [list(e) for e in net.edges],
    }


def estimate_payloads(
    mission: Mission, fleet: Fleet, frame: LocalFrame, t_s: float
) -> list[tuple[str, dict[str, Any]]]:
    """``vehicle/<sysid>/estimate`` for every vehicle: the tracker estimate predicted to ``t_s``, or the
    vehicle's last fix (``estimated`` False). One vectorised geodetic conversion for all of them."""
    est = mission.estimates(t_s)
    rows: list[tuple[Any, tuple[float, float, float, float], bool]] = []
    for v in fleet:
        e = est.get(v.sysid)
        if e is not None:
            rows.append((v, e, True))
        elif v.fix is not None:
            f = v.fix
            rows.append((v, (f.x_m, f.y_m, f.vx_mps, f.vy_mps), False))
    if not rows:
        return []
    xs = np.array([r[1][0] for r in rows])
    ys = np.array([r[1][1] for r in rows])
    lat, lon, _ = frame.to_geodetic(xs, ys, np.zeros_like(xs))
    out = []
    for k, (v, (x, y, vx, vy), estimated) in enumerate(rows):
        out.append(
            (
                f"vehicle/{v.sysid}/estimate",
                {
                    "t_s": t_s,
                    "sysid": v.sysid,
                    "role": v.role,
                    "x_m": x,
                    "y_m": y,
                    "vx_mps": vx,
                    "vy_mps": vy,
                    "lat_deg": float(np.atleast_1d(lat)[k]),
                    "lon_deg": float(np.atleast_1d(lon)[k]),
                    "alt_m": v.fix.alt_m if v.fix is not None else None,
                    "stale": v.stale,
                    "estimated": estimated,
                },
            )
        )
    return out
