# Thesis section 3.3.2: N = 4 trackers keep 10 Random Waypoint targets (5-60 km/h) covered over a
# 500 km x 500 km map, re-tasked by the target-coverage ILP (3.12) every 10 minutes (70 km placement grid,
# 10 km coverage grid, coverage range 100 km, communication range 150 km, at most 3 hops); the relay
# planner keeps the trackers connected meanwhile. Trackers fly 50-70 km/h. Eight hours at 50x: ~10 min
# (each solve is capped at 10 s of wall time so it fits the 12 s between updates).
name: target_tracking
description: section 3.3.2 fleet - 4 ILP-tasked trackers, 10 targets, 500 km square, 8 h
seed: 3
origin: {lat_deg: 47.0, lon_deg: 8.0, alt_m: 400.0}
radio: {range_km: 150.0, mode: multi}
planner: {algorithm: lookahead, horizon_steps: 4, step_s: 2.0, altitude_m: 1200.0}
estimator: {update_period_s: 30.0, stale_after_s: 10.0}
ilp:
  enabled: true
  update_period_s: 600.0
  width_km: 500.0
  length_km: 500.0
  drone_grid_km: 70.0
  cover_grid_km: 10.0
  r_cov_km: 100.0
  r_com_km: 150.0
  hops: 3
  formulation: compact
  solver: cbc
  time_limit_s: 10.0
vehicles:
  - {sysid: 1, role: relay, kind: fixed_wing, start: {x_m: 150000.0, y_m: 250000.0, alt_m: 1200.0, heading_deg: 90.0}}
  - {sysid: 2, role: tracker, kind: fixed_wing, min_speed_mps: 13.9, cruise_speed_mps: 16.7, max_speed_mps: 19.4,
     max_turn_rate_dps: 10.0, start: {x_m: 100000.0, y_m: 100000.0, alt_m: 1000.0}}
  - {sysid: 3, role: tracker, kind: fixed_wing, min_speed_mps: 13.9, cruise_speed_mps: 16.7, max_speed_mps: 19.4,
     max_turn_rate_dps: 10.0, start: {x_m: 100000.0, y_m: 250000.0, alt_m: 1000.0}}
  - {sysid: 4, role: tracker, kind: fixed_wing, min_speed_mps: 13.9, cruise_speed_mps: 16.7, max_speed_mps: 19.4,
     max_turn_rate_dps: 10.0, start: {x_m: 100000.0, y_m: 400000.0, alt_m: 1000.0}}
  - {sysid: 5, role: tracker, kind: fixed_wing, min_speed_mps: 13.9, cruise_speed_mps: 16.7, max_speed_mps: 19.4,
     max_turn_rate_dps: 10.0, start: {x_m: 220000.0, y_m: 250000.0, alt_m: 1000.0}}
  - {sysid: 11, role: target, kind: ground, start: {x_m: 60000.0, y_m: 80000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 12, role: target, kind: ground, start: {x_m: 90000.0, y_m: 420000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 13, role: target, kind: ground, start: {x_m: 140000.0, y_m: 300000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 14, role: target, kind: ground, start: {x_m: 40000.0, y_m: 250000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 15, role: target, kind: ground, start: {x_m: 200000.0, y_m: 150000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 16, role: target, kind: ground, start: {x_m: 180000.0, y_m: 460000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 17, role: target, kind: ground, start: {x_m: 120000.0, y_m: 180000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 18, role: target, kind: ground, start: {x_m: 30000.0, y_m: 360000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 19, role: target, kind: ground, start: {x_m: 230000.0, y_m: 330000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
  - {sysid: 20, role: target, kind: ground, start: {x_m: 430000.0, y_m: 250000.0, alt_m: 0.0}, motion: {kind: random_waypoint, speed_kmh: [5.0, 60.0]}}
endpoints: {mavlink: ["udpin:127.0.0.1:0"]}
sim: {speedup: 50.0, duration_s: 28800.0, stream_hz: 2.0}
