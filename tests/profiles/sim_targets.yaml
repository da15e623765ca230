# Ground targets on Random Waypoint (thesis 3.2) in a 20 km x 20 km map, with a guided ArduPlane tracker.
name: sim_targets
seed: 5
origin: {lat_deg: 39.9, lon_deg: 32.8, alt_m: 900.0}
ilp: {width_km: 20.0, length_km: 20.0}
vehicles:
  - {sysid: 2, role: tracker, start: {x_m: 10000, y_m: 10000, alt_m: 1000}}
  - {sysid: 11, role: target, kind: ground, motion: {kind: random_waypoint, speed_kmh: [5, 60]}, start: {x_m: 1000, y_m: 1000}}
  - {sysid: 12, role: target, kind: ground, motion: {kind: random_waypoint, speed_kmh: [5, 60], pause_s: [0, 120]}, start: {x_m: 15000, y_m: 5000}}
  - {sysid: 13, role: target, kind: ground, autopilot: px4, motion: {kind: random_waypoint, speed_kmh: [20, 30]}, start: {x_m: 5000, y_m: 18000}}
