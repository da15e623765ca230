"""Several relays (k = 1..3) for fleets of up to 12 trackers: the k-relay network, its ideal bound, the
placement search and the joint planner (pure core, no I/O).

* :mod:`.network` - connectivity with k relays on a hard range and the range such a network needs;
* :mod:`.placement` - the best k-relay placement for one instant (a strong search, a certificate);
* :mod:`.ideal` - the ideal k-relay bound over time, exact for k = 1..3 (:mod:`.exact2`, :mod:`.exact3`,
  :mod:`.exact3m`, :mod:`.cover`);
* :mod:`.probability` - the connection probability of trackers + k relays under the link model;
* :mod:`.planner` - the joint planner and its baselines, ``plan(view, relays) -> k decisions``; its
  strategic levels :mod:`.strategic` (placements), :mod:`.programme` (each relay's own programme) and
  :mod:`.pairfar` (two relays planned together past the window).
"""

from __future__ import annotations

import math

from companion.errors import ParameterError

MAX_RELAYS = 3
#: The joint planner's target margin unless told otherwise (:class:`.planner.MultiPlannerConfig`).
TARGET_MARGIN = 0.25


def check_target_margin(value: float, name: str = "target_margin") -> float:
    """``value`` if it is a target margin (finite, in [0, 1)); else a ParameterError naming ``name``."""
    if not (math.isfinite(value) and 0.0 <= value < 1.0):
        raise ParameterError(name, f"must be in [0, 1), got {value!r}")
    return value
