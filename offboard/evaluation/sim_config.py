"""What one `offboard sim` run is: `SimConfig` (mission, controller, preset, plant profile and
dynamics, seed, faults, signing, overrides; checked on construction with errors that name the
flag), the choices it accepts, the control period of the whole loop, and the mission as flown
(`load_sim_mission`, optionally cut to `--duration`)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.control.params import resolve_preset_profile
from offboard.control.types import Reference
from offboard.errors import ConfigError
from offboard.mission import load_mission
from sitl.faults import FaultConfig
from sitl.profiles import check_profile

CONTROLLERS = ("predictive", "pid", "smpc", "linear_mpc", "nmpc")
PRESETS = ("default", "idealised", "paper")
DYNAMICS = ("jsbsim", "rigid")

#: The control period of the whole loop in lockstep (s): one plant period per setpoint, and the
#: telemetry rate the daemon asks for (100 Hz).
CONTROL_PERIOD_S = 0.01


@dataclass(frozen=True)
class SimConfig:
    """One `offboard sim` run. `overrides` sets controller parameters by field name: any
    `PositionParams` field (h_s, zone_mode is not numeric so not here, barrier_omega_rad_s, ...),
    `rho_s` (the SITL's predictive attitude horizon), and for smpc / linear_mpc any field of
    `SMPCParams` / `LinearMPCParams`. `faults`: a `sitl.faults.FaultConfig` injected by the
    SITL (as `sitl --fault`; None = none). `signing_key`: an `offboard.link.signing.SigningKey`
    both ends sign with and require (as `sitl` / `offboard run --signing-key`; never shown)."""

    mission: str = "default"
    controller: str = "predictive"
    #: predictive-law preset; None: the one tuned for the plant profile (default on px4-sih,
    #: idealised on paper), see `offboard.control.params.resolve_preset_profile`
    preset: str | None = None
    attitude_controller: str | None = None
    dynamics: str = "jsbsim"
    seed: int = 0
    disturbances: bool = True
    realtime: bool = False
    duration_s: float | None = None
    log_dir: Path | None = None
    overrides: Mapping[str, float] = field(default_factory=dict)
    timeout_s: float = 600.0
    faults: Any = None
    signing_key: Any = field(default=None, repr=False)
    #: SITL plant profile (sitl.profiles): "px4-sih" (PX4's SIH quad-X and inner loop) or "paper"
    #: (the paper's idealised plant); None = px4-sih, or paper under preset "paper" (so the
    #: paper's Table 1 / figures stay reproducible). `plant_profile` is the resolved name.
    profile: str | None = None
    #: the plant's mass relative to the profile's (1.3 = a 30 % heavier vehicle than the
    #: autopilot and the controller believe: an unmodelled payload)
    mass_scale: float = 1.0
    #: a steady wind (ENU, m/s; the profile's drag acts on airspeed); None = calm
    wind_enu_m_s: tuple[float, float, float] | None = None
    #: False (`--no-gcs-streams`): the SITL's ground-station link, which nothing reads in a sim,
    #: streams only its HEARTBEAT (the flight is the same, the plant's period ~7 % cheaper)
    gcs_streams: bool = True

    def __post_init__(self) -> None:
        if self.profile is not None:
            check_profile(self.profile, "--profile")
        if self.preset is not None and self.preset not in PRESETS:
            raise ConfigError(
                "--preset", f"unknown preset {self.preset!r}", "choose from " + ", ".join(PRESETS)
            )
        preset, _ = resolve_preset_profile(self.preset, self.profile)
        object.__setattr__(self, "preset", preset)
        if not (
            isinstance(self.mass_scale, (int, float))
            and math.isfinite(self.mass_scale)
            and 0.5 <= self.mass_scale <= 1.8
        ):
            raise ConfigError(
                "--mass-scale",
                f"{self.mass_scale!r} is not a factor in [0.5, 1.8]",
                "1.3 flies a vehicle 30 % heavier than the profile's",
            )
        if self.wind_enu_m_s is not None and not (
            len(self.wind_enu_m_s) == 3
            and all(math.isfinite(v) and abs(v) <= 15.0 for v in self.wind_enu_m_s)
        ):
            raise ConfigError(
                "--wind-enu-m-s",
                f"{self.wind_enu_m_s!r} is not 3 speeds within +-15 m/s",
                "e.g. --wind-enu-m-s 3 0 0 (3 m/s towards east)",
            )

        if self.faults is not None and not isinstance(self.faults, FaultConfig):
            raise ConfigError(
                "--fault",
                f"not a fault configuration: {self.faults!r}",
                "give KEY=VALUE items, e.g. --fault both.loss_pct=10",
            )
        if self.controller not in CONTROLLERS:
            raise ConfigError(
                "--controller",
                f"unknown controller {self.controller!r}",
                "choose from " + ", ".join(CONTROLLERS),
            )
        if self.preset not in PRESETS:
            raise ConfigError(
                "--preset", f"unknown preset {self.preset!r}", "choose from " + ", ".join(PRESETS)
            )
        if self.dynamics not in DYNAMICS:
            raise ConfigError("--dynamics", f"unknown dynamics {self.dynamics!r}", "choose jsbsim or rigid")
        if self.attitude_controller not in (None, "predictive", "px4"):
            raise ConfigError(
                "--attitude-controller",
                f"unknown attitude controller {self.attitude_controller!r}",
                "choose predictive or px4",
            )
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(
                "--duration",
                f"must be a positive number of seconds, got {self.duration_s!r}",
                "e.g. --duration 10",
            )
        if not (math.isfinite(self.timeout_s) and self.timeout_s > 0):
            raise ConfigError("--timeout", f"must be positive, got {self.timeout_s!r}")

    @property
    def plant_profile(self) -> str:
        """The SITL plant profile: as asked, else the one the preset was tuned on (paper for the
        paper and idealised presets, px4-sih for default)."""
        return resolve_preset_profile(self.preset, self.profile)[1]

    @property
    def preset_name(self) -> str:
        """The predictive-law preset in force (`__post_init__` has resolved a None already)."""
        return resolve_preset_profile(self.preset, self.profile)[0]

    @property
    def inner_controller(self) -> str:
        """The SITL's attitude loop: as asked, else PX4's on the px4-sih profile, else px4 for
        the PX4-style cascade (a whole PX4 stack), else the paper's predictive law."""
        if self.attitude_controller is not None:
            return self.attitude_controller
        if self.plant_profile == "px4-sih":
            return "px4"
        return "px4" if self.controller == "pid" else "predictive"

    @property
    def label(self) -> str:
        name = self.controller if self.preset == "default" else f"{self.controller}/{self.preset}"
        return name


class _CutTrajectory:
    """A trajectory cut at `duration_s` (the reference then rests where it was)."""

    def __init__(self, inner: Any, duration_s: float) -> None:
        self._inner = inner
        self.duration_s = min(float(inner.duration_s), duration_s)
        self.start_enu_m = inner.sample(0.0).p_enu_m
        self.end_enu_m = inner.sample(self.duration_s).p_enu_m
        self.waypoint_count = getattr(inner, "waypoint_count", 1)
        self.kind = str(getattr(inner, "kind", "cut"))

    @property
    def path_length_m(self) -> float:
        """The reference's arc length up to the cut (sampled every 10 ms; read by reports only)."""
        n = max(1, math.ceil(self.duration_s / 0.01))
        pts = [self._inner.sample(self.duration_s * k / n).p_enu_m for k in range(n + 1)]
        return sum(math.dist(a, b) for a, b in itertools.pairwise(pts))

    def sample(self, t_s: float) -> Reference:
        if t_s <= self.duration_s:
            return self._inner.sample(t_s)
        r = self._inner.sample(self.duration_s)
        return Reference(r.p_enu_m, yaw_enu_rad=r.yaw_enu_rad)

    def waypoint_index(self, t_s: float) -> int:
        fn = getattr(self._inner, "waypoint_index", None)
        return int(fn(min(t_s, self.duration_s))) if fn else 1


def load_sim_mission(name_or_path: str, duration_s: float | None = None):
    """A bundled mission by name or a mission file, optionally cut to `duration_s`."""
    mission = load_mission(name_or_path)
    if duration_s is not None and duration_s < mission.trajectory.duration_s:
        mission = dataclasses.replace(mission, trajectory=_CutTrajectory(mission.trajectory, duration_s))
    return mission
