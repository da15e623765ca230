"""Which parameters the companion exposes, with their defaults from a mission profile (pure).

==================  ======  ============================================================================
name                type    meaning (unit, limits)
==================  ======  ============================================================================
``RLY_RANGE_M``     REAL32  radio range R of the link model and planner, metres (1 .. 1,000,000)
``RLY_MODE``        INT32   0 = single-hop (star through the relay), 1 = multi-hop
``RLY_ALGO``        INT32   planner: 0 center_of_mass, 1 single_hop, 2 nearest_point, 3 mid_point,
                            4 hybrid, 5 lookahead; k relays: 6 joint, 7 independent, 8 kmeans (a name
                            the mission cannot fly - one relay, k relays - is ignored and counted)
``RLY_HORIZON``     INT32   planning horizon F, steps of ``planner.step_s`` (0 .. 5; the profile's if more)
``RLY_GUIDE_EN``    INT32   1 = the companion guides the relay; 0 = paused (the operator hook)
``RLY_TASK_EN``     INT32   1 = the target-tasking ILP re-tasks the trackers (needs ``ilp.enabled``)
``RLY_SP_RATE_HZ``  REAL32  guidance stream rate, Hz of vehicle time (2.5 .. 50)
==================  ======  ============================================================================

Range, mode, algorithm and horizon take effect at the next plan; guidance and tasking at once; the stream
rate at the next setpoint.
"""

from __future__ import annotations

from companion.component.params import INT32, REAL32, ParamSpec
from companion.core.multirelay.planner import MULTI_PLANNERS
from companion.core.planner import PLANNERS
from companion.profiles import Profile

MODES = ("single", "multi")
ALGORITHMS = (*PLANNERS, *MULTI_PLANNERS)  # one-relay indices first, as before k relays
HORIZON_MAX = 5


def companion_params(profile: Profile) -> list[ParamSpec]:
    """The parameter list (in PARAM_VALUE index order) with ``profile``'s values as defaults."""
    p = profile.planner
    horizon_hi = max(HORIZON_MAX, p.horizon_steps)
    return [
        ParamSpec(
            "RLY_RANGE_M",
            REAL32,
            1.0,
            1e6,
            profile.radio.range_km * 1000.0,
            "m",
            "radio range of the link model",
        ),
        ParamSpec("RLY_MODE", INT32, 0, 1, MODES.index(profile.radio.mode), "", "network mode", MODES),
        ParamSpec(
            "RLY_ALGO",
            INT32,
            0,
            len(ALGORITHMS) - 1,
            ALGORITHMS.index(p.algorithm),
            "",
            "planner",
            ALGORITHMS,
        ),
        ParamSpec("RLY_HORIZON", INT32, 0, horizon_hi, p.horizon_steps, "steps", "planning horizon F"),
        ParamSpec("RLY_GUIDE_EN", INT32, 0, 1, 1, "", "guidance of the relay enabled", ("off", "on")),
        ParamSpec("RLY_TASK_EN", INT32, 0, 1, int(profile.ilp.enabled), "", "tracker tasking", ("off", "on")),
        ParamSpec(
            "RLY_SP_RATE_HZ",
            REAL32,
            min(2.5, profile.relay_driver.stream_hz),
            50.0,
            profile.relay_driver.stream_hz,
            "Hz",
            "guidance stream rate",
        ),
    ]
