# Sim-vehicle test fleet: an ArduPlane relay, two Chapter 5 trackers (scripted, AUTO), one guided PX4
# multicopter tracker and one guided ArduPlane tracker. Local ENU metres about the origin.
name: sim_small
description: small mixed fleet for the sim_vehicles tests
seed: 3
origin: {lat_deg: 39.9, lon_deg: 32.8, alt_m: 900.0}
vehicles:
  - {sysid: 1, role: relay, kind: fixed_wing, autopilot: ardupilot, start: {x_m: 0, y_m: 0, alt_m: 1000, heading_deg: 90}}
  - {sysid: 2, role: tracker, motion: {kind: chapter5, scenario: 3, index: 0}, start: {alt_m: 800}}
  - {sysid: 3, role: tracker, motion: {kind: chapter5, scenario: 3, index: 1}, start: {alt_m: 800}}
  - sysid: 4
    role: tracker
    kind: multirotor
    autopilot: px4
    start: {x_m: 2000, y_m: -1000, alt_m: 120}
    min_speed_mps: 0
    cruise_speed_mps: 10
    max_speed_mps: 15
  - {sysid: 5, role: tracker, kind: fixed_wing, autopilot: ardupilot, start: {x_m: -3000, y_m: 2000, alt_m: 900}}
sim:
  speedup: 20
  stream_hz: 5
  truth_period_s: 2.0
