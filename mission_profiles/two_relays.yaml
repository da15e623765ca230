# Two relays for a fleet of six (issue 14): the bench's Chapter 5 generator for N = 6 trackers
# (Chapter5Config.for_trackers(6): the thesis's three of scenario 0, then three more on the same 500 m start
# circle at golden-angle bearings; 171 minutes), and two relays planned jointly (`joint`, F = 4): a
# fixed-wing with the ArduPilot personality (ArduPlane) and a PX4 multicopter. Both start at the trackers'
# centroid at the middle speed, relay 1 heading east and relay 2 west, as the k-relay bench starts its
# relays (yaw 2 pi r / k). The estimator refreshes every 30 s and the planner steps every 2 s, as the bench
# does, so
#   companion run two_relays --sim --report out/two_relays.json
# scores what `companion bench relay --relays 2 --trackers 6 --scenarios 0 --ranges 50 --mode multi
# --algorithm joint` scores (add the same `--duration S` to both for a shorter window).
name: two_relays
description: Chapter 5 scenario 0 with six trackers, two relays (ArduPlane + PX4 multicopter), joint F=4, 50 km multi-hop
seed: 0
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
radio: {range_km: 50.0, mode: multi}
planner:
  algorithm: joint
  relays: 2
  horizon_steps: 4
  step_s: 2.0
  speeds_mps: [20.0, 30.0, 40.0]
  heading_changes_deg: [-30.0, 0.0, 30.0]
  altitude_m: 1000.0
estimator: {update_period_s: 30.0, stale_after_s: 5.0}
vehicles:
  - {sysid: 1, role: relay, kind: fixed_wing, autopilot: ardupilot,
     start: {x_m: 461.04, y_m: 90.22, alt_m: 1000.0, heading_deg: 90.0},
     min_speed_mps: 20.0, cruise_speed_mps: 30.0, max_speed_mps: 40.0, max_turn_rate_dps: 15.0}
  - {sysid: 11, role: relay, kind: multirotor, autopilot: px4,
     start: {x_m: 461.04, y_m: 90.22, alt_m: 1000.0, heading_deg: 270.0},
     min_speed_mps: 0.0, cruise_speed_mps: 30.0, max_speed_mps: 40.0, max_turn_rate_dps: 15.0}
  - {sysid: 2, role: tracker, motion: {kind: chapter5, scenario: 0, index: 0, trackers: 6}}
  - {sysid: 3, role: tracker, motion: {kind: chapter5, scenario: 0, index: 1, trackers: 6}}
  - {sysid: 4, role: tracker, motion: {kind: chapter5, scenario: 0, index: 2, trackers: 6}}
  - {sysid: 5, role: tracker, motion: {kind: chapter5, scenario: 0, index: 3, trackers: 6}}
  - {sysid: 6, role: tracker, motion: {kind: chapter5, scenario: 0, index: 4, trackers: 6}}
  - {sysid: 7, role: tracker, motion: {kind: chapter5, scenario: 0, index: 5, trackers: 6}}
endpoints: {mavlink: ["udpin:127.0.0.1:14540"]}
sim: {speedup: 20.0, duration_s: 10260.0, stream_hz: 5.0}
