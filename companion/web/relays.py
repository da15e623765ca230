"""Several relays on the page: each relay's position, plan, next guidance point and engagement, for the
``relays`` field of ``network/links`` (:mod:`companion.web.extras`; one relay keeps the one-relay fields).

``relays`` [{``sysid``, ``relay_m`` [x, y] | None, ``plan_m`` [[x, y]] | None (its planned path, ENU m),
``guidance_m`` [x, y] | None (the next guidance point: what its driver last commanded while it streams,
None while it sends nothing; without a driver, the planned point now), ``state``, ``mode``, ``guidance``,
``setpoints_sent`` (its engagement, None without a driver)}], in the planner's relay order.

The sources are duck-typed like the extras' (a live service has ``relay_drivers``, a profile or tlog
replay ``drivers``: sysid -> that relay's driver)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from companion.service.drivers.multi import relay_engagement

Payload = dict[str, Any]


def drivers_of(src: Any) -> dict[int, Any]:
    """sysid -> the relay driver of each relay of ``src`` (empty without any)."""
    for name in ("relay_drivers", "drivers"):
        found = getattr(src, name, None)
        if isinstance(found, Mapping) and found:
            return {int(k): v for k, v in found.items()}
    driver, sysid = getattr(src, "driver", None), getattr(src.mission, "relay_sysid", None)
    return {int(sysid): driver} if driver is not None and sysid is not None else {}


def relays_payload(mission: Any, t_s: float, drivers: Mapping[int, Any]) -> list[Payload]:
    """The ``relays`` rows (module docstring) of ``mission`` at service time ``t_s``."""
    rows: list[Payload] = []
    for sid in mission.relay_sysids:
        state = mission.relay_state(t_s, sid)
        path = mission.paths.get(sid)
        drv = drivers.get(sid)
        eng = relay_engagement(drv, sid) if drv is not None else None
        guide: list[float] | None = None
        if eng is not None:
            guide = eng.get("target_m")
        elif path is not None:
            x, y, _, _ = path.at(t_s)
            guide = [round(float(x), 1), round(float(y), 1)]
        rows.append({
            "sysid": int(sid),
            "relay_m": None if state is None else [round(state.x_m, 1), round(state.y_m, 1)],
            "plan_m": None if path is None else np.asarray(path.points_m, dtype=float).round(1).tolist(),
            "guidance_m": guide,
            **{k: None if eng is None else eng[k] for k in ("state", "mode", "guidance", "setpoints_sent")},
        })  # fmt: skip
    return rows
