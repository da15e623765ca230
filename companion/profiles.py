"""Mission profiles: YAML files validated on load (pydantic).

A profile says where the fleet flies (geodetic origin), which system id plays which role, the radio and
planner settings, the estimator and ILP settings, the endpoints, and for simulation how each vehicle moves.
:func:`load_profile` raises :class:`~companion.errors.ProfileError` naming the file, the field and what was
expected, e.g. ``demo.yaml: radio.range_km: Input should be greater than 0 (got -5)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import Field, ValidationError, field_validator, model_validator

from companion.errors import ProfileError
from companion.profile_vehicles import (
    Chapter5Motion,
    CsvMotion,
    GuidedMotion,
    Motion,
    RandomWaypointMotion,
    Start,
    Vehicle,
    _Model,
)

__all__ = [
    "Chapter5Motion", "CsvMotion", "Endpoints", "Estimator", "GuidedMotion", "Ilp", "Motion", "Origin",
    "Planner", "Profile", "Radio", "RandomWaypointMotion", "RelayDriverSettings", "Service", "Sim", "Start",
    "Vehicle", "Web", "apply_overrides", "load_profile", "multi_planner_algorithms", "parse_profile",
    "planner_algorithms", "profiles_dir", "resolve_profile_path",
]  # fmt: skip


def planner_algorithms() -> tuple[str, ...]:
    """The planners a profile may name: the core's registry (companion.core.planner.PLANNERS)."""
    from companion.core.planner import PLANNERS

    return tuple(PLANNERS)


def multi_planner_algorithms() -> tuple[str, ...]:
    """The k-relay planners (k >= 2): companion.core.multirelay.planner.MULTI_PLANNERS."""
    from companion.core.multirelay.planner import MULTI_PLANNERS

    return tuple(MULTI_PLANNERS)


class Origin(_Model):
    lat_deg: Annotated[float, Field(ge=-90.0, le=90.0)]
    lon_deg: Annotated[float, Field(ge=-180.0, le=180.0)]
    alt_m: float = 0.0


class Radio(_Model):
    range_km: Annotated[float, Field(gt=0.0, allow_inf_nan=False)] = 50.0
    mode: Literal["single", "multi"] = "multi"


class Planner(_Model):
    algorithm: str = "lookahead"
    #: how many relays the planner flies together (None: every vehicle with role ``relay``); 2..3 need a
    #: k-relay algorithm (``joint``, ``independent``, ``kmeans``)
    relays: int | None = None
    horizon_steps: Annotated[int, Field(ge=0, le=8)] = 4
    step_s: Annotated[float, Field(gt=0.0)] = 2.0
    speeds_mps: tuple[float, ...] = (20.0, 30.0, 40.0)
    heading_changes_deg: tuple[float, ...] = (-30.0, 0.0, 30.0)
    lookahead_s: Annotated[float, Field(ge=0.0)] = 600.0
    #: the lookahead's end game (companion.core.planner.base.LookaheadSettings.endgame); false: the
    #: programme keeps the weakest-link hedge to the end
    endgame: bool = True
    #: how far past ``lookahead_s`` the lookahead's far programme looks, s (LookaheadSettings.far_s); 0: off
    far_s: Annotated[float, Field(ge=0.0, allow_inf_nan=False)] = 1200.0
    altitude_m: float = 1000.0

    @field_validator("algorithm")
    @classmethod
    def _known_algorithm(cls, v: str) -> str:
        known = (*planner_algorithms(), *multi_planner_algorithms())
        if v not in known:
            raise ValueError(f"unknown algorithm {v!r}; expected one of {', '.join(known)}")
        return v

    @field_validator("relays")
    @classmethod
    def _relays_in_range(cls, v: int | None) -> int | None:
        from companion.core.multirelay import MAX_RELAYS

        if v is not None and not 1 <= v <= MAX_RELAYS:
            raise ValueError(f"the planner flies 1..{MAX_RELAYS} relays, got {v}")
        return v

    @field_validator("speeds_mps", "heading_changes_deg")
    @classmethod
    def _non_empty(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if not v:
            raise ValueError("the control set must not be empty")
        return v

    @field_validator("speeds_mps")
    @classmethod
    def _positive_speeds(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(not (s > 0.0) for s in v):
            raise ValueError("speeds must be > 0 m/s")
        return v


class Estimator(_Model):
    update_period_s: Annotated[float, Field(ge=0.0)] = 30.0
    sigma_acc_mps2: Annotated[float, Field(gt=0.0)] = 0.3
    sigma_gps_m: Annotated[float, Field(gt=0.0)] = 3.0
    sigma_vel_mps: Annotated[float, Field(gt=0.0)] = 0.3
    # 5, not the thesis's 10: same RMSE, no false gate rejections of turns, rejects 100 m glitches (see
    # companion/core/estimator.py); cwna: Q of continuous white acceleration, exact for any dt
    noise_scale: Annotated[float, Field(gt=0.0)] = 5.0
    process_noise: Literal["cwna", "dwna"] = "cwna"
    gate_sigma: Annotated[float, Field(gt=0.0)] = 5.0
    uncertainty_k_s: Annotated[float, Field(ge=0.0)] = 30.0
    stale_after_s: Annotated[float, Field(gt=0.0)] = 5.0


class Ilp(_Model):
    enabled: bool = False
    update_period_s: Annotated[float, Field(gt=0.0)] = 600.0
    width_km: Annotated[float, Field(gt=0.0)] = 500.0
    length_km: Annotated[float, Field(gt=0.0)] = 500.0
    drone_grid_km: Annotated[float, Field(gt=0.0)] = 70.0
    cover_grid_km: Annotated[float, Field(gt=0.0)] = 10.0
    r_cov_km: Annotated[float, Field(gt=0.0)] = 100.0
    r_com_km: Annotated[float, Field(gt=0.0)] = 150.0
    hops: Annotated[int, Field(ge=1)] = 3
    formulation: Literal["literal", "compact"] = "compact"
    solver: Literal["cbc", "highs"] = "cbc"
    time_limit_s: Annotated[float, Field(gt=0.0)] = 30.0


class Endpoints(_Model):
    mavlink: tuple[str, ...] = ("udpin:127.0.0.1:14540",)
    gcs: str | None = None
    mqtt: str | None = None
    tlog: str | None = None


class RelayDriverSettings(_Model):
    """How the service commands the relay (periods in vehicle seconds). See companion.service.drivers."""

    kind: str = "pymavlink"  # a name registered in companion.service.drivers.DRIVERS
    guidance: Literal["auto", "setpoint", "reposition", "mission_item"] = "auto"
    stream_hz: Annotated[float, Field(gt=2.0, le=50.0)] = 4.0
    max_hz: Annotated[float, Field(gt=2.0, le=50.0)] = 10.0
    carrot_s: Annotated[float, Field(ge=0.0)] = 60.0
    ack_timeout_s: Annotated[float, Field(gt=0.0)] = 1.0
    mode_retries: Annotated[int, Field(ge=0, le=20)] = 3
    retry_interval_s: Annotated[float, Field(gt=0.0)] = 5.0
    prime_s: Annotated[float, Field(ge=0.0)] = 1.0
    #: what the companion does with a relay that is not in GUIDED/OFFBOARD when it starts: ``engage``
    #: requests the mode, ``wait`` leaves it to the operator (set GUIDED/OFFBOARD, or resume)
    on_start: Literal["engage", "wait"] = "engage"

    @field_validator("kind")
    @classmethod
    def _known_driver(cls, v: str) -> str:
        from companion.service.drivers import driver_names

        if v not in driver_names():
            raise ValueError(f"unknown relay driver {v!r}; expected one of {', '.join(driver_names())}")
        return v


class Service(_Model):
    """The live service's own settings (periods in vehicle seconds)."""

    #: the companion's MAVLink system id; None = the relay's (a companion computer shares its autopilot's)
    system_id: Annotated[int, Field(ge=1, le=255)] | None = None
    component_id: Annotated[int, Field(ge=1, le=255)] = 191
    heartbeat_period_s: Annotated[float, Field(gt=0.0)] = 1.0
    status_period_s: Annotated[float, Field(gt=0.0)] = 1.0
    stale_check_period_s: Annotated[float, Field(gt=0.0)] = 0.5
    timebase_window_s: Annotated[float, Field(gt=0.0)] = 30.0
    reboot_backstep_s: Annotated[float, Field(gt=0.0)] = 1.0
    record_period_s: Annotated[float, Field(gt=0.0)] = 2.0
    tasking_ack_timeout_s: Annotated[float, Field(gt=0.0)] = 2.0
    tasking_retries: Annotated[int, Field(ge=0, le=20)] = 2
    #: where the live service computes its plans: ``loop`` in line on the event loop, as the replays and
    #: the bench do (live = replay); ``thread`` on a worker thread (companion/service/plan_runner.py), which
    #: keeps the loop turning during a long plan but shares the interpreter lock with it; ``process`` in a
    #: planning process of its own (companion/service/plan_process.py; README)
    plan_worker: Literal["loop", "thread", "process"] = "loop"
    #: MAVLink 2 signing key file (a passphrase or 64 hex characters); ``--signing-key-file`` overrides
    signing_key_file: str | None = None
    #: where the companion's parameters (RLY_*) persist between runs (JSON); None = not persisted
    param_file: str | None = None
    #: GCS system ids accepted on ``--gcs`` links (empty = any); ``--gcs-sysid`` overrides
    gcs_sysids: tuple[Annotated[int, Field(ge=1, le=255)], ...] = ()


class Sim(_Model):
    connect: str = "udpout:127.0.0.1:14540"
    speedup: Annotated[float, Field(gt=0.0)] = 1.0
    duration_s: Annotated[float, Field(gt=0.0)] = 10260.0
    gps_noise_m: Annotated[float, Field(ge=0.0)] = 3.0
    vel_noise_mps: Annotated[float, Field(ge=0.0)] = 0.3
    stream_hz: Annotated[float, Field(gt=0.0)] = 5.0
    signing_key: str | None = None
    #: False: guided vehicles start disarmed on the ground (scripted ones always fly)
    armed: bool = True
    #: each vehicle booted U(0, boot_spread_s) s before the sim started (time_boot_ms differ)
    boot_spread_s: Annotated[float, Field(ge=0.0)] = 30.0
    #: the truth CSV samples every vehicle every truth_period_s of vehicle time
    truth_period_s: Annotated[float, Field(gt=0.0)] = 2.0


class Web(_Model):
    """The operator's page (``--web``). ``tile_url``: an optional slippy-map tile template drawn under the km
    grid, ``http(s)://host/.../{z}/{x}/{y}.png``; None = the grid only, no request off the machine."""

    tile_url: str | None = None

    @field_validator("tile_url")
    @classmethod
    def _tile_template(cls, v: str | None) -> str | None:
        from companion.web.tiles import check_tile_url

        return None if v is None else check_tile_url(v)


class Profile(_Model):
    name: str
    description: str = ""
    seed: int = 0
    origin: Origin
    radio: Radio = Radio()
    planner: Planner = Planner()
    estimator: Estimator = Estimator()
    ilp: Ilp = Ilp()
    vehicles: tuple[Vehicle, ...]
    endpoints: Endpoints = Endpoints()
    relay_driver: RelayDriverSettings = RelayDriverSettings()
    service: Service = Service()
    sim: Sim = Sim()
    web: Web = Web()

    @model_validator(mode="after")
    def _roles(self) -> Profile:
        ids = [v.sysid for v in self.vehicles]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            roles = {i: sorted({v.role for v in self.vehicles if v.sysid == i}) for i in dup}
            both = [f"{i} is both {' and '.join(r)}" for i, r in roles.items() if len(r) > 1]
            what = f" (system id {'; '.join(both)})" if both else ""
            raise ValueError(f"vehicles: system ids must be unique, repeated: {dup}{what}")
        self._check_relays()
        return self

    def _check_relays(self) -> None:
        """k relays: as many as ``planner.relays`` asks, a planner for k, a driver that flies k."""
        from companion.core.multirelay import MAX_RELAYS

        relays = [v.sysid for v in self.vehicles if v.role == "relay"]
        k, asked = len(relays), self.planner.relays
        have = f"{k} relay vehicle{'s' if k != 1 else ''}" + (f" (sysids {relays})" if k else "")
        if asked is not None and asked != k:
            raise ValueError(f"planner.relays: {asked} relays requested, but the profile has {have}")
        if k > MAX_RELAYS:
            raise ValueError(f"vehicles: {have}; the planner flies 1..{MAX_RELAYS} relays")
        alg = self.planner.algorithm
        if k >= 2 and alg not in multi_planner_algorithms():
            raise ValueError(f"planner.algorithm: {alg!r} plans one relay; with {k} relays use one of "
                             f"{', '.join(multi_planner_algorithms())}")
        if k <= 1 and alg in multi_planner_algorithms():
            raise ValueError(f"planner.algorithm: {alg!r} plans 2..{MAX_RELAYS} relays and the profile has "
                             f"{have}; use one of {', '.join(planner_algorithms())}")
        if k >= 2 and self.relay_driver.kind == "mavsdk":
            raise ValueError(f"relay_driver.kind: the mavsdk driver flies one relay, the profile has {have}; "
                             "use pymavlink")

    # Convenience views ------------------------------------------------------------------------------
    def by_role(self, role: str) -> tuple[Vehicle, ...]:
        return tuple(v for v in self.vehicles if v.role == role)

    @property
    def relay(self) -> Vehicle | None:
        """The (first) relay vehicle."""
        r = self.by_role("relay")
        return r[0] if r else None

    @property
    def relays(self) -> tuple[Vehicle, ...]:
        """Every relay vehicle, in profile order (the order of the k-relay planner's relays)."""
        return self.by_role("relay")


def apply_overrides(profile: Profile, overrides: dict[str, Any], source: str = "<overrides>") -> Profile:
    """A copy of ``profile`` with dotted-path fields replaced and the whole profile validated again.

    ``{"radio.range_km": 100, "vehicles.2.role": "relay"}`` (list items by index). Errors name ``source``
    and the field, like :func:`parse_profile`.
    """
    data: Any = profile.model_dump(mode="json")
    for dotted, value in overrides.items():
        node: Any = data
        parts = dotted.split(".")
        for i, part in enumerate(parts):
            last = i == len(parts) - 1
            if isinstance(node, dict):
                if part not in node:
                    raise ProfileError(f"{source}: {dotted}: no field '{part}' (expected one of "
                                       f"{', '.join(sorted(node))})")
                if last:
                    node[part] = value
                else:
                    node = node[part]
            elif isinstance(node, list):
                if not (part.isdigit() and int(part) < len(node)):
                    raise ProfileError(f"{source}: {dotted}: '{part}' is not an index below {len(node)}")
                if last:
                    node[int(part)] = value
                else:
                    node = node[int(part)]
            else:
                raise ProfileError(f"{source}: {dotted}: '{parts[i - 1]}' is not a section")
    return parse_profile(data, source)


def _format_error(path: str, exc: ValidationError) -> str:
    parts = []
    for err in exc.errors():
        loc = ".".join(str(part) for part in err["loc"])
        got = err.get("input")
        shown = "" if isinstance(got, dict | list) else f" (got {got!r})"
        if not loc and err["type"] == "value_error":  # a whole-profile check names its own field
            parts.append(str(err["msg"]).removeprefix("Value error, "))
            continue
        msg = str(err["msg"]).removeprefix("Value error, ")  # a validator's own sentence
        parts.append(f"{loc or '<top>'}: {msg}{shown}")
    return f"{path}: " + "; ".join(parts)


def parse_profile(data: Any, source: str = "<profile>") -> Profile:
    """Validate an already-loaded mapping; errors name ``source`` and each bad field."""
    if not isinstance(data, dict):
        raise ProfileError(f"{source}: expected a mapping at the top level, got {type(data).__name__}")
    try:
        return Profile.model_validate(data)
    except ValidationError as exc:
        raise ProfileError(_format_error(source, exc)) from exc


def load_profile(path: str | Path) -> Profile:
    """Read and validate a YAML profile. A bare name (``demo``) is looked up in ``mission_profiles/``."""
    p = resolve_profile_path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ProfileError(f"{p}: cannot read profile: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"{p}:{mark.line + 1}" if mark is not None else str(p)
        raise ProfileError(f"{where}: not valid YAML: {getattr(exc, 'problem', exc)}") from exc
    return parse_profile(data, str(p))


def profiles_dir() -> Path:
    """The shipped ``mission_profiles/`` directory (next to the package in a source checkout)."""
    return Path(__file__).resolve().parent.parent / "mission_profiles"


def resolve_profile_path(path: str | Path) -> Path:
    p = Path(path)
    if p.exists() or p.suffix:
        return p
    candidate = profiles_dir() / f"{p.name}.yaml"
    return candidate if candidate.exists() else p
