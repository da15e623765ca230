# `companion demo`: three trackers fly Chapter 5 scenario 7 (they disperse over 90 minutes), a fixed-wing
# relay is steered by the service's lookahead planner to keep them in one multi-hop network at 75 km.
# The vehicles are the built-in sim (ArduPilot personality), over UDP on 127.0.0.1, at 90x: about a minute.
name: demo
description: Chapter 5 scenario 7, lookahead planner, 75 km multi-hop, 90 min of flight at 90x
seed: 7
origin: {lat_deg: 47.397742, lon_deg: 8.545594, alt_m: 488.0}
radio: {range_km: 75.0, mode: multi}
planner: {algorithm: lookahead, horizon_steps: 4, step_s: 2.0, altitude_m: 1000.0}
estimator: {update_period_s: 30.0, stale_after_s: 5.0}
vehicles:
  - {sysid: 1, role: relay, kind: fixed_wing, autopilot: ardupilot,
     start: {x_m: 500.0, y_m: 166.67, alt_m: 1000.0, heading_deg: 90.0}}
  - {sysid: 2, role: tracker, motion: {kind: chapter5, scenario: 7, index: 0}}
  - {sysid: 3, role: tracker, motion: {kind: chapter5, scenario: 7, index: 1}}
  - {sysid: 4, role: tracker, motion: {kind: chapter5, scenario: 7, index: 2}}
endpoints: {mavlink: ["udpin:127.0.0.1:0"]}
sim: {speedup: 90.0, duration_s: 5400.0, stream_hz: 5.0}
