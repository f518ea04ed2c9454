"""QGroundControl ``.plan`` import.

A plan (JSON, ``fileType: "Plan"``) becomes a native mission:

* **Projection.** Latitude/longitude go to local metres around the plan's
  ``mission.plannedHomePosition`` with PX4's own map projection (``lib/geo`` ``MapProjection``):
  the *azimuthal equidistant* projection on a sphere of radius 6 371 000 m. Distances and bearings
  from home are exact on that sphere, so the local coordinates are the ones PX4's local position
  (LOCAL_POSITION_NED, origin at home) reports for the same point. Altitudes: frame 3
  (``MAV_FRAME_GLOBAL_RELATIVE_ALT``) is height above home; frame 0 (``MAV_FRAME_GLOBAL``, AMSL)
  becomes height above the home altitude; terrain frames are rejected.
* **Mission items** (``SimpleItem``): ``NAV_TAKEOFF`` (22) sets the start point (home's position
  when its latitude/longitude are 0 or null); ``NAV_WAYPOINT`` (16, param1 hold s, param4 yaw deg
  clockwise from north, null = along-track); ``NAV_LOITER_TIME`` (19, hold param1 s);
  ``NAV_LOITER_UNLIM`` (17) ends the mission holding; ``NAV_LAND`` (21) flies to the landing point
  at the current altitude and ends with ``on_complete = "land"``; ``NAV_RETURN_TO_LAUNCH`` (20)
  flies home at the current altitude and lands; ``DO_CHANGE_SPEED`` (178, param2 m/s) sets the
  speed of the following legs. Other navigation commands and ``ComplexItem``s (surveys, corridor
  scans) are rejected with the item named; DO/camera commands (>= 176) are ignored with a warning.
  The default speed is the plan's ``hoverSpeed`` (the multicopter cruise speed QGC plans with).
* **GeoFence**: circles and polygons with ``inclusion: false`` become no-fly zones at all
  altitudes (cylinders / polygon prisms); with ``inclusion: true`` they become the geofence (the
  vehicle must stay inside at least one of them). Rally points are ignored (with a warning).

Unknown keys are tolerated here (QGroundControl adds keys between versions); the TOML format is
the strict one.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from offboard.errors import MissionError
from offboard.mission.items import EARTH_RADIUS_M as EARTH_RADIUS_M  # re-exported: the projection
from offboard.mission.items import (
    MAV_CMD_DO_CHANGE_SPEED,
    MAV_CMD_DO_FIRST,
    FenceShape,
    Home,
    PlanItem,
    add_fence_shapes,
    add_mission_items,
)
from offboard.mission.items import project_ne as project_ne  # re-exported: the projection
from offboard.mission.spec import MAX_MAGNITUDE, MissionSpec


def _num(source: str, value: Any, item: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise MissionError(source, item, f"expected a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise MissionError(source, item, f"{value!r} is not finite")
    if abs(x) > MAX_MAGNITUDE:
        raise MissionError(source, item, f"{x:g} is implausibly large (|value| <= {MAX_MAGNITUDE:g})")
    return x


def _param(params: Sequence[Any], i: int, source: str, item: str) -> float | None:
    """params[i] as a float, None for null/NaN (QGC writes NaN as null)."""
    v = params[i]
    if v is None:
        return None
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise MissionError(source, f"{item}.params[{i}]", f"expected a number or null, got {v!r}")
    x = float(v)
    if math.isinf(x):
        raise MissionError(source, f"{item}.params[{i}]", f"{v!r} is not finite")
    if abs(x) > MAX_MAGNITUDE:
        raise MissionError(
            source, f"{item}.params[{i}]", f"{x:g} is implausibly large (|value| <= {MAX_MAGNITUDE:g})"
        )
    return x if math.isfinite(x) else None


def parse_plan(text: str, source: str) -> MissionSpec:
    """Parse a QGroundControl plan into a `MissionSpec` (ENU around the planned home)."""
    doc = _plan_document(text, source)
    mission = doc.get("mission")
    if not isinstance(mission, Mapping):
        raise MissionError(source, "mission", "missing or not an object")
    home = _planned_home(mission, source)
    spec = MissionSpec(name=source.rsplit("/", 1)[-1].rsplit(".", 1)[0], frame="geodetic")
    if "hoverSpeed" in mission:
        speed = _num(source, mission["hoverSpeed"], "mission.hoverSpeed")
        if speed > 0.0:
            spec.speed_m_s = speed
    add_mission_items(spec, _plan_items(mission, source), home, source, "mission.items")
    add_fence_shapes(spec, _fence_shapes(doc, source), home, source)
    rally = doc.get("rallyPoints", {})
    points = rally.get("points") if isinstance(rally, Mapping) else None
    if isinstance(points, list) and points:
        spec.warnings.append(f"rallyPoints: {len(points)} rally point(s) ignored")
    return spec


def _plan_document(text: str, source: str) -> Mapping[str, Any]:
    """The plan's top-level JSON object, checked to be a QGC Plan."""
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise MissionError(
            source, "", f"not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None
    if not isinstance(doc, Mapping):
        raise MissionError(source, "", "a plan must be a JSON object")
    if doc.get("fileType") != "Plan":
        raise MissionError(
            source,
            "fileType",
            f'{doc.get("fileType")!r} is not "Plan" (save the mission from QGroundControl\'s Plan view)',
        )
    return doc


def _planned_home(mission: Mapping[str, Any], source: str) -> Home:
    """`mission.plannedHomePosition` as the projection's origin."""
    home = mission.get("plannedHomePosition")
    if not isinstance(home, list) or len(home) != 3:
        raise MissionError(
            source, "mission.plannedHomePosition", "expected [latitude_deg, longitude_deg, altitude_amsl_m]"
        )
    h_lat, h_lon, h_alt = (_num(source, v, f"mission.plannedHomePosition[{i}]") for i, v in enumerate(home))
    if not (-90.0 <= h_lat <= 90.0 and -180.0 <= h_lon <= 180.0):
        raise MissionError(
            source,
            "mission.plannedHomePosition",
            f"({h_lat}, {h_lon}) is not a latitude/longitude in degrees",
        )
    return Home(h_lat, h_lon, h_alt)


def _plan_items(mission: Mapping[str, Any], source: str) -> list[PlanItem]:
    """`mission.items` as `PlanItem`s (simple items only; DO commands' parameters not read)."""
    items = mission.get("items")
    if not isinstance(items, list):
        raise MissionError(source, "mission.items", "missing or not a list")
    return [_plan_item(it, f"mission.items[{j}]", source) for j, it in enumerate(items)]


def _plan_item(it: object, item: str, source: str) -> PlanItem:
    if not isinstance(it, Mapping):
        raise MissionError(source, item, "not an object")
    kind = it.get("type")
    if kind == "ComplexItem":
        raise MissionError(
            source,
            item,
            f"complex item {it.get('complexItemType', '?')!r} is not "
            "supported (only simple items: waypoints, takeoff, land, loiter, speed)",
        )
    if kind != "SimpleItem":
        raise MissionError(source, f"{item}.type", f'{kind!r} is not "SimpleItem"')
    cmd = it.get("command")
    if isinstance(cmd, bool) or not isinstance(cmd, int):
        raise MissionError(source, f"{item}.command", f"expected a MAV_CMD number, got {cmd!r}")
    params = it.get("params")
    if not isinstance(params, list) or len(params) != 7:
        raise MissionError(source, f"{item}.params", "expected a list of 7 parameters")
    ignored = cmd >= MAV_CMD_DO_FIRST and cmd != MAV_CMD_DO_CHANGE_SPEED
    values = tuple(None if ignored else _param(params, i, source, item) for i in range(7))
    frame = it.get("frame")
    return PlanItem(
        item,
        cmd,
        frame if isinstance(frame, int) else None,
        values,
        tuple(f"{item}.params[{i}]" for i in range(7)),
    )


def _fence_shapes(doc: Mapping[str, Any], source: str) -> list[FenceShape]:
    """`geoFence.circles` and `geoFence.polygons` as `FenceShape`s (latitude/longitude)."""
    fence = doc.get("geoFence", {})
    if not isinstance(fence, Mapping):
        raise MissionError(source, "geoFence", "not an object")
    shapes: list[FenceShape] = []
    for key in ("circles", "polygons"):
        entries = fence.get(key, [])
        if not isinstance(entries, list):
            raise MissionError(source, f"geoFence.{key}", "not a list")
        for i, e in enumerate(entries):
            item = f"geoFence.{key}[{i}]"
            if not isinstance(e, Mapping) or not isinstance(e.get("inclusion"), bool):
                raise MissionError(source, item, 'expected an object with "inclusion": true/false')
            if key == "circles":
                shapes.append(_fence_circle(e, item, source))
            else:
                shapes.append(_fence_polygon(e, item, source))
    return shapes


def _fence_circle(e: Mapping[str, Any], item: str, source: str) -> FenceShape:
    circ = e.get("circle")
    if not isinstance(circ, Mapping) or not isinstance(circ.get("center"), list) or len(circ["center"]) != 2:
        raise MissionError(source, f"{item}.circle", 'expected {"center": [lat, lon], "radius": metres}')
    center = (
        _num(source, circ["center"][0], f"{item}.circle.center[0]"),
        _num(source, circ["center"][1], f"{item}.circle.center[1]"),
    )
    r = _num(source, circ.get("radius"), f"{item}.circle.radius")
    if r <= 0.0:
        raise MissionError(source, f"{item}.circle.radius", f"{r:g} m must be positive")
    return FenceShape(item, e["inclusion"], center, r)


def _fence_polygon(e: Mapping[str, Any], item: str, source: str) -> FenceShape:
    poly = e.get("polygon")
    if not isinstance(poly, list) or len(poly) < 3:
        raise MissionError(source, f"{item}.polygon", "expected at least 3 [lat, lon] vertices")
    verts: list[tuple[float, float]] = []
    for k, v in enumerate(poly):
        if not isinstance(v, list) or len(v) != 2:
            raise MissionError(source, f"{item}.polygon[{k}]", "expected [lat, lon]")
        verts.append(
            (
                _num(source, v[0], f"{item}.polygon[{k}][0]"),
                _num(source, v[1], f"{item}.polygon[{k}][1]"),
            )
        )
    return FenceShape(item, e["inclusion"], vertices_deg=tuple(verts))
