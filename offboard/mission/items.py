"""One conversion from MAVLink mission items to a mission, shared by the QGroundControl ``.plan``
importer (`offboard.mission.qgc`) and the autopilot download (`offboard.daemon.autopilot_plan`),
and the reverse (a mission as items, for `offboard upload`).

* `PlanItem`: a mission item as both sources give it (command, frame, the 7 parameters with
  None for NaN/null, and the labels errors name it by: ``mission.items[3]`` in a plan file,
  ``mission[seq=3]`` from the wire). `add_mission_items` turns a list of them into the
  waypoints of a `MissionSpec` (see the rules in `offboard.mission.qgc`'s docstring).
* `FenceShape`: a circle or polygon, inclusion or exclusion, in latitude/longitude.
  `add_fence_shapes` turns them into no-fly zones at all altitudes (exclusion) and the geofence
  (inclusion). `fence_items_to_shapes` groups wire fence items (5001-5004) into shapes.
* Projection: PX4's azimuthal equidistant projection around `home` (`project_ne`); the result
  is shifted by `origin_enu_m`, the home's own local position (the autopilot's HOME_POSITION
  x/y/z), so the mission is in the frame of LOCAL_POSITION_NED. Heights in the relative frames
  are above home.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from offboard.errors import ConfigError, MissionError
from offboard.frames import EARTH_RADIUS_M as EARTH_RADIUS_M  # re-exported (was defined here)
from offboard.frames import Vec3, deg_to_rad, yaw_enu_from_ned, yaw_ned_from_enu
from offboard.frames import project_ne as project_ne  # re-exported (was defined here)
from offboard.frames import unproject_ne as unproject_ne  # re-exported (was defined here)
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone
from offboard.mission.model import Geofence, Mission, Waypoint
from offboard.mission.spec import ALL_ALTITUDES_M, MAX_MAGNITUDE, MissionSpec
from offboard.mission_item import MissionItem

MAV_CMD_NAV_WAYPOINT = 16
MAV_CMD_NAV_LOITER_UNLIM = 17
MAV_CMD_NAV_LOITER_TIME = 19
MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_NAV_TAKEOFF = 22
MAV_CMD_DO_CHANGE_SPEED = 178
MAV_CMD_DO_FIRST = 176  # DO_* and camera commands are numbered from here up
MAV_CMD_NAV_RALLY_POINT = 5100
FENCE_POLYGON_INCLUSION = 5001
FENCE_POLYGON_EXCLUSION = 5002
FENCE_CIRCLE_INCLUSION = 5003
FENCE_CIRCLE_EXCLUSION = 5004
MAV_FRAME_GLOBAL = 0
MAV_FRAME_MISSION = 2
MAV_FRAME_GLOBAL_RELATIVE_ALT = 3
MAV_FRAME_GLOBAL_INT = 5
MAV_FRAME_GLOBAL_RELATIVE_ALT_INT = 6
GLOBAL_FRAMES = (
    MAV_FRAME_GLOBAL,
    MAV_FRAME_GLOBAL_RELATIVE_ALT,
    MAV_FRAME_GLOBAL_INT,
    MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
)
_NAV_POSITION = {
    MAV_CMD_NAV_WAYPOINT,
    MAV_CMD_NAV_LOITER_UNLIM,
    MAV_CMD_NAV_LOITER_TIME,
    MAV_CMD_NAV_LAND,
    MAV_CMD_NAV_TAKEOFF,
}


@dataclass(frozen=True, slots=True)
class Home:
    """The projection reference: latitude/longitude (deg), altitude AMSL (m), and its own local
    position (ENU m; 0 when the plan's home is the local origin)."""

    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    origin_enu_m: Vec3 = (0.0, 0.0, 0.0)

    def local(self, lat_deg: float, lon_deg: float) -> tuple[float, float]:
        n, e = project_ne(lat_deg, lon_deg, self.lat_deg, self.lon_deg)
        return e + self.origin_enu_m[0], n + self.origin_enu_m[1]

    def geodetic(self, x_enu_m: float, y_enu_m: float) -> tuple[float, float]:
        return unproject_ne(
            y_enu_m - self.origin_enu_m[1], x_enu_m - self.origin_enu_m[0], self.lat_deg, self.lon_deg
        )


@dataclass(frozen=True, slots=True)
class PlanItem:
    """A mission item from a plan file or the wire. `params`: param1-4, latitude, longitude,
    altitude (None = null/NaN); `param_items`: the 7 labels errors use for them."""

    item: str
    command: int
    frame: int | None
    params: tuple[float | None, ...]
    param_items: tuple[str, ...]


def _num(source: str, value: float | None, item: str) -> float:
    if value is None or not math.isfinite(value):
        raise MissionError(source, item, f"expected a number, got {value!r}")
    if abs(value) > MAX_MAGNITUDE:
        raise MissionError(source, item, f"{value:g} is implausibly large (|value| <= {MAX_MAGNITUDE:g})")
    return float(value)


def add_mission_items(
    spec: MissionSpec, items: Sequence[PlanItem], home: Home, source: str, list_item: str
) -> None:
    """Append the waypoints of `items` to `spec` (sets on_complete, adds warnings).
    `list_item` names the whole list (for "empty mission")."""
    speed: float | None = None
    ended = ""  # the item that ended the mission (nothing may move the vehicle after it)
    for it in items:
        item, cmd, params = it.item, it.command, it.params
        if ended and (cmd in _NAV_POSITION or cmd == MAV_CMD_NAV_RETURN_TO_LAUNCH):
            raise MissionError(source, item, f"comes after {ended}, which ends the mission")
        if cmd == MAV_CMD_DO_CHANGE_SPEED:
            s = params[1]
            if s is not None and s > 0.0:
                speed = s
            continue
        if cmd >= MAV_CMD_DO_FIRST:
            spec.warnings.append(f"{item}: command {cmd} does not move the vehicle; ignored")
            continue
        if cmd == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            ended = _add_return(spec, it, home, source, speed)
            continue
        if cmd not in _NAV_POSITION:
            raise MissionError(
                source,
                f"{item}.command",
                f"MAV_CMD {cmd} is not supported (use "
                "waypoint 16, loiter 17/19, land 21, takeoff 22, change speed 178)",
            )
        if cmd == MAV_CMD_NAV_LAND:
            ended = _add_land(spec, it, home, source, speed)
            continue
        ended = _add_position(spec, it, home, source, speed)
    if not spec.waypoints:
        raise MissionError(source, list_item, "empty mission: no waypoint or takeoff item")


def _local(it: PlanItem, lat: float, lon: float, home: Home, source: str) -> tuple[float, float]:
    """The item's latitude/longitude as local ENU (x, y), checked."""
    la = _num(source, lat, it.param_items[4])
    lo = _num(source, lon, it.param_items[5])
    if not (-90.0 <= la <= 90.0 and -180.0 <= lo <= 180.0):
        raise MissionError(source, f"{it.item}.params", f"latitude {la} / longitude {lo} out of range")
    return home.local(la, lo)


def _add_return(spec: MissionSpec, it: PlanItem, home: Home, source: str, speed: float | None) -> str:
    """RETURN_TO_LAUNCH: home at the current altitude, then land. Returns what ended the mission."""
    item = it.item
    if not spec.waypoints:
        raise MissionError(source, item, "return to launch before any waypoint")
    z = spec.waypoints[-1].position_enu_m[2]
    spec.waypoints.append(Waypoint((home.origin_enu_m[0], home.origin_enu_m[1], z), speed))
    spec.waypoint_items.append(item)
    spec.on_complete = "land"
    spec.warnings.append(
        f"{item}: return to launch flies home at the current altitude "
        f"({z:.1f} m) and lands (PX4 would first climb to RTL_RETURN_ALT)"
    )
    return f"{item} (RETURN_TO_LAUNCH)"


def _add_land(spec: MissionSpec, it: PlanItem, home: Home, source: str, speed: float | None) -> str:
    """LAND: to the landing point (or where the last waypoint is) at the current altitude, then
    land. Returns what ended the mission."""
    item = it.item
    lat, lon = it.params[4], it.params[5]
    if not spec.waypoints:
        raise MissionError(source, item, "land before any waypoint")
    prev = spec.waypoints[-1].position_enu_m
    if lat is None or lon is None or (lat == 0.0 and lon == 0.0):
        x, y = prev[0], prev[1]
    else:
        x, y = _local(it, lat, lon, home, source)
    if math.hypot(x - prev[0], y - prev[1]) > 1e-6:
        spec.waypoints.append(Waypoint((x, y, prev[2]), speed))
        spec.waypoint_items.append(item)
    spec.on_complete = "land"
    return f"{item} (LAND)"


def _item_z(it: PlanItem, home: Home, source: str) -> float:
    """The item's altitude as local ENU z: relative to home or AMSL; other frames rejected."""
    alt = it.params[6]
    if alt is None:
        raise MissionError(source, it.param_items[6], "altitude is missing")
    oz = home.origin_enu_m[2]
    if it.frame in (MAV_FRAME_GLOBAL_RELATIVE_ALT, MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
        return alt + oz
    if it.frame in (MAV_FRAME_GLOBAL, MAV_FRAME_GLOBAL_INT):
        return alt - home.alt_amsl_m + oz
    raise MissionError(
        source,
        f"{it.item}.frame",
        f"frame {it.frame!r} is not supported (use "
        "altitude relative to home (3) or AMSL (0); terrain-following "
        "altitudes need terrain data this planner does not have)",
    )


def _add_position(spec: MissionSpec, it: PlanItem, home: Home, source: str, speed: float | None) -> str:
    """TAKEOFF, WAYPOINT, LOITER_TIME, LOITER_UNLIM: a waypoint (merged into the previous one at
    the same point). Returns what ended the mission ("" unless LOITER_UNLIM)."""
    item, cmd, params = it.item, it.command, it.params
    lat, lon = params[4], params[5]
    z = _item_z(it, home, source)
    if cmd == MAV_CMD_NAV_TAKEOFF:
        if spec.waypoints:
            raise MissionError(source, item, "takeoff must be the first navigation item")
        if lat is None or lon is None or (lat == 0.0 and lon == 0.0):
            x, y = home.origin_enu_m[0], home.origin_enu_m[1]
        else:
            x, y = _local(it, lat, lon, home, source)
    else:
        if lat is None or lon is None:
            raise MissionError(source, f"{item}.params", "latitude/longitude missing")
        x, y = _local(it, lat, lon, home, source)
    yaw_ned_deg = params[3]
    yaw = None if yaw_ned_deg is None else yaw_enu_from_ned(deg_to_rad(yaw_ned_deg))
    hold = 0.0
    if cmd in (MAV_CMD_NAV_WAYPOINT, MAV_CMD_NAV_LOITER_TIME):
        hold = 0.0 if params[0] is None else params[0]
        if hold < 0.0:
            raise MissionError(source, it.param_items[0], f"hold time {hold:g} s is negative")
    pos: Vec3 = (x, y, z)
    if spec.waypoints and math.dist(pos, spec.waypoints[-1].position_enu_m) < 1e-6:
        # QGC often repeats a point (takeoff then a waypoint above it): merge, keep the hold
        last = spec.waypoints[-1]
        spec.waypoints[-1] = Waypoint(
            last.position_enu_m,
            last.speed_m_s,
            last.hold_s + hold,
            yaw if yaw is not None else last.yaw_enu_rad,
        )
        return ""
    spec.waypoints.append(Waypoint(pos, None if cmd == MAV_CMD_NAV_TAKEOFF else speed, hold, yaw))
    spec.waypoint_items.append(item)
    if cmd == MAV_CMD_NAV_LOITER_UNLIM:
        spec.on_complete = "hold"
        return f"{item} (LOITER_UNLIM)"
    return ""


@dataclass(frozen=True, slots=True)
class FenceShape:
    """A fence area: a circle (`center_deg` (lat, lon), `radius_m`) or a polygon (`vertices_deg`)."""

    item: str
    inclusion: bool
    center_deg: tuple[float, float] | None = None
    radius_m: float = 0.0
    vertices_deg: tuple[tuple[float, float], ...] = ()


def add_fence_shapes(spec: MissionSpec, shapes: Sequence[FenceShape], home: Home, source: str) -> None:
    """Exclusion shapes -> no-fly zones at all altitudes (named by their item); inclusion
    shapes -> `spec.geofence`."""
    inclusion: list[CylinderZone | PolygonZone] = []
    for sh in shapes:
        try:
            if sh.center_deg is not None:
                if not sh.radius_m > 0.0:
                    raise MissionError(source, sh.item, f"circle radius {sh.radius_m:g} m must be positive")
                x, y = home.local(*sh.center_deg)
                zone: CylinderZone | PolygonZone = CylinderZone(
                    (x, y), sh.radius_m, *ALL_ALTITUDES_M, sh.item
                )
            else:
                if len(sh.vertices_deg) < 3:
                    raise MissionError(
                        source,
                        sh.item,
                        f"a fence polygon needs at least 3 vertices, this one has {len(sh.vertices_deg)}",
                    )
                zone = PolygonZone(
                    tuple(home.local(la, lo) for la, lo in sh.vertices_deg), *ALL_ALTITUDES_M, sh.item
                )
        except ConfigError as exc:
            raise MissionError(source, sh.item, exc.problem) from None
        if sh.inclusion:
            inclusion.append(zone)
        else:
            spec.zones.append(zone)
            spec.zone_items.append(sh.item)
    if inclusion:
        prev = spec.geofence
        spec.geofence = Geofence(
            prev.max_distance_m if prev else None,
            prev.max_altitude_m if prev else None,
            (prev.inclusion if prev else ()) + tuple(inclusion),
        )


# ---------------------------------------------------------------------------------------------
# The wire (offboard.mission_item.MissionItem)
# ---------------------------------------------------------------------------------------------

_WIRE_PARAMS = ("param1", "param2", "param3", "param4", "x", "y", "z")


def _nan_none(v: float) -> float | None:
    return None if not math.isfinite(v) else float(v)


def wire_plan_items(items: Sequence[MissionItem], plan: str = "mission") -> list[PlanItem]:
    """`MissionItem`s -> `PlanItem`s labelled ``mission[seq=N]``; latitude/longitude in degrees
    for the global frames."""
    out: list[PlanItem] = []
    for it in items:
        label = f"{plan}[seq={it.seq}]"
        glob = it.frame in GLOBAL_FRAMES or it.frame in (10, 11)
        lat = it.x_e7 / 1e7 if glob else float(it.x_e7)
        lon = it.y_e7 / 1e7 if glob else float(it.y_e7)
        params = tuple(_nan_none(p) for p in it.params) + (lat, lon, _nan_none(it.z_m))
        out.append(PlanItem(label, it.command, it.frame, params, tuple(f"{label}.{n}" for n in _WIRE_PARAMS)))
    return out


def fence_items_to_shapes(items: Sequence[MissionItem], source: str) -> list[FenceShape]:
    """Wire fence items -> shapes: polygon vertices (5001/5002, param1 = vertex count, the
    vertices of one polygon consecutive) and circles (5003/5004, param1 = radius m). A polygon is
    named by its first vertex's item."""
    shapes: list[FenceShape] = []
    i = 0
    while i < len(items):
        it = items[i]
        label = f"fence[seq={it.seq}]"
        if it.frame not in GLOBAL_FRAMES:
            raise MissionError(
                source,
                f"{label}.frame",
                f"frame {it.frame} is not a global frame (fence items need latitude/longitude)",
            )
        if it.command in (FENCE_CIRCLE_INCLUSION, FENCE_CIRCLE_EXCLUSION):
            shapes.append(
                FenceShape(
                    label,
                    it.command == FENCE_CIRCLE_INCLUSION,
                    (it.x_e7 / 1e7, it.y_e7 / 1e7),
                    float(it.params[0]),
                )
            )
            i += 1
            continue
        if it.command not in (FENCE_POLYGON_INCLUSION, FENCE_POLYGON_EXCLUSION):
            raise MissionError(
                source,
                f"{label}.command",
                f"MAV_CMD {it.command} is not a fence item (use 5001-5004: polygon vertices and circles)",
            )
        n = it.params[0]
        if not (math.isfinite(n) and n == int(n) and n >= 3):
            raise MissionError(
                source,
                f"{label}.param1",
                f"a fence polygon with {n:g} vertices: a polygon needs at least 3 (param1 = vertex count)",
            )
        group = items[i : i + int(n)]
        bad = [g for g in group if g.command != it.command or g.params[0] != n]
        if len(group) < n or bad:
            where = f"fence[seq={bad[0].seq}]" if bad else label
            raise MissionError(
                source,
                where,
                f"polygon starting at {label} announces {int(n)} "
                f"vertices but only {len(group) - len(bad)} follow",
            )
        shapes.append(
            FenceShape(
                label,
                it.command == FENCE_POLYGON_INCLUSION,
                vertices_deg=tuple((g.x_e7 / 1e7, g.y_e7 / 1e7) for g in group),
            )
        )
        i += int(n)
    return shapes


def spec_from_items(
    mission_items: Sequence[MissionItem],
    fence_items: Sequence[MissionItem],
    rally_items: Sequence[MissionItem],
    home: Home,
    source: str,
    name: str = "autopilot",
) -> MissionSpec:
    """The `MissionSpec` of a downloaded plan (then `loader.assemble` validates and routes it,
    exactly as for a file)."""
    spec = MissionSpec(name=name, frame="geodetic")
    add_mission_items(spec, wire_plan_items(mission_items), home, source, "mission")
    add_fence_shapes(spec, fence_items_to_shapes(fence_items, source), home, source)
    if rally_items:
        spec.warnings.append(
            f"rally: {len(rally_items)} rally point(s) kept by the autopilot "
            "(its return uses them; the daemon does not fly them)"
        )
    return spec


# ---------------------------------------------------------------------------------------------
# The reverse: a mission as items (offboard upload)
# ---------------------------------------------------------------------------------------------


def _item(
    seq: int,
    mission_type: int,
    command: int,
    params: Sequence[float | None],
    lat_lon: tuple[float, float] | None,
    z_m: float,
    frame: int = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
) -> MissionItem:
    x = y = 0
    if lat_lon is not None:
        x, y = int(round(lat_lon[0] * 1e7)), int(round(lat_lon[1] * 1e7))
    p1, p2, p3, p4 = (float("nan") if v is None else float(v) for v in params)
    return MissionItem(seq, frame, command, (p1, p2, p3, p4), x, y, float(z_m), mission_type)


def mission_to_items(mission: Mission, home: Home) -> tuple[list[MissionItem], list[MissionItem], list[str]]:
    """(mission items, fence items, warnings) of a loaded mission: a NAV_TAKEOFF to the start,
    DO_CHANGE_SPEED where the speed changes, NAV_WAYPOINT (param1 hold, param4 yaw deg from
    north, NaN = along-track), NAV_LAND when it lands; zones as exclusion fences (cylinders and
    polygons lose their height band; spheres become circles of their radius, their widest
    cross-section), the geofence as inclusion fences (max_distance_m as a circle around the
    origin; max_altitude_m has no fence item)."""
    warnings: list[str] = []
    oz = home.origin_enu_m[2]
    m_items: list[MissionItem] = []

    def add(
        command: int, params: Sequence[float | None], p_enu: Sequence[float] | None = None, z: float = 0.0
    ) -> None:
        ll = None if p_enu is None else home.geodetic(p_enu[0], p_enu[1])
        # a command without a position goes in MAV_FRAME_MISSION (PX4 answers a DO_ command in
        # a global frame with MISSION_ACK UNSUPPORTED; QGroundControl sends them so too)
        frame = MAV_FRAME_GLOBAL_RELATIVE_ALT_INT if p_enu is not None else MAV_FRAME_MISSION
        m_items.append(_item(len(m_items), 0, command, params, ll, z, frame))

    if mission.kind == "waypoints":
        wps = list(mission.waypoints)
    else:
        wps = [Waypoint(mission.start_enu_m)]
        warnings.append(
            f"the {mission.kind} reference is parametric: only its start point is "
            "uploaded (as the take-off); fly the file to fly the trajectory"
        )
    add(MAV_CMD_DO_CHANGE_SPEED, (1.0, mission.speed_m_s, -1.0, 0.0))
    speed = mission.speed_m_s

    def yaw_deg(w: Waypoint) -> float | None:
        return None if w.yaw_enu_rad is None else math.degrees(yaw_ned_from_enu(w.yaw_enu_rad))

    w0 = wps[0]
    add(MAV_CMD_NAV_TAKEOFF, (0.0, 0.0, 0.0, yaw_deg(w0)), w0.position_enu_m, w0.position_enu_m[2] - oz)
    if w0.hold_s > 0.0:
        add(
            MAV_CMD_NAV_WAYPOINT,
            (w0.hold_s, 0.0, 0.0, yaw_deg(w0)),
            w0.position_enu_m,
            w0.position_enu_m[2] - oz,
        )
    for w in wps[1:]:
        s = w.speed_m_s if w.speed_m_s is not None else mission.speed_m_s
        if s != speed:
            add(MAV_CMD_DO_CHANGE_SPEED, (1.0, s, -1.0, 0.0))
            speed = s
        add(
            MAV_CMD_NAV_WAYPOINT, (w.hold_s, 0.0, 0.0, yaw_deg(w)), w.position_enu_m, w.position_enu_m[2] - oz
        )
    if mission.on_complete == "land":
        last = wps[-1].position_enu_m
        add(MAV_CMD_NAV_LAND, (0.0, 0.0, 0.0, None), last, 0.0)

    f_items: list[MissionItem] = []

    def fence(command: int, param1: float, p_xy: Sequence[float]) -> None:
        f_items.append(
            _item(
                len(f_items),
                1,
                command,
                (param1, 0.0, 0.0, 0.0),
                home.geodetic(p_xy[0], p_xy[1]),
                0.0,
                MAV_FRAME_GLOBAL_INT,
            )
        )

    def area(zone: Zone, inclusion: bool) -> None:
        if isinstance(zone, SphereZone):
            warnings.append(
                f"zone '{zone.name}': a sphere becomes a circle of its radius "
                f"{zone.radius_m:g} m at all altitudes (its widest cross-section)"
            )
            fence(
                FENCE_CIRCLE_INCLUSION if inclusion else FENCE_CIRCLE_EXCLUSION,
                zone.radius_m,
                zone.center_enu_m[:2],
            )
            return
        if (zone.z_min_m, zone.z_max_m) != ALL_ALTITUDES_M:
            warnings.append(
                f"zone '{zone.name}': its height band {zone.z_min_m:g}..{zone.z_max_m:g} "
                "m is dropped (fence areas cover all altitudes)"
            )
        if isinstance(zone, CylinderZone):
            fence(
                FENCE_CIRCLE_INCLUSION if inclusion else FENCE_CIRCLE_EXCLUSION,
                zone.radius_m,
                zone.center_enu_m,
            )
        else:
            cmd = FENCE_POLYGON_INCLUSION if inclusion else FENCE_POLYGON_EXCLUSION
            for v in zone.vertices_enu_m:
                fence(cmd, float(len(zone.vertices_enu_m)), v)

    for zone in mission.zones:
        area(zone, False)
    g = mission.geofence
    if g is not None:
        for zone in g.inclusion:
            area(zone, True)
        if g.max_distance_m is not None:
            fence(FENCE_CIRCLE_INCLUSION, g.max_distance_m, (0.0, 0.0))
        if g.max_altitude_m is not None:
            warnings.append(
                f"geofence.max_altitude_m = {g.max_altitude_m:g} has no fence item "
                "(set PX4's GF_MAX_VER_DIST instead)"
            )
    return m_items, f_items, warnings
