"""Controller parameters (both loops), the presets and their loading from TOML.

`ControllerParams.from_dict` / `load_params` reject unknown keys at any level with a ConfigError
naming the dotted key; the dataclass building itself is `offboard.control.fields.build_dataclass`.
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from offboard.control.attitude import AttitudeParams
from offboard.control.fields import (
    build_dataclass as build_dataclass,  # re-exported for offboard.daemon.config
)
from offboard.control.position import PositionParams
from offboard.errors import ConfigError
from offboard.geometry import SphereZone

#: The airframe docs/DESIGN.md's reference simulation used (kg m^2, body FLU): also the SITL default.
DEFAULT_INERTIA_KG_M2 = (0.029, 0.029, 0.055)
#: The paper's torque limit (N m, each axis).
PAPER_TORQUE_MAX_NM = (0.2, 0.2, 0.2)
#: The paper's minimum distance to a no-fly zone (m).
PAPER_ZONE_RADIUS_M = 5.0
#: The paper's no-fly zone centres (ENU, m), section 5.
PAPER_ZONE_CENTERS_ENU_M = ((0.9, 253.0, 75.0), (-1.0, 75.0, 23.0))


@dataclass(frozen=True, slots=True)
class ControllerParams:
    """Both loops' parameters. `preset` records the preset they started from."""

    position: PositionParams
    attitude: AttitudeParams
    preset: str = "custom"

    @classmethod
    def from_dict(cls, data: Any, prefix: str = "") -> ControllerParams:
        """From a mapping like a TOML file::

            preset = "default"          # or "paper": the starting point
            [position]                  # any PositionParams field overrides the preset
            h_s = 0.8
            [attitude]                  # any AttitudeParams field
            rho_s = 0.2

        Unknown keys (at any level) are a ConfigError naming the dotted key."""
        where = prefix.rstrip(".") or "controller"
        if not isinstance(data, Mapping):
            raise ConfigError(
                where, f"expected a table, got {type(data).__name__}", "write [position] / [attitude] tables"
            )
        known = ("preset", "position", "attitude")
        for key in data:
            if key not in known:
                raise ConfigError(f"{prefix}{key}", "unknown key", "known keys: " + ", ".join(known))
        name = data.get("preset", "default")
        if name not in PRESETS:
            raise ConfigError(
                f"{prefix}preset", f"{name!r} is not a preset", "use one of: " + ", ".join(sorted(PRESETS))
            )
        base = PRESETS[name]
        pos = _override(base.position, data.get("position", {}), f"{prefix}position.")
        att = _override(base.attitude, data.get("attitude", {}), f"{prefix}attitude.")
        return cls(
            pos, att, name if "position" not in data and "attitude" not in data else f"{name}+overrides"
        )


def _override(base: Any, data: Any, prefix: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(
            prefix.rstrip("."), f"expected a table, got {type(data).__name__}", "write it as a TOML table"
        )
    current = {f.name: getattr(base, f.name) for f in dataclasses.fields(base) if f.init}
    for key in data:
        if key not in current:
            raise ConfigError(f"{prefix}{key}", "unknown key", "known keys: " + ", ".join(sorted(current)))
    current.update(data)
    return build_dataclass(type(base), current, prefix)


def load_params(path: str) -> ControllerParams:
    """Read a TOML file (see `ControllerParams.from_dict`); errors name the file and key."""
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(path, f"cannot be read: {exc.strerror}", "check the --config path") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, f"is not valid TOML: {exc}", "fix the syntax") from None
    return ControllerParams.from_dict(data)


def paper_zones() -> tuple[SphereZone, ...]:
    """The paper's two spherical no-fly zones (D = 5 m) as `SphereZone`s."""
    return tuple(
        SphereZone(c, PAPER_ZONE_RADIUS_M, f"paper_obs{i + 1}")
        for i, c in enumerate(PAPER_ZONE_CENTERS_ENU_M)
    )


#: The paper's values (section 5): h = 0.1 s, rho = 1.1 s, |tau| <= 0.2 N m, one-step zones.
#: Reproduces the paper's setting; in closed loop on a real airframe model it is unstable (the
#: inner loop is 11x slower than the outer one), see README "Control core".
PAPER = ControllerParams(
    PositionParams(h_s=0.1, zone_mode="one_step"),
    AttitudeParams(rho_s=1.1, inertia_kg_m2=DEFAULT_INERTIA_KG_M2, torque_max_nm=PAPER_TORQUE_MAX_NM),
    "paper",
)

#: Defaults chosen by closed-loop measurement on the real PX4 (SITL with SIH, PX4 main 752ecd3d)
#: and on the px4-sih profile calibrated against it (README "Tracking on a real PX4"). The dead time
#: and lag are what the daemon sees on the real PX4: its commanded tilt against the tilt it then
#: reports, fitted in its own flight logs, is a 105-115 ms dead time and a 0.14-0.15 s first-order
#: lag (the recorded attitude steps' 45 ms is PX4's share; telemetry and setpoint transport and
#: PX4's scheduling add the rest). PX4's EKF2 velocity drifts from its own position's derivative
#: by 0.1-0.3 m/s in flight, so the law takes its velocity consistent with the position
#: (velocity_bias_rad_s); the drag starts from SIH's 1 N/(m/s) per kg and adapts. h = 0.22 s: the
#: shortest prediction with margin (on the calibrated plant the error doubles below 0.15 s).
DEFAULT = ControllerParams(
    PositionParams(
        h_s=0.22,
        zone_mode="barrier",
        barrier_omega_rad_s=1.0,
        barrier_braking_m_s2=4.0,
        barrier_omega_max_rad_s=4.0,
        zone_margin_m=0.2,
        lag_tau_s=0.145,
        delay_s=0.115,
        observer_bandwidth_rad_s=4.0,
        drag_per_s=1.0,
        drag_adapt=20.0,
        velocity_bias_rad_s=20.0,
    ),
    AttitudeParams(rho_s=0.2, inertia_kg_m2=DEFAULT_INERTIA_KG_M2, torque_max_nm=PAPER_TORQUE_MAX_NM),
    "default",
)
#: The law tuned on the paper's idealised plant (`sitl --profile paper`: a near-instant attitude
#: loop, no drag, the true state): the paper's relative-degree-2 law, h = 0.8 s, exponential
#: barrier w = 1 rad/s (README "Control core"). The offset-free DEFAULT assumes a PX4-like inner
#: loop (lag 0.13 s, 45 ms dead time); on the paper's torque-limited airframe it is too fast.
IDEALISED = ControllerParams(
    PositionParams(h_s=0.8, zone_mode="barrier", barrier_omega_rad_s=1.0),
    AttitudeParams(rho_s=0.2, inertia_kg_m2=DEFAULT_INERTIA_KG_M2, torque_max_nm=PAPER_TORQUE_MAX_NM),
    "idealised",
)

PRESETS: dict[str, ControllerParams] = {"default": DEFAULT, "idealised": IDEALISED, "paper": PAPER}

#: the plant profile each preset was tuned on (`offboard sim`: a preset given alone picks it)
PRESET_PROFILE = {"default": "px4-sih", "idealised": "paper", "paper": "paper"}
#: the preset for a plant profile given alone
PROFILE_PRESET = {"px4-sih": "default", "paper": "idealised"}


def resolve_preset_profile(preset: str | None, profile: str | None) -> tuple[str, str]:
    """(preset, plant profile) of a run: each given one wins; one given alone picks the other it
    was tuned with (preset default <-> px4-sih, idealised/paper -> paper, profile paper ->
    idealised); neither: default on px4-sih."""
    if preset is None:
        preset = PROFILE_PRESET.get(profile or "px4-sih", "default")
    if profile is None:
        profile = PRESET_PROFILE.get(preset, "px4-sih")
    return preset, profile
