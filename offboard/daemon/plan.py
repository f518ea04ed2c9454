"""The flight plan the daemon flies: take-off from where the vehicle is, then the mission.

Pure (time passed in). Take-off is part of the mission: from the position at the start of the
flight (usually on the ground) the reference climbs vertically to the altitude of the mission's
start point, then moves horizontally to it, each segment a rest-to-rest quintic
``s(x) = 10x^3 - 15x^4 + 6x^5`` (continuous velocity and acceleration; peak speed
``1.875 d / T``, so ``T = max(min_segment_s, 1.875 d / speed)``). Heading turns from the current
one to the mission's start heading during the climb. A segment shorter than `skip_below_m` is
left out. Then the mission's reference is sampled at ``t - takeoff_end_s``; the plan is done at
``takeoff_end_s + trajectory.duration_s``. Resuming after a pause uses the same construction to
join the mission at `mission_start_s` from wherever the vehicle is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from offboard.control.types import Reference
from offboard.errors import ConfigError
from offboard.frames import Vec3, wrap_pi


@dataclass(frozen=True, slots=True)
class TakeoffSettings:
    """How the daemon climbs to the mission's start (SI units)."""

    climb_speed_m_s: float = 1.0
    horizontal_speed_m_s: float = 2.0
    min_segment_s: float = 1.0
    skip_below_m: float = 0.05

    def __post_init__(self) -> None:
        for name in ("climb_speed_m_s", "horizontal_speed_m_s", "min_segment_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(name, f"{value!r} is not a positive number", "give a value > 0")


def quintic(x: float) -> tuple[float, float, float]:
    """s, ds/dx, d2s/dx2 of the rest-to-rest quintic on x in [0, 1] (clamped outside)."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    x2 = x * x
    return (
        x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        30.0 * x2 * (1.0 - x) * (1.0 - x),
        60.0 * x - 180.0 * x2 + 120.0 * x2 * x,
    )


@dataclass(frozen=True, slots=True)
class _Segment:
    t0_s: float
    duration_s: float
    p_from: Vec3
    p_to: Vec3
    yaw_from_rad: float
    yaw_delta_rad: float


class FlightPlan:
    """Take-off segments followed by `trajectory` (anything with `duration_s`, `sample(t_s)`,
    `start_enu_m` or `sample(0)`, and optionally `waypoint_index(t_s)`)."""

    def __init__(
        self,
        trajectory: Any,
        p0_enu_m: Vec3,
        yaw0_enu_rad: float,
        t0_s: float,
        settings: TakeoffSettings = TakeoffSettings(),
        mission_start_s: float = 0.0,
    ) -> None:
        self.trajectory = trajectory
        self.t0_s = t0_s
        #: mission time the plan joins the mission at (> 0 when resuming after a pause)
        self.mission_start_s = max(0.0, float(mission_start_s))
        start_ref = trajectory.sample(self.mission_start_s)
        sp = start_ref.p_enu_m
        start = (float(sp[0]), float(sp[1]), float(sp[2]))
        yaw_start = float(start_ref.yaw_enu_rad)
        self.segments: list[_Segment] = []
        t = t0_s
        p = (float(p0_enu_m[0]), float(p0_enu_m[1]), float(p0_enu_m[2]))
        yaw_delta = wrap_pi(yaw_start - yaw0_enu_rad)
        climb_to = (p[0], p[1], start[2])
        dz = abs(climb_to[2] - p[2])
        horizontal = math.dist(climb_to[:2], start[:2])
        yaw_done = False
        if dz >= settings.skip_below_m:
            dur = max(settings.min_segment_s, 1.875 * dz / settings.climb_speed_m_s)
            self.segments.append(_Segment(t, dur, p, climb_to, yaw0_enu_rad, yaw_delta))
            yaw_done = True
            t += dur
            p = climb_to
        if horizontal >= settings.skip_below_m:
            dur = max(settings.min_segment_s, 1.875 * horizontal / settings.horizontal_speed_m_s)
            y_from = yaw_start if yaw_done else yaw0_enu_rad
            self.segments.append(_Segment(t, dur, p, start, y_from, 0.0 if yaw_done else yaw_delta))
            t += dur
        self.takeoff_end_s = t
        self.end_s = t + max(0.0, float(trajectory.duration_s) - self.mission_start_s)
        self._final_yaw = yaw_start if self.segments else yaw0_enu_rad

    def done(self, t_s: float) -> bool:
        return t_s >= self.end_s

    def in_takeoff(self, t_s: float) -> bool:
        return t_s < self.takeoff_end_s

    def mission_time(self, t_s: float) -> float:
        """Mission time at vehicle time `t_s` (0 during take-off)."""
        return self.mission_start_s + max(0.0, t_s - self.takeoff_end_s)

    def reference(self, t_s: float) -> Reference:
        if t_s >= self.takeoff_end_s:
            return self.trajectory.sample(self.mission_time(t_s))
        seg = self.segments[0]
        for candidate in self.segments:
            if t_s >= candidate.t0_s:
                seg = candidate
        x = (t_s - seg.t0_s) / seg.duration_s
        s, s1, s2 = quintic(x)
        d = seg.duration_s
        dx, dy, dz = (b - a for a, b in zip(seg.p_from, seg.p_to))
        x0, y0, z0 = seg.p_from
        kv, ka = s1 / d, s2 / (d * d)
        yaw = wrap_pi(seg.yaw_from_rad + s * seg.yaw_delta_rad)
        return Reference(
            (x0 + s * dx, y0 + s * dy, z0 + s * dz),
            (kv * dx, kv * dy, kv * dz),
            (ka * dx, ka * dy, ka * dz),
            yaw,
            kv * seg.yaw_delta_rad,
        )

    def waypoint_index(self, t_s: float) -> int:
        """0 during take-off, else the mission's 1-based waypoint index (1 if it has none)."""
        if t_s < self.takeoff_end_s:
            return 0
        fn = getattr(self.trajectory, "waypoint_index", None)
        return int(fn(self.mission_time(t_s))) if fn is not None else 1
