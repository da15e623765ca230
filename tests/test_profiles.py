"""Mission profiles: the shipped ones validate, errors name the file, the field and the expectation, and
overrides (dotted fields and the run flags) are validated like the file."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from companion.commands.options import add_profile_flags, add_run_flags, apply_flags
from companion.errors import ParameterError, ProfileError
from companion.profiles import apply_overrides, load_profile, parse_profile, profiles_dir

SHIPPED = sorted(p.stem for p in profiles_dir().glob("*.yaml"))
H = "name: x\norigin: {lat_deg: 45, lon_deg: 8}\n"
R = "vehicles: [{sysid: 1, role: relay}]"
MINIMAL = {
    "name": "m",
    "origin": {"lat_deg": 47.0, "lon_deg": 8.0},
    "vehicles": [{"sysid": 1, "role": "relay"}],
}


def test_the_required_profiles_are_shipped() -> None:
    assert {"thesis_relay", "target_tracking", "ci", "demo"} <= set(SHIPPED)


@pytest.mark.parametrize("name", SHIPPED)
def test_every_shipped_profile_validates(name: str) -> None:
    p = load_profile(name)
    assert p.name and p.vehicles
    assert p.relay is not None and p.by_role("tracker")


def test_the_section_332_fleet_has_four_ilp_tasked_trackers_and_ten_targets() -> None:
    p = load_profile("target_tracking")
    assert len(p.by_role("tracker")) == 4 and len(p.by_role("target")) == 10
    assert p.ilp.enabled and p.ilp.update_period_s == 600.0
    assert (p.ilp.r_cov_km, p.ilp.r_com_km, p.ilp.drone_grid_km, p.ilp.cover_grid_km) == (100, 150, 70, 10)
    assert all(v.motion.kind == "random_waypoint" for v in p.by_role("target"))


def test_the_thesis_profile_refreshes_estimates_and_plans_like_the_bench() -> None:
    p = load_profile("thesis_relay")
    assert p.estimator.update_period_s == 30.0 and p.planner.step_s == 2.0
    assert p.planner.speeds_mps == (20.0, 30.0, 40.0) and p.planner.heading_changes_deg == (-30.0, 0.0, 30.0)
    assert [v.motion.kind for v in p.by_role("tracker")] == ["chapter5"] * 3


def _write(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "bad.yaml"
    f.write_text(text, encoding="utf-8")
    return f


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "name: x\norigin: {lat_deg: 95, lon_deg: 8}\nvehicles: [{sysid: 1, role: relay}]",
            "origin.lat_deg: Input should be less than or equal to 90",
        ),
        (
            H + "radio: {range_km: -5}\n" + R,
            "radio.range_km: Input should be greater than 0 (got -5)",
        ),
        (
            "name: x\norigin: {lat_deg: 45, lon_deg: 8}\nvehicles: [{sysid: 1, role: pilot}]",
            "vehicles.0.role",
        ),
        (
            H + "vehicles: [{sysid: 1, role: relay}, {sysid: 1, role: tracker}]",
            "system ids must be unique",
        ),
        (
            "name: x\norigin: {lat_deg: 45, lon_deg: 8}\nvehicles: [{sysid: 1, role: relay}]\n"
            "relay_driver: {stream_hz: 1}",
            "relay_driver.stream_hz: Input should be greater than 2",
        ),
        (
            H + "vehicles: [{sysid: 1, role: relay, guidance: rockets}]",
            "vehicles.0.guidance",
        ),
        (
            H + R + "\nservice: {colour: red}",
            "service.colour: Extra inputs are not permitted",
        ),
        ("name: x\norigin: [oops", "not valid YAML"),
    ],
)
def test_profile_errors_name_the_file_and_the_field(tmp_path: Path, text: str, expected: str) -> None:
    f = _write(tmp_path, text)
    with pytest.raises(ProfileError) as exc:
        load_profile(f)
    assert str(f) in str(exc.value) and expected in str(exc.value), str(exc.value)


def test_a_missing_profile_is_a_profile_error() -> None:
    with pytest.raises(ProfileError, match="cannot read profile"):
        load_profile("no_such_profile_anywhere.yaml")


def test_dotted_overrides_are_validated_and_name_the_field() -> None:
    p = parse_profile(MINIMAL)
    q = apply_overrides(
        p, {"radio.range_km": 120, "vehicles.0.guidance": "mission_item", "service.system_id": 9}
    )
    assert (q.radio.range_km, q.vehicles[0].guidance, q.service.system_id) == (120.0, "mission_item", 9)
    assert p.radio.range_km == 50.0  # the original is untouched
    with pytest.raises(ProfileError, match=r"radio\.rang: no field 'rang'"):
        apply_overrides(p, {"radio.rang": 1})
    with pytest.raises(ProfileError, match=r"radio\.mode: Input should be 'single' or 'multi'"):
        apply_overrides(p, {"radio.mode": "triple"})
    with pytest.raises(ProfileError, match="'7' is not an index below 1"):
        apply_overrides(p, {"vehicles.7.role": "tracker"})


def _flags(*argv: str) -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    add_profile_flags(ap)
    add_run_flags(ap)
    return ap.parse_args(list(argv))


def test_run_flags_override_the_profile() -> None:
    p = load_profile("thesis_relay")
    q = apply_flags(
        p,
        _flags(
            "--range-km",
            "75",
            "--mode",
            "single",
            "--algorithm",
            "lookahead",
            "--origin",
            "39.9,32.8",
            "--mavlink",
            "udpin:0.0.0.0:14550",
            "--mavlink",
            "tcp:127.0.0.1:5760",
            "--set",
            "planner.horizon_steps=0",
            "--relay-driver",
            "mavsdk",
        ),
    )
    assert (q.radio.range_km, q.radio.mode, q.planner.algorithm, q.planner.horizon_steps) == (
        75,
        "single",
        "lookahead",
        0,
    )
    assert (q.origin.lat_deg, q.origin.lon_deg) == (39.9, 32.8)
    assert (
        q.endpoints.mavlink == ("udpin:0.0.0.0:14550", "tcp:127.0.0.1:5760")
        and q.relay_driver.kind == "mavsdk"
    )


def test_trackers_and_relay_flags_retag_vehicles_and_add_unknown_ids() -> None:
    p = load_profile("thesis_relay")  # relay 1, trackers 2, 3, 4
    q = apply_flags(p, _flags("--trackers", "3,4,9", "--relay", "2"))
    roles = {v.sysid: v.role for v in q.vehicles}
    assert roles == {1: "other", 2: "relay", 3: "tracker", 4: "tracker", 9: "tracker"}


@pytest.mark.parametrize(
    ("argv", "name"),
    [
        (("--origin", "north"), "--origin"),
        (("--trackers", "0,300"), "--trackers"),
        (("--set", "novalue"), "--set"),
        (("--algorithm", "teleport"), "flags"),
        (("--range-km", "-1"), "flags"),
    ],
)
def test_bad_flag_values_are_parameter_errors_naming_the_flag(argv: tuple[str, ...], name: str) -> None:
    with pytest.raises(ParameterError) as exc:
        apply_flags(load_profile("ci"), _flags(*argv))
    assert str(exc.value).startswith(name), str(exc.value)
