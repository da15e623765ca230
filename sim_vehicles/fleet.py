"""Build a profile's software vehicles: specs, scripted sources, autopilots, seeds and boot times.

:func:`build_fleet` turns a validated :class:`companion.profiles.Profile` into a :class:`Fleet` of
:class:`~sim_vehicles.autopilot.Autopilot` (each wrapping a :class:`~sim_vehicles.models.SimVehicle`).
Positions in the profile are local ENU metres about ``profile.origin``; vehicle names are
``<role>-<sysid>`` (``tracker-2``), the names the truth CSV uses.

Seeds (stable): measurement noise of vehicle ``sysid`` draws from
``default_rng(SeedSequence(seed, spawn_key=(SIM_NOISE_STREAM, sysid)))``; boot offsets (each vehicle
booted ``U(0, boot_spread_s)`` seconds before the sim started, so their ``time_boot_ms`` differ) from
``spawn_key=(SIM_BOOT_STREAM,)``; Random Waypoint targets walk in the map ``[0, ilp.width_km] x [0,
ilp.length_km]`` (km -> m) from their start, seeded by ``spawn_key=(SIM_WALK_STREAM, sysid)``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from companion.core.frames import GeoPoint, LocalFrame
from companion.core.scenario import Chapter5Config, chapter5_scenario
from companion.core.tracks import Tracks
from companion.errors import CompanionError, ProfileError
from companion.mavlink.codec import key_from_passphrase
from companion.profiles import Chapter5Motion, CsvMotion, Profile, RandomWaypointMotion, Vehicle
from sim_vehicles.autopilot import Autopilot
from sim_vehicles.models import SimVehicle, VehicleLimits, VehicleSpec
from sim_vehicles.motion import Source, TrackSource
from sim_vehicles.personalities import get_personality

SIM_NOISE_STREAM = 0x51
SIM_BOOT_STREAM = 0xB0
SIM_WALK_STREAM = 0x3A
DEFAULT_LOITER_RADIUS_M = {"ardupilot": 60.0, "px4": 80.0}  # WP_LOITER_RAD / NAV_LOITER_RAD defaults
CHAPTER5_MIN_DURATION_S = 10260.0


def signing_key_bytes(text: str) -> bytes:
    """``Sim.signing_key`` -> the 32-byte MAVLink 2 key: 64 hex digits are the key itself, anything else
    is a passphrase hashed with SHA-256 (as MAVProxy's ``signing setup`` and QGroundControl do)."""
    t = text.strip()
    if len(t) == 64:
        try:
            return bytes.fromhex(t)
        except ValueError:
            pass
    return key_from_passphrase(text)


def vehicle_name(v: Vehicle) -> str:
    return f"{v.role}-{v.sysid}"


def noise_rng(seed: int, sysid: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SIM_NOISE_STREAM, sysid)))


def limits_for(v: Vehicle) -> VehicleLimits:
    """Vehicle envelope from the profile (a multirotor / ground vehicle has no minimum speed)."""
    turn = math.radians(v.max_turn_rate_dps)
    if v.kind == "fixed_wing":
        return VehicleLimits(
            v.min_speed_mps,
            v.max_speed_mps,
            v.cruise_speed_mps,
            turn,
            5.0,
            5.0,
            DEFAULT_LOITER_RADIUS_M[v.autopilot],
        )
    if isinstance(v.motion, RandomWaypointMotion):
        top = max(v.motion.speed_kmh) / 3.6
        return VehicleLimits(0.0, max(top, 0.1), max(top, 0.1), turn, 2.0, 1.0)
    accel, climb = (3.0, 3.0) if v.kind == "multirotor" else (2.0, 1.0)
    return VehicleLimits(0.0, v.max_speed_mps, v.cruise_speed_mps, turn, accel, climb)


class _Sources:
    """Scripted sources for a profile, caching generated / loaded tracks."""

    def __init__(self, profile: Profile, profile_dir: Path, seed: int, duration_s: float) -> None:
        self.profile = profile
        self.dir = profile_dir
        self.seed = seed
        self.duration_s = duration_s
        self._chapter5: dict[tuple[int, int], Tracks] = {}
        self._csv: dict[Path, Tracks] = {}

    def for_vehicle(self, k: int, v: Vehicle) -> Source | None:
        m = v.motion
        where = f"vehicles[{k}].motion"
        if isinstance(m, Chapter5Motion):
            tracks = self._chapter5.get((m.scenario, m.trackers))
            if tracks is None:  # the bench's generator for this fleet size (3: the thesis's scenario)
                tracks = chapter5_scenario(
                    m.scenario, duration_s=max(self.duration_s, CHAPTER5_MIN_DURATION_S),
                    config=Chapter5Config.for_trackers(m.trackers),
                )  # fmt: skip
                self._chapter5[(m.scenario, m.trackers)] = tracks
            if m.index >= tracks.n:
                raise ProfileError(f"{where}.index: scenario has {tracks.n} trackers, got index {m.index}")
            return TrackSource(tracks, m.index)
        if isinstance(m, CsvMotion):
            path = (self.dir / m.file).resolve()
            tracks = self._csv.get(path)
            if tracks is None:
                from companion.tracks_io import load_tracks_csv

                tracks = self._csv[path] = load_tracks_csv(path)
            if m.vehicle not in tracks.names:
                raise ProfileError(
                    f"{where}.vehicle: {m.vehicle!r} is not in {path} (has {', '.join(tracks.names)})"
                )
            return TrackSource(tracks, tracks.index_of(m.vehicle))
        if isinstance(m, RandomWaypointMotion):
            return self._walker(where, v, m)
        return None

    def _walker(self, where: str, v: Vehicle, m: RandomWaypointMotion) -> Source:
        from companion.core.mobility import RandomWaypointWalker

        ilp = self.profile.ilp
        lo, hi = (s / 3.6 for s in m.speed_kmh)
        seed = np.random.SeedSequence(self.seed, spawn_key=(SIM_WALK_STREAM, v.sysid))
        source: Source = RandomWaypointWalker(
            width_m=ilp.width_km * 1000.0,
            length_m=ilp.length_km * 1000.0,
            speed_mps=(lo, hi),
            pause_s=m.pause_s,
            rng_or_seed=seed,
            start_m=(v.start.x_m, v.start.y_m),
        )
        return source


@dataclass
class Fleet:
    """A profile's sim vehicles sharing one local frame."""

    profile: Profile
    frame: LocalFrame
    autopilots: list[Autopilot]
    seed: int

    def by_sysid(self, sysid: int) -> Autopilot:
        for ap in self.autopilots:
            if ap.sysid == sysid:
                return ap
        raise KeyError(sysid)

    def names(self) -> list[str]:
        return [ap.vehicle.spec.name for ap in self.autopilots]


def build_fleet(
    profile: Profile,
    *,
    profile_path: str | Path | None = None,
    seed: int | None = None,
    armed: bool | None = None,
    boot_spread_s: float | None = None,
    unix0_s: float | None = None,
    duration_s: float | None = None,
    signing_required: bool | None = None,
) -> Fleet:
    """The profile's vehicles, ready to step (offline) or to run (:mod:`sim_vehicles.runner`).

    ``None`` arguments come from the profile: ``seed`` from ``profile.seed``, the rest from
    ``profile.sim`` (``armed`` False starts every guided vehicle disarmed on the ground, scripted ones
    always fly; ``signing_required`` when ``sim.signing_key`` is set). ``unix0_s`` is the unix time of
    vehicle time 0 (default: now).
    """
    s = profile.seed if seed is None else int(seed)
    sim = profile.sim
    armed = sim.armed if armed is None else armed
    boot_spread_s = sim.boot_spread_s if boot_spread_s is None else boot_spread_s
    if signing_required is None:
        signing_required = sim.signing_key is not None
    o = profile.origin
    frame = LocalFrame(GeoPoint(o.lat_deg, o.lon_deg, o.alt_m))
    base = Path(profile_path).parent if profile_path is not None else Path.cwd()
    sources = _Sources(profile, base, s, duration_s if duration_s is not None else sim.duration_s)
    boot_rng = np.random.default_rng(np.random.SeedSequence(s, spawn_key=(SIM_BOOT_STREAM,)))
    unix0 = time.time() if unix0_s is None else unix0_s
    autopilots: list[Autopilot] = []
    for k, v in enumerate(profile.vehicles):
        try:
            source = sources.for_vehicle(k, v)
        except ProfileError:
            raise
        except CompanionError as exc:  # a bad CSV, a bad scenario parameter
            raise ProfileError(f"vehicles[{k}].motion: {exc}") from exc
        try:
            limits = limits_for(v)
        except ValueError as exc:
            raise ProfileError(f"vehicles[{k}]: the sim cannot fly this envelope: {exc}") from exc
        spec = VehicleSpec(
            sysid=v.sysid,
            name=vehicle_name(v),
            role=v.role,
            kind=v.kind,
            autopilot=v.autopilot,
            x_m=v.start.x_m,
            y_m=v.start.y_m,
            up_m=v.start.alt_m,
            heading_rad=math.radians(v.start.heading_deg),
            limits=limits,
            source=source,
        )
        vehicle = SimVehicle(spec, active=armed)
        boot_offset = float(boot_rng.uniform(0.0, boot_spread_s)) if boot_spread_s > 0 else 0.0
        autopilots.append(
            Autopilot(
                vehicle,
                get_personality(v.autopilot),
                frame,
                armed=armed,
                boot_t_s=-boot_offset,
                unix0_s=unix0,
                position_hz=sim.stream_hz,
                gps_noise_m=sim.gps_noise_m,
                vel_noise_mps=sim.vel_noise_mps,
                rng=noise_rng(s, v.sysid),
                signing_required=signing_required,
            )
        )
    return Fleet(profile, frame, autopilots, s)
