"""Supervisor: decides when a flight must stop, and what to ask the autopilot for.

Pure: every check is given the times it needs. Each decision is a `Failsafe` with the reason, the
action (``hold`` = AUTO.LOITER, ``land`` = AUTO.LAND, ``return`` = AUTO.RTL, ``none``) and a
sentence for the log. The daemon hands it to the protocol, which stops streaming and asks PX4.

* Telemetry lost: no valid state sample for more than `telemetry_timeout_s` (0.5 s, wall clock)
  while streaming -> hold. (PX4's own offboard-loss failsafe, COM_OF_LOSS_T = 1 s, would follow
  when our setpoints stop; asking for hold first keeps the vehicle where it is.)
* Link lost: no autopilot HEARTBEAT for `heartbeat_timeout_s` (3 s) -> hold (best effort).
* Constraint infeasible: the controller reports the no-fly-zone constraints infeasible for
  `infeasible_hold_s` (vehicle time, default 0.1 s: one bad step is not enough) -> hold.
* Geofence: the vehicle's position outside the mission's geofence -> hold.
* Low battery: remaining charge below `battery_min_percent` for `battery_debounce_s` (wall) ->
  `battery_action` (land by default; return or hold on request).
* Stale fence: a new fence_id announced by the autopilot and still not in force after
  `fence_stale_s` (10 s, wall: its re-downloads keep failing) -> hold (the daemon's
  `LiveFence`, on `offboard.link.plan_watch.PlanWatcher.stale_s`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.errors import ConfigError
from offboard.link.protocol import ACTION_MODES, ExitReason

BATTERY_ACTIONS = tuple(ACTION_MODES) + ("none",)


@dataclass(frozen=True, slots=True)
class Failsafe:
    reason: ExitReason
    action: str
    detail: str


@dataclass(frozen=True, slots=True)
class SupervisorConfig:
    telemetry_timeout_s: float = 0.5
    heartbeat_timeout_s: float = 3.0
    infeasible_hold_s: float = 0.1
    battery_min_percent: float = 20.0
    battery_debounce_s: float = 2.0
    battery_action: str = "land"
    #: a new fence announced and not downloaded for this long: hold (the fence in force is stale)
    fence_stale_s: float = 10.0

    def __post_init__(self) -> None:
        for name in ("telemetry_timeout_s", "heartbeat_timeout_s", "battery_debounce_s", "fence_stale_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(name, f"{value!r} is not a positive number", "give a time in seconds > 0")
        if not (isinstance(self.infeasible_hold_s, (int, float)) and self.infeasible_hold_s >= 0):
            raise ConfigError(
                "infeasible_hold_s",
                f"{self.infeasible_hold_s!r} is not a time >= 0",
                "give seconds, 0 = hold at the first infeasible step",
            )
        if not (
            isinstance(self.battery_min_percent, (int, float)) and 0.0 <= self.battery_min_percent <= 100.0
        ):
            raise ConfigError(
                "battery_min_percent",
                f"{self.battery_min_percent!r} is not in [0, 100]",
                "give a percentage, 0 disables the check",
            )
        if self.battery_action not in BATTERY_ACTIONS:
            raise ConfigError(
                "battery_action",
                f"{self.battery_action!r} is not known",
                "use one of " + ", ".join(BATTERY_ACTIONS),
            )


class Supervisor:
    def __init__(self, config: SupervisorConfig = SupervisorConfig()) -> None:
        self.cfg = config
        self.last_state_s: float | None = None
        self.last_heartbeat_s: float | None = None
        self._infeasible_since_t_s: float | None = None
        self._battery_low_since_s: float | None = None
        self.battery_percent: float | None = None

    def state_received(self, now_s: float) -> None:
        self.last_state_s = now_s

    def heartbeat_received(self, now_s: float) -> None:
        self.last_heartbeat_s = now_s

    def check_link(self, now_s: float, streaming: bool) -> Failsafe | None:
        """Telemetry and heartbeat freshness (wall clock)."""
        if streaming and self.last_state_s is not None:
            age = now_s - self.last_state_s
            if age > self.cfg.telemetry_timeout_s:
                return Failsafe(
                    ExitReason.TELEMETRY_LOST,
                    "hold",
                    f"no valid state sample for {age:.2f} s (limit {self.cfg.telemetry_timeout_s:g} s)",
                )
        if self.last_heartbeat_s is not None:
            age = now_s - self.last_heartbeat_s
            if age > self.cfg.heartbeat_timeout_s:
                return Failsafe(
                    ExitReason.TELEMETRY_LOST,
                    "hold",
                    f"no autopilot heartbeat for {age:.2f} s (limit {self.cfg.heartbeat_timeout_s:g} s)",
                )
        return None

    def check_control(self, t_s: float, infeasible: bool, geofence_breach: str | None) -> Failsafe | None:
        """After each control step in flight (vehicle time `t_s`); `geofence_breach` is the
        mission geofence's sentence for the current position (None: inside)."""
        if geofence_breach is not None:
            return Failsafe(ExitReason.GEOFENCE, "hold", f"geofence breached: {geofence_breach}")
        if not infeasible:
            self._infeasible_since_t_s = None
            return None
        if self._infeasible_since_t_s is None:
            self._infeasible_since_t_s = t_s
        duration = t_s - self._infeasible_since_t_s
        if duration >= self.cfg.infeasible_hold_s:
            return Failsafe(
                ExitReason.INFEASIBLE,
                "hold",
                f"the no-fly-zone constraints were infeasible for {duration:.2f} s",
            )
        return None

    def battery(self, remaining_percent: float, now_s: float, flying: bool) -> Failsafe | None:
        """A battery report (SYS_STATUS / BATTERY_STATUS battery_remaining; < 0 = unknown)."""
        if remaining_percent < 0 or not math.isfinite(remaining_percent):
            return None
        self.battery_percent = remaining_percent
        if remaining_percent >= self.cfg.battery_min_percent:
            self._battery_low_since_s = None
            return None
        if self._battery_low_since_s is None:
            self._battery_low_since_s = now_s
        if (
            flying
            and now_s - self._battery_low_since_s >= self.cfg.battery_debounce_s
            and self.cfg.battery_action != "none"
        ):
            return Failsafe(
                ExitReason.LOW_BATTERY,
                self.cfg.battery_action,
                f"battery at {remaining_percent:g} % (below {self.cfg.battery_min_percent:g} %)",
            )
        return None
