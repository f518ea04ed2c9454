"""State and command types shared by the controllers, the daemon and the SITL.

All in the control frame: world ENU, body FLU (see `offboard.frames`). Vectors are tuples of
floats (cheap to build and immutable); time is passed in, never read from a clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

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


class Diagnostics(NamedTuple):
    """Per-step diagnostics (immutable; a NamedTuple rather than a frozen dataclass because
    one is built in every control step and a frozen dataclass this size costs ~2 us to build).
    `active_constraints`: labels "zone:<name|index>", "tilt",
    "thrust_min", "thrust_max"; `multipliers`: their KKT multipliers (m/s^2); flags as in
    `offboard.control.position.PositionOutput`; `clearance_m`: smallest signed distance to a
    zone (inf without zones); `accel_demand_enu_m_s2`: the unconstrained demand."""

    active_constraints: tuple[str, ...] = ()
    multipliers: tuple[float, ...] = ()
    thrust_limited: bool = False
    tilt_limited: bool = False
    tilt_relaxed: bool = False
    infeasible: bool = False
    zone_slack_m_s2: float = 0.0
    clearance_m: float = math.inf
    accel_demand_enu_m_s2: Vec3 = (0.0, 0.0, 0.0)
    valid: bool = True
    #: the offset-free law's modelled disturbance acceleration D = d_hat - c_hat v (m/s^2) and
    #: drag estimate c_hat (1/s); NaN for controllers without an observer
    disturbance_enu_m_s2: Vec3 = (math.nan, math.nan, math.nan)
    drag_per_s: float = math.nan


class ControlOutput(NamedTuple):
    """What a controller returns for one sample (ENU/FLU; immutable)."""

    target: AttitudeTarget
    accel_enu_m_s2: Vec3
    diagnostics: Diagnostics


_new = object.__new__
# the slots' descriptors (member descriptors: their __set__ bypasses the frozen __setattr__)
_set_q = vars(AttitudeTarget)["q_enu_flu"].__set__
_set_thrust = vars(AttitudeTarget)["thrust_norm"].__set__


def new_attitude_target(q_enu_flu: Quat, thrust_norm: float) -> AttitudeTarget:
    """`AttitudeTarget(q_enu_flu, thrust_norm)` without the frozen dataclass's `__init__` (its
    two `object.__setattr__` calls): the slots are filled through their descriptors, an equal
    object at ~0.5 us less, for the control step that builds one per sample."""
    a = _new(AttitudeTarget)
    _set_q(a, q_enu_flu)
    _set_thrust(a, thrust_norm)
    return a
