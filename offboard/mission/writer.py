"""Write a `Mission` back in the native TOML format (frame "enu"), e.g. to keep an imported
QGroundControl plan as a reviewable file. `load(write(m))` gives back the same mission."""

from __future__ import annotations

from collections.abc import Sequence

from offboard.frames import rad_to_deg
from offboard.geometry import CylinderZone, PolygonZone, SphereZone
from offboard.mission.model import Mission


def _f(x: float) -> str:
    return repr(float(x))


def _v(v: Sequence[float]) -> str:
    return "[" + ", ".join(_f(c) for c in v) + "]"


def _s(text: str) -> str:
    return '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'


def mission_to_toml(mission: Mission) -> str:
    """The mission as native TOML text in ENU."""
    out = [
        f"name = {_s(mission.name)}",
        'frame = "enu"',
        f"on_complete = {_s(mission.on_complete)}",
        f"route = {'true' if mission.route else 'false'}",
        f"margin_m = {_f(mission.margin_m)}",
        f"corner_cut_m = {_f(mission.corner_cut_m)}",
    ]
    if mission.waypoints:
        out.append(f"speed_m_s = {_f(mission.speed_m_s)}")
    if mission.accel_m_s2 is not None:
        out.append(f"accel_m_s2 = {_f(mission.accel_m_s2)}")
    for w in mission.waypoints:
        out += ["", "[[waypoints]]", f"position_m = {_v(w.position_enu_m)}"]
        if w.speed_m_s is not None:
            out.append(f"speed_m_s = {_f(w.speed_m_s)}")
        if w.hold_s:
            out.append(f"hold_s = {_f(w.hold_s)}")
        if w.yaw_enu_rad is not None:
            out.append(f"yaw_deg = {_f(rad_to_deg(w.yaw_enu_rad))}")
    t = mission.trajectory_spec
    if t is not None:
        out += ["", "[trajectory]", f"kind = {_s(t['kind'])}"]
        names = {
            "center_enu_m": "center_m",
            "start_enu_m": "start_m",
            "velocity_enu_m_s": "velocity_m_s",
            "step_enu_m": "step_m",
        }
        for key, value in t.items():
            if key == "kind":
                continue
            if key == "yaw_enu_rad":
                out.append(f"yaw_deg = {_f(rad_to_deg(value))}")
            elif isinstance(value, tuple):
                out.append(f"{names[key]} = {_v(value)}")
            else:
                out.append(f"{key} = {_f(value)}")
    for z in mission.zones:
        out += ["", "[[zones]]", f"name = {_s(z.name)}"]
        if isinstance(z, SphereZone):
            out += ['kind = "sphere"', f"center_m = {_v(z.center_enu_m)}", f"radius_m = {_f(z.radius_m)}"]
        elif isinstance(z, CylinderZone):
            out += [
                'kind = "cylinder"',
                f"center_m = {_v(z.center_enu_m)}",
                f"radius_m = {_f(z.radius_m)}",
                f"z_range_m = {_v((z.z_min_m, z.z_max_m))}",
            ]
        elif isinstance(z, PolygonZone):
            out += [
                'kind = "polygon"',
                "vertices_m = [" + ", ".join(_v(v) for v in z.vertices_enu_m) + "]",
                f"z_range_m = {_v((z.z_min_m, z.z_max_m))}",
            ]
    g = mission.geofence
    if g is not None:
        out += ["", "[geofence]"]
        if g.max_distance_m is not None:
            out.append(f"max_distance_m = {_f(g.max_distance_m)}")
        if g.max_altitude_m is not None:
            out.append(f"max_altitude_m = {_f(g.max_altitude_m)}")
        for area in g.inclusion:
            if isinstance(area, CylinderZone):
                out += [
                    "",
                    "[[geofence.circles]]",
                    f"name = {_s(area.name)}",
                    f"center_m = {_v(area.center_enu_m)}",
                    f"radius_m = {_f(area.radius_m)}",
                ]
            else:
                out += [
                    "",
                    "[[geofence.polygons]]",
                    f"name = {_s(area.name)}",
                    "vertices_m = [" + ", ".join(_v(v) for v in area.vertices_enu_m) + "]",
                ]
    return "\n".join(out) + "\n"
