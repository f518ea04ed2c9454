"""The vehicle state: what the link decodes from telemetry and every controller consumes.

It lives at the package root because both the link (which knows no control law) and the control
laws (which know no wire) use it. In the control frame: world ENU, body FLU (see
`offboard.frames`); vectors are tuples of floats, time is the vehicle's, passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

from offboard.frames import Quat, Vec3

ZERO3: Vec3 = (0.0, 0.0, 0.0)
Q_IDENTITY: Quat = (1.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True, slots=True)
class VehicleState:
    """Estimated vehicle state at vehicle time `t_s` (telemetry timestamp, seconds)."""

    t_s: float
    p_enu_m: Vec3
    v_enu_m_s: Vec3
    q_enu_flu: Quat = Q_IDENTITY
    omega_flu_rad_s: Vec3 = ZERO3
