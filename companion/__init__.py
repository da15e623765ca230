"""Relay companion: keeps a tracker UAV fleet connected through a relay drone.

Layout (see README.md):

- ``companion.core``     pure models, no I/O: frames, estimator, links, connectivity, planner, ideal bound.
- ``companion.ilp``      coverage / target-tracking integer programmes (PuLP).
- ``companion.mavlink``  MAVLink adapter: pymavlink as codec only, asyncio-owned sockets, tlog.
- ``companion.service``  the live asyncio service that wires the core to MAVLink, MQTT and a GCS.
- ``companion.bench``    offline benchmarks (``companion bench ...``).
"""

__version__ = "0.1.0"
