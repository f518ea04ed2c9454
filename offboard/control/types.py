"""State and command types shared by the controllers, the daemon and the SITL.

All in the control frame: world ENU, body FLU (see `offboard.frames`). Vectors are tuples of
floats (cheap to build and immutable); time is passed in, never read from a clock.
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.frames import Quat, Vec3
from offboard.state import Q_IDENTITY as Q_IDENTITY  # re-exported (was defined here)
from offboard.state import ZERO3 as ZERO3  # re-exported (was defined here)
from offboard.state import VehicleState as VehicleState  # re-exported (was defined here)


@dataclass(frozen=True, slots=True)
class Reference:
    """Desired position and its derivatives at one instant (ENU), plus heading."""

    p_enu_m: Vec3
    v_enu_m_s: Vec3 = ZERO3
    a_enu_m_s2: Vec3 = ZERO3
    yaw_enu_rad: float = 0.0
    yaw_rate_enu_rad_s: float = 0.0


@dataclass(frozen=True, slots=True)
class AttitudeTarget:
    """What the outer loop hands the autopilot: body attitude and normalized collective thrust.

    `q_enu_flu` is the desired attitude (body z along the thrust vector, heading as asked);
    `thrust_norm` is PX4's normalized thrust in [0, 1] (t = t_hover * |T| / g)."""

    q_enu_flu: Quat
    thrust_norm: float
