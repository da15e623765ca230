"""Plausibility gates (companion.core.plausibility): each gate rejects what it names and nothing sane."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.core.plausibility import JumpGate, check_report, heading_rad, limits_for, reachable_m

FW = limits_for("fixed_wing")
COPTER = limits_for("multirotor")
ZURICH = (47.397742, 8.545594)


def _check(**kw: float) -> str | None:
    args = {
        "lat": ZURICH[0],
        "lon": ZURICH[1],
        "alt": 1488.0,
        "vn": 10.0,
        "ve": 20.0,
        "vd": -1.0,
        "hdg": 9000,
    }
    args.update(kw)
    return check_report(
        args["lat"], args["lon"], args["alt"], args["vn"], args["ve"], args["vd"], int(args["hdg"]), FW
    )


def test_a_sane_report_passes_and_each_gate_names_its_reason() -> None:
    assert _check() is None
    assert _check(lat=0.0, lon=0.0) == "null_island"
    assert _check(lat=0.0) is None  # on the equator is fine
    assert _check(alt=2**31 / 1000.0) == "altitude"  # INT32_MAX mm
    assert _check(alt=math.nan) == "altitude"
    assert _check(alt=-1000.0) == "altitude"
    assert _check(vn=327.67) == "velocity"
    assert _check(ve=-327.68) == "velocity"
    assert _check(vd=100.0) == "velocity"
    assert _check(hdg=36001) == "heading"
    assert _check(hdg=65535) is None  # MAVLink's "unknown"
    assert _check(hdg=35999) is None


def test_limits_depend_on_the_vehicle_class() -> None:
    assert check_report(*ZURICH, 500.0, 0.0, 90.0, 0.0, 0, FW) is None
    assert check_report(*ZURICH, 500.0, 0.0, 90.0, 0.0, 0, COPTER) == "velocity"
    assert limits_for("no such class") == limits_for("other")


def test_heading_unknown_is_nan() -> None:
    assert math.isnan(heading_rad(65535))
    assert heading_rad(9000) == pytest.approx(math.pi / 2)


def test_jump_gate_rejects_a_teleport_and_keeps_its_reference() -> None:
    g = JumpGate(reanchor_after=5)
    assert g.check(0.0, 0.0, 0.0, FW)
    assert g.check(1.0, 50.0, 0.0, FW)
    assert not g.check(2.0, 60_000.0, 0.0, FW)  # 60 km in a second
    assert g.last == (1.0, 50.0, 0.0)
    assert g.check(3.0, 150.0, 0.0, FW)  # the real track goes on
    # a long silence allows a proportionally longer way
    assert g.check(103.0, 150.0 + reachable_m(FW, 100.0) - 1.0, 0.0, FW)


def test_jump_gate_reanchors_after_consistent_rejections_only() -> None:
    g = JumpGate(reanchor_after=3)
    assert g.check(0.0, 0.0, 0.0, FW)
    far = 100_000.0
    # inconsistent wild reports (each far from the previous one): never re-anchor
    for k in range(10):
        assert not g.check(1.0 + k, far * (1 + k % 2) * (-1) ** k, 0.0, FW)
    assert g.last == (0.0, 0.0, 0.0)
    # three reports that agree with each other: the reference was wrong, it moves
    for k in range(3):
        assert not g.check(20.0 + k, far + 10.0 * k, 0.0, FW)
    assert g.check(23.0, far + 40.0, 0.0, FW)


@given(
    st.floats(-89.0, 89.0),
    st.floats(-179.0, 179.0).filter(lambda x: abs(x) > 1e-6),
    st.floats(-400.0, 14_000.0),
    st.floats(-80.0, 80.0),
    st.floats(-80.0, 80.0),
    st.floats(-30.0, 30.0),
    st.integers(0, 35999),
)
def test_every_report_a_fixed_wing_can_make_passes(
    lat: float, lon: float, alt: float, vn: float, ve: float, vd: float, hdg: int
) -> None:
    assert check_report(lat, lon, alt, vn, ve, vd, hdg, FW) is None
