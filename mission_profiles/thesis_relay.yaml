# The thesis's relay experiment (Chapter 5): three scripted trackers from the Chapter 5 scenario generator
# (scenario 0: start at (0,0), (500,500), (1000,0) m; 25/30/35 m/s; bounded turns about every 5 min;
# 171 minutes), one fixed-wing relay starting at their centroid, heading east, commanded by the service.
# The estimator refreshes every 30 s and the planner steps every 2 s, as `companion bench relay` does, so
#   companion run thesis_relay --sim --speedup 100 --report out/thesis.json
# scores what `companion bench relay --scenarios 0 --ranges 100 --mode multi --algorithm hybrid` scores.
name: thesis_relay
description: Chapter 5 relay experiment, scenario 0, hybrid planner F=4, 100 km multi-hop
seed: 0
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
radio: {range_km: 100.0, mode: multi}
planner:
  algorithm: hybrid
  horizon_steps: 4
  step_s: 2.0
  speeds_mps: [20.0, 30.0, 40.0]
  heading_changes_deg: [-30.0, 0.0, 30.0]
  altitude_m: 1000.0
estimator: {update_period_s: 30.0, stale_after_s: 5.0}
vehicles:
  - {sysid: 1, role: relay, kind: fixed_wing, autopilot: ardupilot,
     start: {x_m: 500.0, y_m: 166.67, alt_m: 1000.0, heading_deg: 90.0},
     min_speed_mps: 20.0, cruise_speed_mps: 30.0, max_speed_mps: 40.0, max_turn_rate_dps: 15.0}
  - {sysid: 2, role: tracker, motion: {kind: chapter5, scenario: 0, index: 0}}
  - {sysid: 3, role: tracker, motion: {kind: chapter5, scenario: 0, index: 1}}
  - {sysid: 4, role: tracker, motion: {kind: chapter5, scenario: 0, index: 2}}
endpoints: {mavlink: ["udpin:127.0.0.1:14540"]}
sim: {speedup: 100.0, duration_s: 10260.0, stream_hz: 5.0}
