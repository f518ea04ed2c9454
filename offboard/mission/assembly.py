"""Mission assembly: a parsed `MissionSpec` (from the TOML loader, the .plan importer or the
autopilot download) checked against the zones, the geofence and the vehicle limits, routed around
the zones, and turned into a `Mission` with its reference. Every problem is a
`MissionError(source, item, problem)` naming the item of the source file."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from offboard.control.types import Reference
from offboard.frames import Vec3
from offboard.geometry import Zone, signed_distance
from offboard.mission.fields import FieldReader
from offboard.mission.limits import VehicleLimits
from offboard.mission.model import Mission, Trajectory
from offboard.mission.parametric import HelixTrajectory, LemniscateTrajectory, LineTrajectory, StepTrajectory
from offboard.mission.routing import Detour, NoPathError, route, segment_clearance
from offboard.mission.spec import MissionSpec
from offboard.mission.trajectory import PathVertex, WaypointTrajectory

#: Sampling step of the reference when checking clearance, limits and the geofence.
CHECK_DT_S = 0.02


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
    rd = FieldReader(source)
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


def _plan_accel(rd: FieldReader, spec: MissionSpec, limits: VehicleLimits) -> float:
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
    rd: FieldReader, spec: MissionSpec, zones: Sequence[Zone], limits: VehicleLimits, i: int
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
    rd: FieldReader, spec: MissionSpec, zones: Sequence[Zone]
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


def _check_detours_in_fence(rd: FieldReader, spec: MissionSpec, detours: Sequence[Detour]) -> None:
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
    rd: FieldReader, t: Mapping[str, Any]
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


def _check_duration(rd: FieldReader, item: str, traj: Trajectory, limits: VehicleLimits) -> None:
    if traj.duration_s > limits.max_duration_s:
        raise rd.error(
            item,
            f"the mission lasts {traj.duration_s:.0f} s, longer than "
            f"VehicleLimits.max_duration_s = {limits.max_duration_s:g} s",
        )


def _check_parametric(
    rd: FieldReader,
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
