"""Pure models with no I/O. Units are SI in every name or docstring: metres, seconds, radians.

Local frame is ENU (x east, y north, metres) about the profile's geodetic origin. degE7 and cm/s appear
only at the MAVLink edge (:mod:`companion.mavlink.units`).
"""
