"""The `offboard run --config FILE` file: controller, failsafe and take-off settings in one TOML.

    [controller]            # offboard.control.params.ControllerParams.from_dict
    preset = "default"
    [controller.position]
    h_s = 0.8
    hover_thrust_norm = 0.5 # used when the autopilot's MPC_THR_HOVER cannot be read

    [failsafe]              # offboard.daemon.supervisor.SupervisorConfig
    telemetry_timeout_s = 0.5
    battery_min_percent = 20.0
    battery_action = "land" # land | return | hold | none

    [takeoff]               # offboard.daemon.plan.TakeoffSettings
    climb_speed_m_s = 1.0
    horizontal_speed_m_s = 2.0

A file written for the control core alone (top-level ``preset`` / ``[position]`` /
``[attitude]``) is accepted as the controller settings. Unknown keys are a ConfigError naming the
dotted key and the known ones.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.control.params import ControllerParams, build_dataclass
from offboard.daemon.plan import TakeoffSettings
from offboard.daemon.supervisor import SupervisorConfig
from offboard.errors import ConfigError

_CONTROL_KEYS = ("preset", "position", "attitude")
_TABLES = ("controller", "failsafe", "takeoff")


@dataclass(frozen=True, slots=True)
class RunConfig:
    controller: ControllerParams | None = None
    failsafe: SupervisorConfig = field(default_factory=SupervisorConfig)
    takeoff: TakeoffSettings = field(default_factory=TakeoffSettings)


def run_config_from_dict(data: Mapping[str, Any], source: str = "config") -> RunConfig:
    if not isinstance(data, Mapping):
        raise ConfigError(source, "expected a table of settings", "see `offboard run --help`")
    flat_control = {k: data[k] for k in _CONTROL_KEYS if k in data}
    for key in data:
        if key not in _TABLES and key not in _CONTROL_KEYS:
            raise ConfigError(
                f"{source}: {key}", "unknown key", "known keys: " + ", ".join(_TABLES + _CONTROL_KEYS)
            )
    if flat_control and "controller" in data:
        raise ConfigError(
            f"{source}: controller",
            "given twice (a [controller] table and top-level " + ", ".join(flat_control) + ")",
            "keep one of them",
        )
    control_data = data.get("controller", flat_control or None)
    controller = (
        ControllerParams.from_dict(control_data, f"{source}: controller.")
        if control_data is not None
        else None
    )
    failsafe = build_dataclass(SupervisorConfig, data.get("failsafe", {}), f"{source}: failsafe.")
    takeoff = build_dataclass(TakeoffSettings, data.get("takeoff", {}), f"{source}: takeoff.")
    return RunConfig(controller, failsafe, takeoff)


def load_run_config(path: str | Path) -> RunConfig:
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except OSError as exc:
        raise ConfigError(str(path), f"cannot be read: {exc.strerror}", "check the --config path") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(path), f"is not valid TOML: {exc}", "fix the syntax") from None
    return run_config_from_dict(data, str(path))
