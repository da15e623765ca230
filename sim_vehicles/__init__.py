"""Software vehicles that speak MAVLink 2 like ArduPilot or PX4 autopilots (for demos and tests).

They reuse :mod:`companion.core` kinematics and geodesy; only the autopilot behaviour lives here.

Layers (all but the runner are pure: no I/O, no asyncio, deterministic from a seed):

* :mod:`sim_vehicles.models` - :class:`SimVehicle` physics: ``step(dt_s)``, ``advance_to(t_s)``,
  ``truth()``, ``measurement(rng)``, ``command_guided(...)`` / ``command_loiter`` / ``command_velocity``;
* :mod:`sim_vehicles.autopilot` - :class:`Autopilot`: one MAVLink system around a vehicle,
  ``handle(msg, t_s) -> [Out]``, ``poll(t_s)``, ``telemetry(msg_id, t_s)``; personalities in
  :mod:`sim_vehicles.personalities`, commands in :mod:`sim_vehicles.commands`, guidance in
  :mod:`sim_vehicles.guidance`, parameters in :mod:`sim_vehicles.params`, streams in
  :mod:`sim_vehicles.streams`;
* :mod:`sim_vehicles.fleet` - :func:`build_fleet`: a profile's vehicles (scripted tracks, seeds, boots);
* :mod:`sim_vehicles.runner` - :class:`SimRunner`: asyncio sockets and one scheduler for every vehicle;
* :mod:`sim_vehicles.truth` - :class:`TruthWriter`: true trajectories as CSV.
"""

from sim_vehicles.autopilot import Autopilot
from sim_vehicles.fleet import Fleet, build_fleet
from sim_vehicles.models import Measurement, SimVehicle, Truth, VehicleLimits, VehicleSpec
from sim_vehicles.personalities import ARDUPILOT, PX4, Personality, get_personality
from sim_vehicles.protocol import Out

__all__ = [
    "ARDUPILOT",
    "PX4",
    "Autopilot",
    "Fleet",
    "Measurement",
    "Out",
    "Personality",
    "SimVehicle",
    "Truth",
    "VehicleLimits",
    "VehicleSpec",
    "build_fleet",
    "get_personality",
]
