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

MAX_RELAYS = 3
