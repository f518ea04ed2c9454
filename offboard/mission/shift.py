"""A mission written in a shared frame, moved into one vehicle's local frame.

A fleet file's missions are in the fleet frame (ENU, metres); each vehicle flies in its own
local frame, whose origin is where it stands at start. `load_shifted_mission(path, origin)`
loads the file, subtracts `origin` (the vehicle's start in the fleet frame) from every
position in it (waypoints, zones, the trajectory's centre or start), then validates and routes
it as `load_mission` does. A geofence is relative to the local origin by definition
(max_distance_m, max_altitude_m) and cannot be moved: a fleet mission with one is refused.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from offboard.errors import MissionError
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone
from offboard.mission.assembly import assemble
from offboard.mission.limits import VehicleLimits
from offboard.mission.loader import parse_toml
from offboard.mission.model import Mission
from offboard.mission.spec import MissionSpec

Vec3 = tuple[float, float, float]


def _sub(p: Vec3, o: Vec3) -> Vec3:
    return (p[0] - o[0], p[1] - o[1], p[2] - o[2])


def shift_zone(zone: Zone, o: Vec3) -> Zone:
    """`zone` with every coordinate minus `o`."""
    if isinstance(zone, SphereZone):
        return dataclasses.replace(zone, center_enu_m=_sub(zone.center_enu_m, o))
    if isinstance(zone, CylinderZone):
        cx, cy = zone.center_enu_m
        return dataclasses.replace(
            zone,
            center_enu_m=(cx - o[0], cy - o[1]),
            z_min_m=zone.z_min_m - o[2],
            z_max_m=zone.z_max_m - o[2],
        )
    if isinstance(zone, PolygonZone):
        return dataclasses.replace(
            zone,
            vertices_enu_m=tuple((x - o[0], y - o[1]) for x, y in zone.vertices_enu_m),
            z_min_m=zone.z_min_m - o[2],
            z_max_m=zone.z_max_m - o[2],
        )
    raise TypeError(f"not a zone: {zone!r}")


def shift_spec(spec: MissionSpec, o: Vec3, source: str) -> MissionSpec:
    """A copy of `spec` with every position minus `o` (see the module docstring)."""
    if spec.geofence is not None:
        raise MissionError(
            source,
            "geofence",
            "a fleet vehicle's mission cannot have a [geofence] (it is relative to each vehicle's "
            "own origin); drop it from the mission file",
        )
    out = dataclasses.replace(
        spec,
        waypoints=[dataclasses.replace(w, position_enu_m=_sub(w.position_enu_m, o)) for w in spec.waypoints],
        zones=[shift_zone(z, o) for z in spec.zones],
        waypoint_items=list(spec.waypoint_items),
        zone_items=list(spec.zone_items),
        warnings=list(spec.warnings),
    )
    if spec.trajectory is not None:
        t = dict(spec.trajectory)
        for key in ("center_enu_m", "start_enu_m"):
            if key in t:
                t[key] = _sub(t[key], o)
        out.trajectory = t
    return out


def load_shifted_mission(
    path: str | Path, origin_enu_m: Vec3, limits: VehicleLimits | None = None
) -> Mission:
    """The TOML mission at `path`, its coordinates minus `origin_enu_m`, validated and routed."""
    p = Path(path)
    source = str(p)
    if p.suffix != ".toml":
        raise MissionError(source, "", "a fleet vehicle's mission must be a .toml mission file")
    try:
        text = p.read_text()
    except FileNotFoundError:
        raise MissionError(
            source, "", "no such mission file (paths are relative to the fleet file)"
        ) from None
    spec = shift_spec(parse_toml(text, source), origin_enu_m, source)
    return assemble(spec, source, limits or VehicleLimits())


__all__ = ["load_shifted_mission", "shift_spec", "shift_zone"]
