"""Vehicle limits a mission is validated and planned against.

Defaults follow a stock PX4 multicopter (parameter names in brackets), so a mission that passes
`offboard check` with the defaults is one PX4's own position controller could also fly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2


@dataclass(frozen=True, slots=True)
class VehicleLimits:
    """Speed/acceleration/jerk/yaw-rate limits (SI units).

    * ``max_speed_m_s`` (12 m/s, PX4 ``MPC_XY_VEL_MAX``): no leg speed and no reference speed may
      exceed it (a mission asking for more is rejected).
    * ``max_tilt_deg`` (45 deg, ``MPC_TILTMAX_AIR``): bounds the horizontal acceleration a
      reference may ask for, ``max_accel_m_s2 = g * tan(max_tilt_deg)`` (9.81 m/s^2 at 45 deg).
      A parametric reference whose acceleration exceeds it is rejected.
    * ``plan_accel_m_s2`` (3 m/s^2, ``MPC_ACC_HOR``): the acceleration the waypoint planner uses to
      speed up and slow down (a mission's ``accel_m_s2`` may change it, up to ``max_accel_m_s2``).
    * ``plan_jerk_m_s3`` (8 m/s^3, ``MPC_JERK_MAX``): the waypoint planner's jerk bound.
    * ``max_climb_m_s`` (3 m/s, ``MPC_Z_VEL_MAX_UP``) and ``max_descent_m_s`` (1.5 m/s,
      ``MPC_Z_VEL_MAX_DN``): the planner lowers a leg's cruise speed so that its vertical
      component stays within these; a parametric reference that exceeds them is rejected.
    * ``max_yaw_rate_deg_s`` (45 deg/s, ``MPC_YAWRAUTO_MAX``): heading changes of the waypoint
      reference are spread out (and, where needed, the vehicle pauses) to respect it.
    * ``max_range_m`` (10 km): no waypoint or reference point may be farther than this from the
      origin, horizontally or vertically; PX4 itself refuses missions whose first waypoint is more
      than ``MIS_DIST_1WP`` (900 m) away, so this mostly catches typos in coordinates.
    * ``max_duration_s`` (3600 s): longer missions (holds included) are refused; longer than a
      multicopter battery lasts.
    """

    max_speed_m_s: float = 12.0
    max_tilt_deg: float = 45.0
    plan_accel_m_s2: float = 3.0
    plan_jerk_m_s3: float = 8.0
    max_climb_m_s: float = 3.0
    max_descent_m_s: float = 1.5
    max_yaw_rate_deg_s: float = 45.0
    max_range_m: float = 10_000.0
    max_duration_s: float = 3600.0

    def __post_init__(self) -> None:
        for name in (
            "max_speed_m_s",
            "plan_accel_m_s2",
            "plan_jerk_m_s3",
            "max_climb_m_s",
            "max_descent_m_s",
            "max_yaw_rate_deg_s",
            "max_range_m",
            "max_duration_s",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ConfigError(name, f"{value!r} is not a positive number", "give a value > 0")
        if not (0.0 < self.max_tilt_deg < 90.0):
            raise ConfigError(
                "max_tilt_deg",
                f"{self.max_tilt_deg!r} is not in (0, 90)",
                "give a tilt in degrees, e.g. 45 (PX4 MPC_TILTMAX_AIR)",
            )
        if self.plan_accel_m_s2 > self.max_accel_m_s2:
            raise ConfigError(
                "plan_accel_m_s2",
                f"{self.plan_accel_m_s2} exceeds the tilt-limited {self.max_accel_m_s2:.2f} m/s^2",
                "lower it or raise max_tilt_deg",
            )

    @property
    def max_accel_m_s2(self) -> float:
        """Largest acceleration a reference may ask for: g * tan(max tilt)."""
        return GRAVITY_M_S2 * math.tan(math.radians(self.max_tilt_deg))

    @property
    def max_yaw_rate_rad_s(self) -> float:
        return math.radians(self.max_yaw_rate_deg_s)
