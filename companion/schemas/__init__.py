"""JSON Schemas (draft 2020-12) of every MQTT topic the service publishes, shipped with the package.

``schema_for("vehicle/3/state")`` -> the schema of that Bus topic (the MQTT topic without its prefix);
:data:`TOPIC_SCHEMAS` maps each Bus topic pattern to its file. The tests validate real payloads, received
from a real mosquitto during a live run, against them.
"""

from __future__ import annotations

import json
from functools import cache
from importlib import resources
from typing import Any

from companion.service.bus import topic_matches

TOPIC_SCHEMAS: dict[str, str] = {
    "service/status": "service_status.json",
    "service/event": "service_event.json",
    "vehicle/+/estimate": "vehicle_estimate.json",
    "vehicle/+/state": "vehicle_state.json",
    "network": "network.json",
    "relay/plan": "relay_plan.json",
    "relay/+/plan": "relay_sysid_plan.json",  # several relays: each relay's plan, engagement, guidance
    "ilp/assignment": "ilp_assignment.json",
}


@cache
def load_schema(filename: str) -> dict[str, Any]:
    text = resources.files(__package__).joinpath(filename).read_text(encoding="utf-8")
    data: dict[str, Any] = json.loads(text)
    return data


def schema_for(bus_topic: str) -> dict[str, Any] | None:
    """The schema of ``bus_topic`` (e.g. ``vehicle/3/state``), None for a topic without one."""
    for pattern, filename in TOPIC_SCHEMAS.items():
        if topic_matches(pattern, bus_topic):
            return load_schema(filename)
    return None
