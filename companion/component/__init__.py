"""The companion as a MAVLink component (I/O-free): PING, TIMESYNC, commands and their ACKs, parameters.

:mod:`.handler` answers requests, :mod:`.params` holds the parameter table, :mod:`.catalog` says which
parameters the companion has (from a profile), :mod:`.protocol_version` packs PROTOCOL_VERSION.
"""
