# A short profile for CI: the Chapter 5 scenario 0 for 10 minutes of vehicle time at 50 km multi-hop.
name: ci
description: short closed loop for tests (10 min of scenario 0, 50 km multi-hop, hybrid F=4)
seed: 0
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
radio: {range_km: 50.0, mode: multi}
planner: {algorithm: hybrid, horizon_steps: 4, step_s: 2.0, altitude_m: 1000.0}
estimator: {update_period_s: 30.0, stale_after_s: 5.0}
vehicles:
  - {sysid: 1, role: relay, kind: fixed_wing, autopilot: ardupilot,
     start: {x_m: 500.0, y_m: 166.67, alt_m: 1000.0, heading_deg: 90.0}}
  - {sysid: 2, role: tracker, motion: {kind: chapter5, scenario: 0, index: 0}}
  - {sysid: 3, role: tracker, motion: {kind: chapter5, scenario: 0, index: 1}}
  - {sysid: 4, role: tracker, motion: {kind: chapter5, scenario: 0, index: 2}}
endpoints: {mavlink: ["udpin:127.0.0.1:0"]}
sim: {speedup: 50.0, duration_s: 600.0, stream_hz: 5.0}
