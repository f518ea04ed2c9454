"""Missions for the daemon tests, built directly from the mission package's types."""

from __future__ import annotations

import math

from offboard.mission.model import Geofence, Mission
from offboard.mission.trajectory import PathVertex, WaypointTrajectory


def waypoint_mission(points, on_complete="hold", speed_m_s=2.0, geofence=None, zones=(), name="test"):
    """A mission flying straight legs through `points` (ENU, m), stopping at each corner."""
    vertices = [PathVertex(tuple(map(float, p)), waypoint=i) for i, p in enumerate(points)]
    n = len(vertices)
    traj = WaypointTrajectory(
        vertices,
        [speed_m_s] * (n - 1),
        list(range(1, n)),
        [0.0] * n,
        accel_m_s2=2.0,
        jerk_m_s3=8.0,
        max_climb_m_s=3.0,
        max_descent_m_s=1.5,
        yaw_rate_rad_s=math.radians(45.0),
        waypoint_count=n,
        initial_yaw_enu_rad=0.0,
    )
    return Mission(
        name=name,
        source="<test>",
        frame="enu",
        trajectory=traj,
        zones=tuple(zones),
        on_complete=on_complete,
        geofence=geofence,
    )


__all__ = ["Geofence", "waypoint_mission"]
