"""Mission loading: the native TOML format and its validation, and the entry points
(`load_mission`, `loads_mission`) that hand a parsed file (TOML or QGroundControl .plan) to
`offboard.mission.assembly.assemble` (checks against zones and limits, routing, the reference).

Every problem raises `offboard.errors.MissionError(source, item, problem)`: `source` is the file,
`item` the key path (0-based indices, e.g. ``waypoints[3].position_m``) and `problem` says what is
wrong and how to fix it. The TOML keys are documented in README.md ("Missions") and in
`offboard.mission`.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from offboard.errors import ConfigError, MissionError
from offboard.frames import Vec3, deg_to_rad, ned_to_enu, yaw_enu_from_ned
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone
from offboard.mission.assembly import assemble as assemble  # re-exported (daemon, tests)
from offboard.mission.bundled import bundled_mission_names, bundled_mission_path
from offboard.mission.fields import FieldReader, show_value
from offboard.mission.limits import VehicleLimits
from offboard.mission.model import Geofence, Mission, Waypoint
from offboard.mission.qgc import parse_plan
from offboard.mission.spec import ALL_ALTITUDES_M, MissionSpec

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
    rd = FieldReader(source)
    rd.table(doc, "", TOP_KEYS, {"frame"})
    frame = rd.choice(doc["frame"], "frame", FRAMES)
    fr = _Frame(frame)
    spec = MissionSpec(name=str(doc.get("name", Path(source).stem)), frame=frame)
    if "name" in doc and not isinstance(doc["name"], str):
        raise rd.error("name", f"expected a string, got {show_value(doc['name'])}")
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


def _parse_zone(rd: FieldReader, fr: _Frame, z: Mapping[str, Any], item: str) -> Zone:
    if "kind" not in z:
        raise rd.error(f"{item}.kind", f"missing (one of {', '.join(map(repr, ZONE_KINDS))})")
    kind = rd.choice(z["kind"], f"{item}.kind", ZONE_KINDS)
    allowed = ZONE_KEYS[kind]
    rd.table(z, item, allowed, allowed - {"name"})
    name = z.get("name", item)
    if not isinstance(name, str):
        raise rd.error(f"{item}.name", f"expected a string, got {show_value(name)}")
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
            raise rd.error(
                f"{item}.vertices_m", f"expected at least 3 [x, y] vertices, got {show_value(raw)}"
            )
        verts = tuple(fr.p2(rd.vector(v, 2, f"{item}.vertices_m[{j}]")) for j, v in enumerate(raw))
        return PolygonZone(verts, zlo, zhi, name)
    except ConfigError as exc:
        field_name = {"vertices_enu_m": "vertices_m", "center_enu_m": "center_m"}.get(
            exc.field.split("[")[0], exc.field
        )
        raise rd.error(
            f"{item}.{field_name}", f"{exc.problem} ({exc.fix})" if exc.fix else exc.problem
        ) from None


def _parse_trajectory(rd: FieldReader, fr: _Frame, t: Any) -> dict[str, Any]:
    if not isinstance(t, Mapping):
        raise rd.error("trajectory", f"expected a table, got {show_value(t)}")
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


def _parse_geofence(rd: FieldReader, fr: _Frame, g: Any) -> Geofence:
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
