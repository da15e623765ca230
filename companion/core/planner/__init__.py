"""Relay planners: the thesis's receding-horizon planners (4.28), its centre-of-mass baseline, and
``lookahead``, a two-level planner that looks minutes ahead.

``make_planner(name, config)`` builds one by name (:data:`PLANNERS`; profile validation takes its choices).
Every planner has ``plan(view: TrackerView, relay: RelayState) -> Decision``; the lookahead keeps state
between calls (its strategic value function), so use one planner object per relay and mission.
"""

from __future__ import annotations

from collections.abc import Callable

from companion.core.planner.base import (
    EPS_PER_M,
    MODES,
    Decision,
    LookaheadSettings,
    Mode,
    Planner,
    PlannerConfig,
    RelayState,
    TrackerView,
)
from companion.core.planner.lookahead import LookaheadPlanner
from companion.core.planner.thesis import (
    CenterOfMassPlanner,
    HybridPlanner,
    MidPointPlanner,
    NearestPointPlanner,
    SingleHopPlanner,
)
from companion.errors import ParameterError

PLANNERS: dict[str, Callable[[PlannerConfig], Planner]] = {
    "center_of_mass": CenterOfMassPlanner,
    "single_hop": SingleHopPlanner,
    "nearest_point": NearestPointPlanner,
    "mid_point": MidPointPlanner,
    "hybrid": HybridPlanner,
    "lookahead": LookaheadPlanner,
}

#: Algorithms that apply to each mode by default (the bench's default sets).
DEFAULT_ALGORITHMS: dict[str, tuple[str, ...]] = {
    "single": ("center_of_mass", "single_hop", "lookahead"),
    "multi": ("center_of_mass", "nearest_point", "mid_point", "hybrid", "lookahead"),
}

#: Planners whose result depends on the horizon F (the bench runs them at every requested F).
HORIZON_PLANNERS = ("single_hop", "nearest_point", "mid_point", "hybrid")


def make_planner(name: str, config: PlannerConfig) -> Planner:
    """The planner called ``name`` for ``config``; :class:`ParameterError` naming ``algorithm`` if unknown."""
    try:
        factory = PLANNERS[name]
    except KeyError:
        raise ParameterError(
            "algorithm", f"unknown algorithm {name!r}; expected one of {', '.join(PLANNERS)}"
        ) from None
    return factory(config)


__all__ = [
    "DEFAULT_ALGORITHMS",
    "EPS_PER_M",
    "HORIZON_PLANNERS",
    "MODES",
    "PLANNERS",
    "Decision",
    "LookaheadSettings",
    "Mode",
    "Planner",
    "PlannerConfig",
    "RelayState",
    "TrackerView",
    "make_planner",
]
