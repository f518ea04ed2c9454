"""Mission data types (frozen): waypoints, geofence, the assembled `Mission`."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from offboard.control.types import Reference
from offboard.frames import Vec3
from offboard.geometry import CylinderZone, PolygonZone, Zone, signed_distance
from offboard.mission.limits import VehicleLimits
from offboard.mission.routing import Detour


class Trajectory(Protocol):
    """What the daemon flies: see `offboard.mission.trajectory` (read-only members: plain
    attributes, class attributes and properties all satisfy them)."""

    @property
    def kind(self) -> str: ...

    @property
    def duration_s(self) -> float: ...

    @property
    def start_enu_m(self) -> Vec3: ...

    @property
    def end_enu_m(self) -> Vec3: ...

    @property
    def path_length_m(self) -> float: ...

    @property
    def waypoint_count(self) -> int: ...

    def sample(self, t_s: float) -> Reference: ...

    def waypoint_index(self, t_s: float) -> int: ...


@dataclass(frozen=True, slots=True)
class Waypoint:
    """A mission waypoint in ENU. `speed_m_s`: cruise speed of the leg that ends here (None: the
    mission's default); `hold_s`: hover time here; `yaw_enu_rad`: heading on the legs to this
    waypoint and while holding (None: along-track)."""

    position_enu_m: Vec3
    speed_m_s: float | None = None
    hold_s: float = 0.0
    yaw_enu_rad: float | None = None


@dataclass(frozen=True, slots=True)
class Geofence:
    """Where the vehicle may be. `max_distance_m`: horizontal distance from the local origin;
    `max_altitude_m`: height above the origin (z up); `inclusion`: horizontal areas (cylinders or
    polygon prisms, as from a QGroundControl plan); when any are given the vehicle must be inside
    at least one. Any field may be absent (None / empty)."""

    max_distance_m: float | None = None
    max_altitude_m: float | None = None
    inclusion: tuple[CylinderZone | PolygonZone, ...] = ()

    def breach(self, p_enu_m: Sequence[float]) -> str | None:
        """None when `p_enu_m` is inside the fence, else a sentence saying which limit it breaks."""
        dist = math.hypot(p_enu_m[0], p_enu_m[1])
        if self.max_distance_m is not None and dist > self.max_distance_m:
            return f"{dist:.1f} m from the origin, beyond geofence.max_distance_m = {self.max_distance_m:g}"
        if self.max_altitude_m is not None and p_enu_m[2] > self.max_altitude_m:
            return f"{p_enu_m[2]:.1f} m up, above geofence.max_altitude_m = {self.max_altitude_m:g}"
        if self.inclusion:
            # horizontal test: the inclusion areas of a plan have no height
            if not any(
                signed_distance(z, (p_enu_m[0], p_enu_m[1], 0.5 * (z.z_min_m + z.z_max_m)))[0] <= 0.0
                for z in self.inclusion
            ):
                return "outside every geofence inclusion area"
        return None

    def contains(self, p_enu_m: Sequence[float]) -> bool:
        return self.breach(p_enu_m) is None


@dataclass(frozen=True)
class Mission:
    """A validated, routed mission (everything ENU, SI units). See `offboard.mission`."""

    name: str
    source: str
    frame: str
    trajectory: Trajectory
    zones: tuple[Zone, ...] = ()
    waypoints: tuple[Waypoint, ...] = ()
    trajectory_spec: dict[str, Any] | None = None
    on_complete: str = "hold"
    geofence: Geofence | None = None
    route: bool = True
    margin_m: float = 1.0
    corner_cut_m: float = 0.5
    speed_m_s: float = 5.0
    accel_m_s2: float | None = None
    detours: tuple[Detour, ...] = ()
    path_enu_m: tuple[Vec3, ...] = ()
    limits: VehicleLimits = field(default_factory=VehicleLimits)
    warnings: tuple[str, ...] = ()

    @property
    def start_enu_m(self) -> Vec3:
        """Where the vehicle is at t = 0 (at rest): the daemon takes off to here first."""
        return self.trajectory.start_enu_m

    @property
    def end_enu_m(self) -> Vec3:
        return self.trajectory.end_enu_m

    @property
    def duration_s(self) -> float:
        return self.trajectory.duration_s

    @property
    def waypoint_count(self) -> int:
        return self.trajectory.waypoint_count

    @property
    def kind(self) -> str:
        return self.trajectory.kind

    def sample(self, t_s: float) -> Reference:
        """The reference at mission time `t_s` (s after the start point was reached)."""
        return self.trajectory.sample(t_s)

    def waypoint_index(self, t_s: float) -> int:
        """1-based waypoint being flown to at `t_s` (for a "waypoint i/n" status line)."""
        return self.trajectory.waypoint_index(t_s)
