"""The one place that imports pymavlink's generated dialect (MAVLink 2, ardupilotmega superset).

Importing ``pymavlink.dialects.v20`` directly gives MAVLink 2 without the MAVLINK20 environment variable
that ``mavutil`` relies on. Everything else imports ``mavlink`` from here.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

MAVLinkMessage = mavlink.MAVLink_message

__all__ = ["MAVLinkMessage", "mavlink"]
