"""One place that maps a mission profile to the plain configs of the core, the tasker and the drivers.

The core (:mod:`companion.core`) and the ILP take plain dataclasses and know nothing of profiles; the live
service, both replays and the benches that read profiles build those configs here, so a profile field is
converted (km -> m, degrees -> rad) exactly once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from companion.core.engine import EngineConfig, RelayEngine
from companion.core.estimator import EstimatorConfig
from companion.core.kinematics import ControlSet
from companion.core.planner import LookaheadSettings, PlannerConfig
from companion.errors import ParameterError
from companion.profiles import Profile
from companion.service.fleet import Fleet
from companion.service.timebase import VehicleTimebase

if TYPE_CHECKING:
    from companion.core.multirelay.engine import MultiRelayEngine

KMH = 1.0 / 3.6


def radio_range_m(profile: Profile) -> float:
    """The radio range of ``profile`` in metres (the profile says km)."""
    return profile.radio.range_km * 1000.0


def estimator_config(est: object, **overrides: object) -> EstimatorConfig:
    """From a :class:`companion.profiles.Estimator` (fields of the same names)."""
    names = ("sigma_acc_mps2", "sigma_gps_m", "sigma_vel_mps", "noise_scale", "gate_sigma", "process_noise")
    kw: dict[str, object] = {n: getattr(est, n) for n in names if hasattr(est, n)}
    kw.update(overrides)
    return EstimatorConfig(**kw)  # type: ignore[arg-type]


def engine_config(profile: Profile) -> EngineConfig:
    """From a mission profile's ``radio``, ``planner`` and ``estimator`` sections."""
    p = profile.planner
    controls = ControlSet.from_degrees(p.speeds_mps, p.heading_changes_deg, p.step_s)
    planner = PlannerConfig(
        range_m=radio_range_m(profile),
        mode=profile.radio.mode,
        horizon_steps=p.horizon_steps,
        control_set=controls,
        lookahead=LookaheadSettings(lookahead_s=max(p.lookahead_s, p.step_s), endgame=p.endgame,
                                    far_s=p.far_s),
    )
    return EngineConfig(
        planner=planner,
        algorithm=p.algorithm,
        estimator=estimator_config(profile.estimator),
        update_period_s=profile.estimator.update_period_s,
        uncertainty_k_s=profile.estimator.uncertainty_k_s,
    )


def relay_sysids(profile: Profile) -> tuple[int, ...]:
    """The relays' system ids in profile order: the order of the k-relay planner's relays."""
    return tuple(v.sysid for v in profile.relays)


def make_engine(profile: Profile) -> RelayEngine | MultiRelayEngine:
    """The engine of a profile: one relay (or none) -> :class:`RelayEngine`, exactly as before; k >= 2
    relay vehicles -> :class:`MultiRelayEngine` with the profile's k-relay algorithm (the profile has
    checked it is one)."""
    config = engine_config(profile)
    k = len(profile.relays)
    if k <= 1:
        return RelayEngine(config)
    from companion.core.multirelay.engine import MultiRelayEngine

    return MultiRelayEngine(config, k, algorithm=profile.planner.algorithm)


def tasker(profile: Profile) -> Any:
    """The target tasker of a profile: its ``ilp`` section, the slowest tracker's cruise speed."""
    from companion.ilp.solve import SolverOptions
    from companion.ilp.tracking import TargetTasker, TaskerConfig

    ilp = profile.ilp
    if ilp.formulation != "compact":
        raise ParameterError("ilp.formulation", "target tasking uses the compact formulation only")
    speeds = [float(v.cruise_speed_mps) for v in profile.vehicles if v.role == "tracker"]
    w, length, g = ilp.width_km * 1e3, ilp.length_km * 1e3, ilp.drone_grid_km * 1e3
    exact = all(abs(side / g - round(side / g)) < 1e-9 for side in (w, length))
    return TargetTasker(
        TaskerConfig(
            width_m=w,
            length_m=length,
            drone_grid_m=g,
            cover_grid_m=ilp.cover_grid_km * 1e3,
            drone_fit="exact" if exact else "centred",
            r_cov_m=ilp.r_cov_km * 1e3,
            r_com_m=ilp.r_com_km * 1e3,
            hops=ilp.hops,
            period_s=ilp.update_period_s,
            tracker_speed_mps=min(speeds) if speeds else 70.0 * KMH,
            solver=SolverOptions(ilp.solver, ilp.time_limit_s),
        )
    )


def driver_settings(profile: Profile, relay_sysid: int | None = None) -> Any:
    """The relay driver settings of ``profile`` for relay ``relay_sysid`` (default: the first relay; the
    relay's own guidance override wins)."""
    from companion.service.drivers.base import DriverSettings

    rd = profile.relay_driver
    relay = next((v for v in profile.relays if v.sysid == relay_sysid), profile.relay)
    override = relay.guidance if relay is not None and relay.guidance != "auto" else rd.guidance
    return DriverSettings(
        kind=rd.kind, guidance=override, stream_hz=rd.stream_hz, max_hz=rd.max_hz, carrot_s=rd.carrot_s,
        ack_timeout_s=rd.ack_timeout_s, mode_retries=rd.mode_retries, retry_interval_s=rd.retry_interval_s,
        prime_s=rd.prime_s, on_start=rd.on_start, altitude_m=profile.planner.altitude_m,
    )  # fmt: skip


def relay_guidance(profile: Profile) -> dict[int, str]:
    """Each relay's guidance kind: its own override, else ``relay_driver.guidance`` (several relays: each
    driver gets its own; one relay: :func:`driver_settings` carries it)."""
    rd = profile.relay_driver.guidance
    return {v.sysid: v.guidance if v.guidance != "auto" else rd for v in profile.relays}


#: Vehicle-time timeouts get a floor of wall time (as the ACK timeouts do): at a large speed-up one vehicle
#: second is a few ms of wall time, shorter than an ordinary scheduling hiccup, so a vehicle would flap
#: stale / back and the timebase would re-synchronise on every stall.
TIMEOUT_MIN_WALL_S = 0.25
REBOOT_CONFIRM_MIN_WALL_S = 0.3
#: the offset window: ``service.timebase_window_s`` of vehicle time, but never under this much wall time (a
#: wall hiccup at a large speed-up must not leave only delayed samples in the window)
TIMEBASE_MIN_WALL_S = 30.0


def profile_fleet(profile: Profile, speedup: float) -> Fleet:
    """The fleet of ``profile`` flown at ``speedup``: its roles, the stale timeout and every vehicle's
    timebase with their floors of wall time. One place for the live service and the tlog replay (a log
    recorded at x10 replays with the timebase its recorder had: a 300 s offset window, not 30 s)."""
    s = profile.service
    window = max(s.timebase_window_s, TIMEBASE_MIN_WALL_S * speedup)
    return Fleet(
        {v.sysid: v.role for v in profile.vehicles},
        stale_after_s=max(profile.estimator.stale_after_s, TIMEOUT_MIN_WALL_S * speedup),
        timebase=lambda: VehicleTimebase(
            window_s=window,
            reboot_backstep_s=s.reboot_backstep_s,
            resync_s=max(5.0, TIMEOUT_MIN_WALL_S * speedup),
            # a reboot is confirmed over a span no wall jitter covers (0.3 s of wall time at least)
            confirm_s=max(1.0, REBOOT_CONFIRM_MIN_WALL_S * speedup),
        ),
    )
