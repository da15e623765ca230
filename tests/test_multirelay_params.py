"""k relays and the companion's parameters: RLY_ALGO names the k-relay planners too (a two_relays run
starts at all: its profile's ``joint`` is a value of the table), and a mission ignores - and counts - an
algorithm it cannot fly (a k-relay planner for one relay, a one-relay planner for k)."""

from __future__ import annotations

from companion.component.catalog import ALGORITHMS, companion_params
from companion.core.frames import FastLocalFrame, GeoPoint
from companion.core.planner import PLANNERS
from companion.offline.profile import make_mission
from companion.profiles import load_profile
from companion.service.fleet import Fleet


def _algo(name: str) -> tuple[float, float, float, tuple[str, ...]]:
    spec = next(s for s in companion_params(load_profile(name)) if s.name == "RLY_ALGO")
    return spec.low, spec.high, spec.default, spec.choices


def test_rly_algo_keeps_the_one_relay_indices_and_names_the_k_relay_planners() -> None:
    assert ALGORITHMS[: len(PLANNERS)] == tuple(PLANNERS)  # a saved parameter file keeps its meaning
    low, high, default, choices = _algo("two_relays")
    assert choices == ALGORITHMS and choices[int(default)] == "joint"
    assert low == 0 and high == len(choices) - 1
    _, _, default, choices = _algo("thesis_relay")
    assert choices[int(default)] == "hybrid"


def test_a_one_relay_mission_ignores_a_k_relay_planner() -> None:
    p = load_profile("thesis_relay")
    o = p.origin
    fleet = Fleet({v.sysid: v.role for v in p.vehicles}, stale_after_s=p.estimator.stale_after_s)
    m = make_mission(p, FastLocalFrame(GeoPoint(o.lat_deg, o.lon_deg, o.alt_m)), fleet)
    m.reconfigure(algorithm="joint", range_m=80e3)
    assert m.plan_if_due(0.0) is None  # applied at the slot (no relay fix yet: no plan)
    assert m.counts["reconfigure_algorithm_ignored"] == 1 and m.counts["reconfigured"] == 1
    assert m.engine.config.algorithm == "hybrid" and m.engine.config.planner.range_m == 80e3
    m.reconfigure(algorithm="lookahead")
    m.plan_if_due(2.0)
    assert m.engine.config.algorithm == "lookahead" and m.counts["reconfigure_algorithm_ignored"] == 1
