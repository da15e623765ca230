"""Software vehicles that speak MAVLink 2 like ArduPilot or PX4 autopilots (for demos and tests).

They reuse :mod:`companion.core` kinematics and geodesy; only the autopilot behaviour lives here.
"""
