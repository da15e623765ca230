"""The vehicles of a mission profile: role, envelope, start and how the sim moves each one (pydantic
models, validated on load; re-exported by :mod:`companion.profiles`)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Start(_Model):
    x_m: float = 0.0
    y_m: float = 0.0
    alt_m: float = 1000.0
    heading_deg: float = 0.0


class GuidedMotion(_Model):
    kind: Literal["guided"] = "guided"


class Chapter5Motion(_Model):
    """Fly tracker ``index`` of the Chapter 5 scenario generated from seed ``scenario``."""

    kind: Literal["chapter5"] = "chapter5"
    scenario: Annotated[int, Field(ge=0)]
    index: Annotated[int, Field(ge=0)]
    #: the fleet size of the generator (``Chapter5Config.for_trackers``; 3 is the thesis's scenario, the
    #: bench's ``--trackers N`` flies N of them)
    trackers: Annotated[int, Field(ge=1, le=12)] = 3

    @model_validator(mode="after")
    def _index_in_fleet(self) -> Chapter5Motion:
        if self.index >= self.trackers:
            raise ValueError(f"index {self.index} is not below trackers ({self.trackers})")
        return self


class CsvMotion(_Model):
    """Fly vehicle ``vehicle`` of a ``t_s,vehicle,x_m,y_m`` CSV (path relative to the profile)."""

    kind: Literal["csv"] = "csv"
    file: str
    vehicle: str


class RandomWaypointMotion(_Model):
    kind: Literal["random_waypoint"] = "random_waypoint"
    speed_kmh: tuple[float, float] = (5.0, 60.0)
    pause_s: tuple[float, float] = (0.0, 0.0)


Motion = Annotated[
    GuidedMotion | Chapter5Motion | CsvMotion | RandomWaypointMotion, Field(discriminator="kind")
]


class Vehicle(_Model):
    sysid: Annotated[int, Field(ge=1, le=255)]
    #: ``other``: a vehicle the service shows and forwards but never plans for or tasks
    role: Literal["relay", "tracker", "target", "other"]
    kind: Literal["fixed_wing", "multirotor", "ground"] = "fixed_wing"
    autopilot: Literal["ardupilot", "px4"] = "ardupilot"
    start: Start = Start()
    min_speed_mps: Annotated[float, Field(ge=0.0)] = 20.0
    max_speed_mps: Annotated[float, Field(gt=0.0)] = 40.0
    cruise_speed_mps: Annotated[float, Field(gt=0.0)] = 30.0
    max_turn_rate_dps: Annotated[float, Field(gt=0.0)] = 15.0
    motion: Motion = GuidedMotion()
    #: guidance message override for this vehicle (relay: the relay driver's; tracker: its ILP waypoint)
    guidance: Literal["auto", "setpoint", "reposition", "mission_item"] = "auto"

    @model_validator(mode="after")
    def _speeds_ordered(self) -> Vehicle:
        if not self.min_speed_mps <= self.cruise_speed_mps <= self.max_speed_mps:
            raise ValueError("speeds must satisfy min_speed_mps <= cruise_speed_mps <= max_speed_mps")
        return self
