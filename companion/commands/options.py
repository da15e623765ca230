"""Run options: the command line's flags applied over a profile (flags win), shared by run / demo.

Profile overrides (names are stable; any other field with ``--set path.to.field=VALUE``, YAML-typed):

=====================  =======================================================================
``--trackers 2,3,4``   these system ids are the trackers (listed vehicles get role ``tracker``,
                       unlisted ids are added as guided trackers, other trackers lose the role)
``--relay 1``          this system id is the relay (likewise; ``--relay 1,5``: two relays)
``--relays K``         ``planner.relays``: K relays flown together (must match the relay vehicles)
``--range-km R``       ``radio.range_km``
``--mode single|multi`` ``radio.mode``
``--algorithm NAME``   ``planner.algorithm``
``--origin LAT,LON``   ``origin.lat_deg``, ``origin.lon_deg``
``--mavlink URL``      ``endpoints.mavlink`` (repeatable; replaces the profile's list)
``--gcs URL``          ``endpoints.gcs`` (repeatable)
``--mqtt URL``         ``endpoints.mqtt``;  ``--tlog FILE``: ``endpoints.tlog``
``--relay-driver K``   ``relay_driver.kind``
``--signing-key-file`` ``service.signing_key_file``; ``--gcs-sysid 255``: ``service.gcs_sysids``
``--seed N``           ``seed``
=====================  =======================================================================
"""

from __future__ import annotations

import argparse
import math
from dataclasses import dataclass, field
from typing import Any

import yaml

from companion.errors import ParameterError, ProfileError
from companion.mavlink.base import Endpoint
from companion.profiles import Profile, apply_overrides, load_profile, planner_algorithms
from companion.service.drivers import driver_names


@dataclass
class RunOptions:
    """Everything :class:`~companion.service.service.Service` needs (flags already merged)."""

    profile: Profile
    profile_path: str | None = None
    mavlink: list[str] = field(default_factory=list)
    endpoints: list[Endpoint] = field(default_factory=list)  # ready-made fleet endpoints (tests, replay)
    gcs: list[str] = field(default_factory=list)
    mqtt: str | None = None
    tlog: str | None = None
    speedup: float = 1.0
    duration_s: float | None = None
    sim: bool = False
    relay_driver: str | None = None
    report: str | None = None
    plots: bool = True
    console: bool = False
    truth: str | None = None
    sim_boot_spread_s: float = 30.0
    banner: bool = False  # print the start-up line on stderr (the CLI does)
    web: str | None = None  # --web HOST:PORT: the operator's page (companion.web)
    web_fallback: bool = False  # the default address of the demo: any free port when its port is taken
    pin_routes: bool = False  # no route ever moves to another address (fixed topologies)
    force: bool = False  # overwrite an existing --tlog
    signing_key_file: str | None = None  # MAVLink 2 signing on every link (companion.mavlink.signing)
    gcs_sysids: tuple[int, ...] = ()  # system ids accepted from --gcs links (empty: any)


def add_profile_flags(p: argparse.ArgumentParser) -> None:
    """The profile-override flags shared by ``run`` and ``demo``."""
    p.add_argument("--trackers", metavar="SYSIDS", help="system ids of the trackers, e.g. 2,3,4")
    p.add_argument("--relay", metavar="SYSIDS", help="system id(s) of the relay(s), e.g. 1 or 1,5")
    p.add_argument("--relays", metavar="K", type=int,
                   help="relays the planner flies together (default: every relay vehicle)")
    p.add_argument("--range-km", metavar="R", type=float, help="radio range (km)")
    p.add_argument("--mode", choices=("single", "multi"), help="single- or multi-hop network")
    p.add_argument("--algorithm", metavar="NAME", help=f"planner: {', '.join(planner_algorithms())}")
    p.add_argument("--origin", metavar="LAT,LON", help="geodetic origin of the local frame (degrees)")
    p.add_argument("--seed", type=int, help="seed of the sim vehicles' noise and motion")
    p.add_argument(
        "--set",
        metavar="FIELD=VALUE",
        action="append",
        default=[],
        help="override any profile field, e.g. --set planner.horizon_steps=0 (repeatable)",
    )


def add_run_flags(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--mavlink",
        metavar="URL",
        action="append",
        default=[],
        help="fleet endpoint (repeatable): udpin:HOST:PORT, udpout:, tcp:, tcpin:, serial:DEV:BAUD",
    )
    p.add_argument(
        "--gcs",
        metavar="URL",
        action="append",
        default=[],
        help="ground station link, e.g. udpout:127.0.0.1:14550 (repeatable)",
    )
    p.add_argument("--mqtt", metavar="URL", help="MQTT broker, e.g. mqtt://127.0.0.1:1883")
    p.add_argument("--web", metavar="HOST:PORT", help="serve the operator's live page, e.g. 127.0.0.1:8765")
    p.add_argument("--tlog", metavar="FILE", help="write every MAVLink message in and out to FILE.tlog")
    p.add_argument("--relay-driver", choices=driver_names(), help="how the relay is commanded")
    p.add_argument("--speedup", metavar="K", type=float, help="vehicle time runs K times the wall clock")
    p.add_argument("--duration", metavar="S", type=float, help="stop after S seconds of vehicle time")
    p.add_argument("--sim", action="store_true", help="also fly the profile's sim vehicles (same process)")
    p.add_argument("--report", metavar="OUT.json", help="write the end report (JSON) and plots beside it")
    p.add_argument("--truth", metavar="FILE.csv", help="score against this truth CSV (from `companion sim`)")
    p.add_argument("--no-console", action="store_true", help="no live view (summary lines instead)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --tlog file")
    p.add_argument(
        "--signing-key-file",
        metavar="PATH",
        help="MAVLink 2 signing: a file with a passphrase (SHA-256 = key) or 64 hex characters",
    )
    p.add_argument(
        "--gcs-sysid", metavar="SYSIDS", help="accept only these system ids on --gcs links, e.g. 255"
    )
    p.add_argument(
        "--pin-routes",
        action="store_true",
        help="fixed topology: a vehicle's route never moves to another address, whatever the evidence",
    )


def _ids(text: str, flag: str) -> list[int]:
    try:
        ids = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ParameterError(flag, f"expected comma-separated system ids, got {text!r}") from None
    if not ids or any(not 1 <= i <= 255 for i in ids):
        raise ParameterError(flag, f"system ids must be in 1..255, got {text!r}")
    return ids


def _retag(data: dict[str, Any], ids: list[int], role: str) -> None:
    vehicles: list[dict[str, Any]] = data["vehicles"]
    known = {v["sysid"] for v in vehicles}
    for v in vehicles:
        if v["sysid"] in ids:
            v["role"] = role
        elif v["role"] == role:
            v["role"] = "other"
    vehicles.extend({"sysid": i, "role": role} for i in ids if i not in known)


def apply_flags(profile: Profile, args: argparse.Namespace, source: str = "command line") -> Profile:
    """The profile with every given override flag applied (validated again; errors name the flag)."""
    over: dict[str, Any] = {}
    if getattr(args, "range_km", None) is not None:
        over["radio.range_km"] = args.range_km
    if getattr(args, "mode", None):
        over["radio.mode"] = args.mode
    if getattr(args, "algorithm", None):
        over["planner.algorithm"] = args.algorithm
    if getattr(args, "seed", None) is not None:
        over["seed"] = args.seed
    if getattr(args, "relays", None) is not None:
        over["planner.relays"] = args.relays
    if getattr(args, "origin", None):
        parts = args.origin.split(",")
        try:
            lat, lon = (float(x) for x in parts)
        except ValueError:
            raise ParameterError("--origin", f"expected LAT,LON in degrees, got {args.origin!r}") from None
        if not (math.isfinite(lat) and math.isfinite(lon)):
            raise ParameterError("--origin", f"expected finite degrees, got {args.origin!r}")
        over["origin.lat_deg"], over["origin.lon_deg"] = lat, lon
    if getattr(args, "mavlink", None):
        over["endpoints.mavlink"] = list(args.mavlink)
    for name in ("mqtt", "tlog"):
        if getattr(args, name, None):
            over[f"endpoints.{name}"] = getattr(args, name)
    if getattr(args, "relay_driver", None):
        over["relay_driver.kind"] = args.relay_driver
    for item in getattr(args, "set", None) or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ParameterError("--set", f"expected FIELD=VALUE, got {item!r}")
        try:
            over[key.strip()] = yaml.safe_load(value)
        except yaml.YAMLError:
            raise ParameterError("--set", f"{key}: value {value!r} is not valid YAML") from None
    try:
        out = apply_overrides(profile, over, source) if over else profile
    except ProfileError as exc:
        raise ParameterError("flags", str(exc)) from exc
    if getattr(args, "trackers", None) or getattr(args, "relay", None) is not None:
        data = out.model_dump(mode="json")
        trackers = _ids(args.trackers, "--trackers") if getattr(args, "trackers", None) else []
        if trackers:
            _retag(data, trackers, "tracker")
        if getattr(args, "relay", None) is not None:
            relays = _ids(str(args.relay), "--relay")
            both = sorted(set(relays) & set(trackers))
            if both:
                raise ParameterError("--relay", f"system id(s) {both} also given to --trackers")
            _retag(data, relays, "relay")
        from companion.profiles import parse_profile

        out = parse_profile(data, source)
    return out


def options_from_args(args: argparse.Namespace) -> RunOptions:
    """Load the profile, apply the flags and build :class:`RunOptions` (errors are CompanionErrors)."""
    profile = apply_flags(load_profile(args.profile), args)
    from companion.profiles import resolve_profile_path

    path = str(resolve_profile_path(args.profile))
    sim = bool(getattr(args, "sim", False))
    speedup = (
        args.speedup if getattr(args, "speedup", None) is not None else (profile.sim.speedup if sim else 1.0)
    )
    if not (math.isfinite(speedup) and speedup > 0):
        raise ParameterError("--speedup", f"must be a finite number > 0, got {speedup!r}")
    duration = getattr(args, "duration", None)
    if duration is None and sim:
        duration = profile.sim.duration_s
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ParameterError("--duration", f"must be a number of seconds > 0, got {duration!r}")
    gcs = list(getattr(args, "gcs", None) or ([profile.endpoints.gcs] if profile.endpoints.gcs else []))
    return RunOptions(
        profile=profile,
        profile_path=path,
        mavlink=list(profile.endpoints.mavlink),
        gcs=gcs,
        mqtt=profile.endpoints.mqtt,
        tlog=profile.endpoints.tlog,
        speedup=float(speedup),
        duration_s=duration,
        sim=sim,
        relay_driver=profile.relay_driver.kind,
        report=getattr(args, "report", None),
        console=not getattr(args, "no_console", False),
        banner=True,
        truth=getattr(args, "truth", None),
        web=getattr(args, "web", None),
        web_fallback=bool(getattr(args, "web_fallback", False)),
        pin_routes=bool(getattr(args, "pin_routes", False)),
        force=bool(getattr(args, "force", False)),
        signing_key_file=getattr(args, "signing_key_file", None) or profile.service.signing_key_file,
        gcs_sysids=(
            tuple(_ids(args.gcs_sysid, "--gcs-sysid"))
            if getattr(args, "gcs_sysid", None)
            else tuple(profile.service.gcs_sysids)
        ),
    )
