"""Mission loading: the native TOML format and its validation, then assembly (routing, reference).

Every problem raises `offboard.errors.MissionError(source, item, problem)`: `source` is the file,
`item` the key path (0-based indices, e.g. ``waypoints[3].position_m``) and `problem` says what is
wrong and how to fix it. The TOML keys are documented in README.md ("Missions") and in
`offboard.mission`.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from collections.abc import Set as AbstractSet
from pathlib import Path
from typing import Any

from offboard.control.types import Reference
from offboard.errors import ConfigError, MissionError
from offboard.frames import Vec3, deg_to_rad, ned_to_enu, yaw_enu_from_ned
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone, signed_distance
from offboard.mission.bundled import bundled_mission_names, bundled_mission_path
from offboard.mission.limits import VehicleLimits
from offboard.mission.model import Geofence, Mission, Trajectory, Waypoint
from offboard.mission.parametric import HelixTrajectory, LemniscateTrajectory, LineTrajectory, StepTrajectory
from offboard.mission.qgc import parse_plan
from offboard.mission.routing import Detour, NoPathError, route, segment_clearance
from offboard.mission.spec import (
    ALL_ALTITUDES_M,
    MAX_MAGNITUDE,
    MissionSpec,
)
from offboard.mission.trajectory import PathVertex, WaypointTrajectory

FRAMES = ("enu", "ned")
ON_COMPLETE = ("hold", "land")
ZONE_KINDS = ("sphere", "cylinder", "polygon")
TRAJECTORY_KINDS = ("helix", "lemniscate", "line", "step")

TOP_KEYS = {
    "name",
    "frame",
    "on_complete",
    "route",
    "margin_m",
    "corner_cut_m",
    "speed_m_s",
    "accel_m_s2",
    "start_m",
    "waypoints",
    "zones",
    "trajectory",
    "geofence",
}
WAYPOINT_KEYS = {"position_m", "speed_m_s", "hold_s", "yaw_deg"}
ZONE_KEYS = {
    "sphere": {"kind", "name", "center_m", "radius_m"},
    "cylinder": {"kind", "name", "center_m", "radius_m", "z_range_m"},
    "polygon": {"kind", "name", "vertices_m", "z_range_m"},
}
TRAJECTORY_KEYS = {
    "helix": (
        {"kind", "center_m", "radius_m", "speed_m_s", "duration_s"},
        {"climb_m_s", "ramp_s", "yaw_deg"},
    ),
    "lemniscate": ({"kind", "center_m", "radius_m", "speed_m_s", "duration_s"}, {"ramp_s", "yaw_deg"}),
    "line": ({"kind", "start_m", "velocity_m_s", "duration_s"}, {"ramp_s", "yaw_deg"}),
    "step": ({"kind", "start_m", "step_m", "step_at_s", "duration_s"}, {"yaw_deg"}),
}
GEOFENCE_KEYS = {"max_distance_m", "max_altitude_m", "circles", "polygons"}

#: Sampling step of the reference when checking clearance, limits and the geofence.
CHECK_DT_S = 0.02


# ---------------------------------------------------------------------------------------------
# Field readers
# ---------------------------------------------------------------------------------------------


class _Reader:
    def __init__(self, source: str) -> None:
        self.source = source

    def error(self, item: str, problem: str) -> MissionError:
        return MissionError(self.source, item, problem)

    def table(
        self, obj: Any, item: str, allowed: AbstractSet[str], required: AbstractSet[str] = frozenset()
    ) -> Mapping[str, Any]:
        if not isinstance(obj, Mapping):
            raise self.error(item, f"expected a table, got {_show(obj)}")
        for key in obj:
            if key not in allowed:
                raise self.error(
                    f"{item}.{key}" if item else key,
                    f"unknown key (allowed here: {', '.join(sorted(allowed))})",
                )
        for key in sorted(required):
            if key not in obj:
                raise self.error(f"{item}.{key}" if item else key, "missing (this key is required)")
        return obj

    def number(
        self, value: Any, item: str, *, positive: bool = False, nonneg: bool = False, unit: str = ""
    ) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(item, f"expected a number{unit and ' in ' + unit}, got {_show(value)}")
        x = float(value)
        if not math.isfinite(x):
            raise self.error(item, f"{value} is not a finite number (NaN and inf are not allowed)")
        if abs(x) > MAX_MAGNITUDE:
            raise self.error(item, f"{x:g} is implausibly large (|value| <= {MAX_MAGNITUDE:g})")
        if positive and not x > 0.0:
            raise self.error(item, f"{x:g} must be positive")
        if nonneg and x < 0.0:
            raise self.error(item, f"{x:g} must not be negative")
        return x

    def vector(self, value: Any, n: int, item: str) -> tuple[float, ...]:
        if not isinstance(value, (list, tuple)):
            raise self.error(item, f"expected a list of {n} numbers, got {_show(value)}")
        if len(value) != n:
            raise self.error(item, f"has {len(value)} components, expected {n}")
        return tuple(self.number(v, f"{item}[{i}]") for i, v in enumerate(value))

    def choice(self, value: Any, item: str, options: Sequence[str]) -> str:
        if value not in options:
            raise self.error(item, f"{_show(value)} is not one of {', '.join(map(repr, options))}")
        return str(value)  # one of the (str) options

    def boolean(self, value: Any, item: str) -> bool:
        if not isinstance(value, bool):
            raise self.error(item, f"expected true or false, got {_show(value)}")
        return value


def _show(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


class _Frame:
    """Converts the file's coordinates to ENU."""

    def __init__(self, frame: str) -> None:
        self.ned = frame == "ned"

    def p3(self, v: Sequence[float]) -> Vec3:
        return ned_to_enu(v) if self.ned else (float(v[0]), float(v[1]), float(v[2]))

    def p2(self, v: Sequence[float]) -> tuple[float, float]:
        return (float(v[1]), float(v[0])) if self.ned else (float(v[0]), float(v[1]))

    def z_range(self, lo: float, hi: float) -> tuple[float, float]:
        return (-hi, -lo) if self.ned else (lo, hi)

    def yaw(self, yaw_deg: float) -> float:
        rad = deg_to_rad(yaw_deg)
        return yaw_enu_from_ned(rad) if self.ned else rad


# ---------------------------------------------------------------------------------------------
# TOML
# ---------------------------------------------------------------------------------------------


def parse_toml(text: str, source: str) -> MissionSpec:
    """Parse and check the native TOML format (no routing yet)."""
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise MissionError(source, "", f"not valid TOML: {exc}") from None
    return parse_document(doc, source)


def parse_document(doc: Mapping[str, Any], source: str) -> MissionSpec:
    """Check a decoded TOML document (nested dicts/lists) and resolve its frame."""
    rd = _Reader(source)
    rd.table(doc, "", TOP_KEYS, {"frame"})
    frame = rd.choice(doc["frame"], "frame", FRAMES)
    fr = _Frame(frame)
    spec = MissionSpec(name=str(doc.get("name", Path(source).stem)), frame=frame)
    if "name" in doc and not isinstance(doc["name"], str):
        raise rd.error("name", f"expected a string, got {_show(doc['name'])}")
    if "on_complete" in doc:
        spec.on_complete = rd.choice(doc["on_complete"], "on_complete", ON_COMPLETE)
    if "route" in doc:
        spec.route = rd.boolean(doc["route"], "route")
    if "margin_m" in doc:
        spec.margin_m = rd.number(doc["margin_m"], "margin_m", nonneg=True, unit="m")
    if "corner_cut_m" in doc:
        spec.corner_cut_m = rd.number(doc["corner_cut_m"], "corner_cut_m", nonneg=True, unit="m")
    if "speed_m_s" in doc:
        spec.speed_m_s = rd.number(doc["speed_m_s"], "speed_m_s", positive=True, unit="m/s")
    if "accel_m_s2" in doc:
        spec.accel_m_s2 = rd.number(doc["accel_m_s2"], "accel_m_s2", positive=True, unit="m/s^2")

    has_wp, has_traj = "waypoints" in doc, "trajectory" in doc
    if has_wp and has_traj:
        raise rd.error("trajectory", "a mission has either [[waypoints]] or a [trajectory], not both")
    if not has_wp and not has_traj:
        raise rd.error("", "empty mission: give [[waypoints]] (at least one) or a [trajectory]")
    if has_wp:
        wps = doc["waypoints"]
        if not isinstance(wps, list) or not all(isinstance(w, Mapping) for w in wps):
            raise rd.error("waypoints", "expected an array of tables ([[waypoints]])")
        if not wps:
            raise rd.error("waypoints", "empty mission: give at least one waypoint")
        if "start_m" in doc:
            start = fr.p3(rd.vector(doc["start_m"], 3, "start_m"))
            spec.waypoints.append(Waypoint(start))
            spec.waypoint_items.append("start_m")
        for i, w in enumerate(wps):
            item = f"waypoints[{i}]"
            rd.table(w, item, WAYPOINT_KEYS, {"position_m"})
            pos = fr.p3(rd.vector(w["position_m"], 3, f"{item}.position_m"))
            speed = (
                rd.number(w["speed_m_s"], f"{item}.speed_m_s", positive=True, unit="m/s")
                if "speed_m_s" in w
                else None
            )
            hold = rd.number(w["hold_s"], f"{item}.hold_s", nonneg=True, unit="s") if "hold_s" in w else 0.0
            yaw = fr.yaw(rd.number(w["yaw_deg"], f"{item}.yaw_deg", unit="deg")) if "yaw_deg" in w else None
            spec.waypoints.append(Waypoint(pos, speed, hold, yaw))
            spec.waypoint_items.append(item)
    else:
        if "start_m" in doc:
            raise rd.error(
                "start_m",
                "only a waypoint mission takes start_m (a [trajectory] starts at its own initial point)",
            )
        spec.trajectory = _parse_trajectory(rd, fr, doc["trajectory"])

    zones = doc.get("zones", [])
    if not isinstance(zones, list) or not all(isinstance(z, Mapping) for z in zones):
        raise rd.error("zones", "expected an array of tables ([[zones]])")
    for i, z in enumerate(zones):
        spec.zones.append(_parse_zone(rd, fr, z, f"zones[{i}]"))
        spec.zone_items.append(f"zones[{i}]")
    if "geofence" in doc:
        spec.geofence = _parse_geofence(rd, fr, doc["geofence"])
    return spec


def _parse_zone(rd: _Reader, fr: _Frame, z: Mapping[str, Any], item: str) -> Zone:
    if "kind" not in z:
        raise rd.error(f"{item}.kind", f"missing (one of {', '.join(map(repr, ZONE_KINDS))})")
    kind = rd.choice(z["kind"], f"{item}.kind", ZONE_KINDS)
    allowed = ZONE_KEYS[kind]
    rd.table(z, item, allowed, allowed - {"name"})
    name = z.get("name", item)
    if not isinstance(name, str):
        raise rd.error(f"{item}.name", f"expected a string, got {_show(name)}")
    try:
        if kind == "sphere":
            c = fr.p3(rd.vector(z["center_m"], 3, f"{item}.center_m"))
            r = rd.number(z["radius_m"], f"{item}.radius_m", positive=True, unit="m")
            return SphereZone(c, r, name)
        lo, hi = rd.vector(z["z_range_m"], 2, f"{item}.z_range_m")
        if not hi > lo:
            raise rd.error(
                f"{item}.z_range_m",
                f"[{lo:g}, {hi:g}]: the second value must be above "
                "the first ([zmin, zmax] in the mission's frame)",
            )
        zlo, zhi = fr.z_range(lo, hi)
        if kind == "cylinder":
            c2 = fr.p2(rd.vector(z["center_m"], 2, f"{item}.center_m"))
            r = rd.number(z["radius_m"], f"{item}.radius_m", positive=True, unit="m")
            return CylinderZone(c2, r, zlo, zhi, name)
        raw = z["vertices_m"]
        if not isinstance(raw, list) or len(raw) < 3:
            raise rd.error(f"{item}.vertices_m", f"expected at least 3 [x, y] vertices, got {_show(raw)}")
        verts = tuple(fr.p2(rd.vector(v, 2, f"{item}.vertices_m[{j}]")) for j, v in enumerate(raw))
        return PolygonZone(verts, zlo, zhi, name)
    except ConfigError as exc:
        field_name = {"vertices_enu_m": "vertices_m", "center_enu_m": "center_m"}.get(
            exc.field.split("[")[0], exc.field
        )
        raise rd.error(
            f"{item}.{field_name}", f"{exc.problem} ({exc.fix})" if exc.fix else exc.problem
        ) from None


def _parse_trajectory(rd: _Reader, fr: _Frame, t: Any) -> dict[str, Any]:
    if not isinstance(t, Mapping):
        raise rd.error("trajectory", f"expected a table, got {_show(t)}")
    if "kind" not in t:
        raise rd.error("trajectory.kind", f"missing (one of {', '.join(map(repr, TRAJECTORY_KINDS))})")
    kind = rd.choice(t["kind"], "trajectory.kind", TRAJECTORY_KINDS)
    required, optional = TRAJECTORY_KEYS[kind]
    rd.table(t, "trajectory", required | optional, required)
    out: dict[str, Any] = {"kind": kind}

    def num(key: str, *, positive: bool = False, nonneg: bool = False, unit: str = "") -> float:
        return rd.number(t[key], f"trajectory.{key}", positive=positive, nonneg=nonneg, unit=unit)

    out["duration_s"] = num("duration_s", positive=True, unit="s")
    if "yaw_deg" in t:
        out["yaw_enu_rad"] = fr.yaw(num("yaw_deg", unit="deg"))
    if "ramp_s" in t:
        out["ramp_s"] = num("ramp_s", nonneg=True, unit="s")
        if 2.0 * out["ramp_s"] > out["duration_s"]:
            raise rd.error(
                "trajectory.ramp_s",
                f"{out['ramp_s']:g} s is more than half of duration_s "
                f"= {out['duration_s']:g} s (the ramp is applied at both ends)",
            )
    if kind in ("helix", "lemniscate"):
        out["center_enu_m"] = fr.p3(rd.vector(t["center_m"], 3, "trajectory.center_m"))
        out["radius_m"] = num("radius_m", nonneg=(kind == "helix"), positive=(kind == "lemniscate"), unit="m")
        out["speed_m_s"] = num("speed_m_s", nonneg=True, unit="m/s")
        if kind == "helix":
            out["climb_m_s"] = num("climb_m_s", unit="m/s") if "climb_m_s" in t else 0.0
            if out["radius_m"] == 0.0 and out["climb_m_s"] == 0.0:
                raise rd.error(
                    "trajectory.climb_m_s",
                    "a helix of radius 0 needs a climb rate (it is a vertical line), else it does not move",
                )
            if out["radius_m"] > 0.0 and out["speed_m_s"] == 0.0:
                raise rd.error("trajectory.speed_m_s", "must be positive for a helix of radius > 0")
        elif out["speed_m_s"] == 0.0:
            raise rd.error("trajectory.speed_m_s", "must be positive")
    elif kind == "line":
        out["start_enu_m"] = fr.p3(rd.vector(t["start_m"], 3, "trajectory.start_m"))
        out["velocity_enu_m_s"] = fr.p3(rd.vector(t["velocity_m_s"], 3, "trajectory.velocity_m_s"))
        if out["velocity_enu_m_s"] == (0.0, 0.0, 0.0):
            raise rd.error("trajectory.velocity_m_s", "is zero: the line does not move")
    else:  # step
        out["start_enu_m"] = fr.p3(rd.vector(t["start_m"], 3, "trajectory.start_m"))
        out["step_enu_m"] = fr.p3(rd.vector(t["step_m"], 3, "trajectory.step_m"))
        out["step_at_s"] = num("step_at_s", nonneg=True, unit="s")
        if out["step_at_s"] >= out["duration_s"]:
            raise rd.error(
                "trajectory.step_at_s",
                f"{out['step_at_s']:g} s is not before duration_s = {out['duration_s']:g} s",
            )
    return out


def _parse_geofence(rd: _Reader, fr: _Frame, g: Any) -> Geofence:
    rd.table(g, "geofence", GEOFENCE_KEYS)
    if not g:
        raise rd.error("geofence", "empty: give max_distance_m, max_altitude_m, circles or polygons")
    dist = (
        rd.number(g["max_distance_m"], "geofence.max_distance_m", positive=True, unit="m")
        if "max_distance_m" in g
        else None
    )
    alt = (
        rd.number(g["max_altitude_m"], "geofence.max_altitude_m", positive=True, unit="m")
        if "max_altitude_m" in g
        else None
    )
    areas: list[CylinderZone | PolygonZone] = []
    for key in ("circles", "polygons"):
        entries = g.get(key, [])
        if not isinstance(entries, list):
            raise rd.error(f"geofence.{key}", "expected an array of tables")
        for i, e in enumerate(entries):
            item = f"geofence.{key}[{i}]"
            try:
                if key == "circles":
                    rd.table(e, item, {"center_m", "radius_m", "name"}, {"center_m", "radius_m"})
                    areas.append(
                        CylinderZone(
                            fr.p2(rd.vector(e["center_m"], 2, f"{item}.center_m")),
                            rd.number(e["radius_m"], f"{item}.radius_m", positive=True),
                            *ALL_ALTITUDES_M,
                            str(e.get("name", item)),
                        )
                    )
                else:
                    rd.table(e, item, {"vertices_m", "name"}, {"vertices_m"})
                    raw = e["vertices_m"]
                    if not isinstance(raw, list) or len(raw) < 3:
                        raise rd.error(f"{item}.vertices_m", "expected at least 3 [x, y] vertices")
                    areas.append(
                        PolygonZone(
                            tuple(
                                fr.p2(rd.vector(v, 2, f"{item}.vertices_m[{j}]")) for j, v in enumerate(raw)
                            ),
                            *ALL_ALTITUDES_M,
                            str(e.get("name", item)),
                        )
                    )
            except ConfigError as exc:
                raise rd.error(item, exc.problem) from None
    return Geofence(dist, alt, tuple(areas))


# ---------------------------------------------------------------------------------------------
# Assembly: semantic checks, routing, the reference
# ---------------------------------------------------------------------------------------------


def _zone_label(zone: Zone) -> str:
    return f"'{zone.name}'"


def _fmt(p: Sequence[float]) -> str:
    return "(" + ", ".join(f"{c:.2f}" for c in p) + ")"


def assemble(spec: MissionSpec, source: str, limits: VehicleLimits) -> Mission:
    """Validate a parsed mission against the zones, geofence and limits, route it and build its
    reference."""
    rd = _Reader(source)
    zones = tuple(spec.zones)
    accel = _plan_accel(rd, spec, limits)
    warnings = list(spec.warnings)
    # the Mission fields both kinds share (the values are of as many types as the fields)
    common: dict[str, Any] = dict(
        name=spec.name,
        source=source,
        frame=spec.frame,
        zones=zones,
        on_complete=spec.on_complete,
        geofence=spec.geofence,
        route=spec.route,
        margin_m=spec.margin_m,
        corner_cut_m=spec.corner_cut_m,
        speed_m_s=spec.speed_m_s,
        accel_m_s2=spec.accel_m_s2,
        limits=limits,
    )
    if spec.trajectory is not None:
        ptraj = _build_parametric(rd, spec.trajectory)
        _check_parametric(rd, spec, spec.trajectory, ptraj, limits, warnings)
        return Mission(
            trajectory=ptraj, trajectory_spec=dict(spec.trajectory), warnings=tuple(warnings), **common
        )

    wps = spec.waypoints
    for i in range(len(wps)):
        _check_waypoint(rd, spec, zones, limits, i)
    legs, detours = _route_legs(rd, spec, zones)
    vertices, leg_speeds, leg_wps = _path_vertices(spec, legs)
    _check_detours_in_fence(rd, spec, detours)
    caps = _corner_caps(vertices, zones, spec)
    traj = WaypointTrajectory(
        vertices,
        leg_speeds,
        leg_wps,
        caps,
        accel_m_s2=accel,
        jerk_m_s3=limits.plan_jerk_m_s3,
        max_climb_m_s=limits.max_climb_m_s,
        max_descent_m_s=limits.max_descent_m_s,
        yaw_rate_rad_s=limits.max_yaw_rate_rad_s,
        waypoint_count=len(wps),
    )
    _check_duration(rd, "waypoints", traj, limits)
    if spec.geofence is not None:
        for r in _samples(traj):  # between fence-checked vertices (non-convex inclusion areas)
            breach = spec.geofence.breach(r.p_enu_m)
            if breach:
                raise rd.error(
                    "waypoints",
                    f"the reference leaves the geofence at {_fmt(r.p_enu_m)} ({breach}): move the waypoints",
                )
    if not spec.route and zones:
        _warn_unrouted(traj, zones, warnings, spec)
    return Mission(
        trajectory=traj,
        waypoints=tuple(wps),
        detours=tuple(detours),
        path_enu_m=tuple(v.p_enu_m for v in vertices),
        warnings=tuple(warnings),
        **common,
    )


def _plan_accel(rd: _Reader, spec: MissionSpec, limits: VehicleLimits) -> float:
    """The planning acceleration (the mission's accel_m_s2 or the vehicle's), after checking it
    and the mission's speed against the vehicle limits."""
    if spec.speed_m_s > limits.max_speed_m_s:
        raise rd.error(
            "speed_m_s",
            f"{spec.speed_m_s:g} m/s is above the vehicle limit "
            f"{limits.max_speed_m_s:g} m/s (VehicleLimits.max_speed_m_s)",
        )
    accel = limits.plan_accel_m_s2 if spec.accel_m_s2 is None else spec.accel_m_s2
    if accel > limits.max_accel_m_s2:
        raise rd.error(
            "accel_m_s2",
            f"{accel:g} m/s^2 is above the tilt-limited "
            f"{limits.max_accel_m_s2:.2f} m/s^2 (g tan {limits.max_tilt_deg:g} deg)",
        )
    return accel


def _check_waypoint(
    rd: _Reader, spec: MissionSpec, zones: Sequence[Zone], limits: VehicleLimits, i: int
) -> None:
    """Waypoint `i` (0 = the start): speed, out of every zone by the margin, finite, in range,
    inside the geofence, not a repeat of the previous one."""
    wps, items = spec.waypoints, spec.waypoint_items
    w = wps[i]
    if w.speed_m_s is not None and w.speed_m_s > limits.max_speed_m_s:
        raise rd.error(
            f"{items[i]}.speed_m_s",
            f"{w.speed_m_s:g} m/s is above the vehicle "
            f"limit {limits.max_speed_m_s:g} m/s (VehicleLimits.max_speed_m_s)",
        )
    what = "the start" if i == 0 else "the waypoint"
    for zone in zones:
        d = signed_distance(zone, w.position_enu_m)[0]
        if d < 0.0:
            raise rd.error(
                _pos_item(items[i]),
                f"{_fmt(w.position_enu_m)} (ENU) is inside "
                f"no-fly zone {_zone_label(zone)} ({-d:.2f} m deep): move {what} "
                "out of the zone",
            )
        if spec.route and d < spec.margin_m:
            raise rd.error(
                _pos_item(items[i]),
                f"{_fmt(w.position_enu_m)} (ENU) is {d:.2f} m "
                f"from no-fly zone {_zone_label(zone)}, closer than margin_m = "
                f"{spec.margin_m:g} m: move {what} or lower margin_m",
            )
    if not all(math.isfinite(c) for c in w.position_enu_m):
        raise rd.error(_pos_item(items[i]), f"{w.position_enu_m} is not finite")
    reach = max(math.hypot(w.position_enu_m[0], w.position_enu_m[1]), abs(w.position_enu_m[2]))
    if reach > limits.max_range_m:
        raise rd.error(
            _pos_item(items[i]),
            f"{_fmt(w.position_enu_m)} (ENU) is {reach:.0f} m "
            f"from the origin, beyond VehicleLimits.max_range_m = "
            f"{limits.max_range_m:g} m (a typo in a coordinate?)",
        )
    if spec.geofence is not None:
        breach = spec.geofence.breach(w.position_enu_m)
        if breach:
            raise rd.error(
                _pos_item(items[i]), f"{_fmt(w.position_enu_m)} (ENU) is outside the geofence: {breach}"
            )
    if i and math.dist(w.position_enu_m, wps[i - 1].position_enu_m) < 1e-6:
        raise rd.error(
            _pos_item(items[i]),
            "repeats the previous waypoint's position: "
            "remove it (use hold_s on the previous one to hover longer)",
        )


def _route_legs(
    rd: _Reader, spec: MissionSpec, zones: Sequence[Zone]
) -> tuple[list[list[Vec3]], list[Detour]]:
    """(polyline of each leg, detours): routed around the zones when routing is on, else the
    straight legs."""
    points = [w.position_enu_m for w in spec.waypoints]
    if spec.route and zones:
        try:
            return route(points, zones, spec.margin_m, spec.corner_cut_m)
        except NoPathError as exc:
            k = exc.leg
            items = spec.waypoint_items
            names = ", ".join(f"'{n}'" for n in exc.zone_names) or "the zones"
            raise rd.error(
                f"{items[k]} -> {items[k + 1]}",
                f"no path around no-fly zone(s) "
                f"{names} with margin {spec.margin_m:g} m: move the waypoints or the "
                "zones, or lower margin_m",
            ) from None
    return [[points[k], points[k + 1]] for k in range(len(points) - 1)], []


def _path_vertices(
    spec: MissionSpec, legs: Sequence[Sequence[Vec3]]
) -> tuple[list[PathVertex], list[float], list[int]]:
    """(vertices, cruise speed of each polyline leg, the waypoint each polyline leg flies to):
    a leg's detour points take its target waypoint's speed and yaw; only the target holds."""
    wps = spec.waypoints
    vertices = [PathVertex(wps[0].position_enu_m, 0, wps[0].hold_s, wps[0].yaw_enu_rad)]
    leg_speeds: list[float] = []
    leg_wps: list[int] = []
    for k, pts in enumerate(legs):
        target = wps[k + 1]
        speed = target.speed_m_s if target.speed_m_s is not None else spec.speed_m_s
        for j, p in enumerate(pts[1:], start=1):
            last = j == len(pts) - 1
            vertices.append(
                PathVertex(p, k + 1 if last else None, target.hold_s if last else 0.0, target.yaw_enu_rad)
            )
            leg_speeds.append(speed)
            leg_wps.append(k + 1)
    return vertices, leg_speeds, leg_wps


def _check_detours_in_fence(rd: _Reader, spec: MissionSpec, detours: Sequence[Detour]) -> None:
    if spec.geofence is None:
        return
    items = spec.waypoint_items
    for d in detours:
        for p in d.points_enu_m:
            breach = spec.geofence.breach(p)
            if breach:
                raise rd.error(
                    f"{items[d.leg]} -> {items[d.leg + 1]}",
                    f"the detour around {', '.join(d.zones)} leaves the geofence "
                    f"at {_fmt(p)} ({breach}): move the waypoints or the zones",
                )


def _pos_item(item: str) -> str:
    return item if item == "start_m" or not item.startswith("waypoints[") else f"{item}.position_m"


def _corner_caps(vertices: Sequence[PathVertex], zones: Sequence[Zone], spec: MissionSpec) -> list[float]:
    """Per vertex, how far the reference may cut the corner: the mission's corner_cut_m, less
    where the polyline's clearance beyond the margin is smaller (so the reference still keeps the
    margin: it stays within the cut distance of the polyline, and clearance is 1-Lipschitz)."""
    n = len(vertices)
    caps = [0.0] * n
    if n < 3 or spec.corner_cut_m <= 0.0:
        return caps
    seg_clear = [math.inf] * (n - 1)
    if spec.route and zones:
        tol = 0.02
        seg_clear = [
            segment_clearance(vertices[k].p_enu_m, vertices[k + 1].p_enu_m, zones, tol_m=tol) - tol
            for k in range(n - 1)
        ]
    for i in range(1, n - 1):
        room = min(seg_clear[i - 1], seg_clear[i]) - spec.margin_m
        caps[i] = max(0.0, min(spec.corner_cut_m, room))
    return caps


def _build_parametric(
    rd: _Reader, t: Mapping[str, Any]
) -> HelixTrajectory | LemniscateTrajectory | LineTrajectory | StepTrajectory:
    kind = t["kind"]
    ramp = t.get("ramp_s", 0.0)
    yaw = t.get("yaw_enu_rad")
    if kind == "helix":
        return HelixTrajectory(
            t["center_enu_m"], t["radius_m"], t["speed_m_s"], t["climb_m_s"], t["duration_s"], ramp, yaw
        )
    if kind == "lemniscate":
        return LemniscateTrajectory(
            t["center_enu_m"], t["radius_m"], t["speed_m_s"], t["duration_s"], ramp, yaw
        )
    if kind == "line":
        return LineTrajectory(t["start_enu_m"], t["velocity_enu_m_s"], t["duration_s"], ramp, yaw)
    return StepTrajectory(t["start_enu_m"], t["step_enu_m"], t["step_at_s"], t["duration_s"], yaw)


def _samples(traj: Trajectory) -> list[Reference]:
    n = max(2, int(math.ceil(traj.duration_s / CHECK_DT_S)) + 1)
    return [traj.sample(traj.duration_s * i / (n - 1)) for i in range(n)]


def _check_duration(rd: _Reader, item: str, traj: Trajectory, limits: VehicleLimits) -> None:
    if traj.duration_s > limits.max_duration_s:
        raise rd.error(
            item,
            f"the mission lasts {traj.duration_s:.0f} s, longer than "
            f"VehicleLimits.max_duration_s = {limits.max_duration_s:g} s",
        )


def _check_parametric(
    rd: _Reader,
    spec: MissionSpec,
    tspec: Mapping[str, Any],
    traj: Trajectory,
    limits: VehicleLimits,
    warnings: list[str],
) -> None:
    _check_duration(rd, "trajectory.duration_s", traj, limits)
    refs = _samples(traj)
    start_key = "trajectory.start_m" if "start_enu_m" in tspec else "trajectory.center_m"
    v_peak = max(math.sqrt(sum(c * c for c in r.v_enu_m_s)) for r in refs)
    if v_peak > limits.max_speed_m_s * (1 + 1e-9):
        raise rd.error(
            "trajectory.speed_m_s" if "speed_m_s" in tspec else "trajectory.velocity_m_s",
            f"the reference reaches {v_peak:.2f} m/s, above the vehicle limit "
            f"{limits.max_speed_m_s:g} m/s (VehicleLimits.max_speed_m_s)",
        )
    a_peak = max(math.sqrt(sum(c * c for c in r.a_enu_m_s2)) for r in refs)
    if a_peak > limits.max_accel_m_s2:
        raise rd.error(
            "trajectory",
            f"the reference asks for {a_peak:.2f} m/s^2, above the "
            f"tilt-limited {limits.max_accel_m_s2:.2f} m/s^2 (lower speed_m_s, raise "
            "radius_m or lengthen ramp_s)",
        )
    reach = max(max(math.hypot(r.p_enu_m[0], r.p_enu_m[1]), abs(r.p_enu_m[2])) for r in refs)
    if reach > limits.max_range_m:
        raise rd.error(
            "trajectory",
            f"the reference goes {reach:.0f} m from the origin, beyond "
            f"VehicleLimits.max_range_m = {limits.max_range_m:g} m",
        )
    vz_max = max(r.v_enu_m_s[2] for r in refs)
    vz_min = min(r.v_enu_m_s[2] for r in refs)
    if vz_max > limits.max_climb_m_s * (1 + 1e-9):
        raise rd.error(
            "trajectory",
            f"the reference climbs at {vz_max:.2f} m/s, above the limit "
            f"{limits.max_climb_m_s:g} m/s (VehicleLimits.max_climb_m_s)",
        )
    if -vz_min > limits.max_descent_m_s * (1 + 1e-9):
        raise rd.error(
            "trajectory",
            f"the reference descends at {-vz_min:.2f} m/s, above the limit "
            f"{limits.max_descent_m_s:g} m/s (VehicleLimits.max_descent_m_s)",
        )
    for zone in spec.zones:
        d0 = signed_distance(zone, traj.start_enu_m)[0]
        if d0 < 0.0:
            raise rd.error(
                start_key,
                f"the reference starts at {_fmt(traj.start_enu_m)} (ENU), "
                f"inside no-fly zone {_zone_label(zone)}: move the trajectory or the zone",
            )
    if spec.geofence is not None:
        for r in refs:
            breach = spec.geofence.breach(r.p_enu_m)
            if breach:
                raise rd.error(
                    "trajectory", f"the reference leaves the geofence at {_fmt(r.p_enu_m)}: {breach}"
                )
    for zone in spec.zones:
        d = min(signed_distance(zone, r.p_enu_m)[0] for r in refs)
        if spec.route and d < spec.margin_m:
            raise rd.error(
                "trajectory",
                f"the reference comes {d:.2f} m from no-fly zone "
                f"{_zone_label(zone)} (margin_m = {spec.margin_m:g}); parametric "
                "references are not re-routed: move the zone or the trajectory, or set "
                "route = false to leave the avoidance to the controller's constraint",
            )
        if not spec.route and d < 0.0:
            warnings.append(
                f"routing is off: the reference passes {-d:.2f} m inside no-fly zone "
                f"{_zone_label(zone)}; the controller's zone constraint must keep the "
                "vehicle out"
            )


def _warn_unrouted(traj: Trajectory, zones: Sequence[Zone], warnings: list[str], spec: MissionSpec) -> None:
    refs = _samples(traj)
    for zone in zones:
        d = min(signed_distance(zone, r.p_enu_m)[0] for r in refs)
        if d < 0.0:
            warnings.append(
                f"routing is off: the reference passes {-d:.2f} m inside no-fly zone "
                f"{_zone_label(zone)}; the controller's zone constraint must keep the "
                "vehicle out"
            )


# ---------------------------------------------------------------------------------------------
# Entry points
# ---------------------------------------------------------------------------------------------


def loads_mission(text: str, source: str = "<string>", limits: VehicleLimits | None = None) -> Mission:
    """A mission from TOML text (`source` names it in errors)."""
    limits = limits or VehicleLimits()
    return assemble(parse_toml(text, source), source, limits)


def load_mission(path: str | Path, limits: VehicleLimits | None = None) -> Mission:
    """Load, validate, route and build a mission from a `.toml` or QGroundControl `.plan` file.
    A bare name without a file of that name (e.g. ``"default"``) loads the bundled mission."""
    limits = limits or VehicleLimits()
    p = Path(path)
    if not p.exists() and p.suffix == "" and str(path) in bundled_mission_names():
        p = bundled_mission_path(str(path))
    source = str(path) if p == Path(path) else str(p)
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise MissionError(
            source,
            "",
            "no such file (give a .toml or .plan mission, or one of the "
            f"bundled names: {', '.join(bundled_mission_names())})",
        ) from None
    except OSError as exc:
        raise MissionError(source, "", f"cannot be read: {exc.strerror}") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise MissionError(source, "", "is not UTF-8 text") from None
    if p.suffix.lower() == ".plan":
        spec = parse_plan(text, source)
    elif p.suffix.lower() == ".toml":
        spec = parse_toml(text, source)
    else:
        raise MissionError(
            source,
            "",
            f"unknown mission file type {p.suffix or '(none)'!r}: give "
            "a .toml mission or a QGroundControl .plan",
        )
    return assemble(spec, source, limits)
