"""What every plant backend is and reports: `PlantState` and the `Dynamics` protocol (ENU
world, FLU body, SI units). Apart from the backends so that they and the package's
`make_dynamics` import it without a cycle."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from offboard.frames import Quat, Vec3


@dataclass(frozen=True, slots=True)
class PlantState:
    """True plant state at sim time `t_s`. `euler_rad` = (roll, pitch, yaw) ZYX of q_enu_flu;
    `on_ground` is true while the vehicle rests on (or touches) the ground."""

    t_s: float
    p_enu_m: Vec3
    v_enu_m_s: Vec3
    q_enu_flu: Quat
    euler_rad: Vec3
    omega_flu_rad_s: Vec3
    on_ground: bool


class Dynamics(Protocol):
    name: str

    def reset(self, p_enu_m: Vec3 = (0.0, 0.0, 0.0), yaw_enu_rad: float = 0.0) -> None:
        """Put the vehicle at rest at `p_enu_m` (z = 0: landed), level, heading `yaw_enu_rad`."""

    def step(
        self,
        thrust_n: float,
        tx: float,
        ty: float,
        tz: float,
        dt_s: float,
        fx: float = 0.0,
        fy: float = 0.0,
        fz: float = 0.0,
    ) -> None:
        """Advance `dt_s` with thrust, FLU torque (tx, ty, tz) and ENU world force held."""

    def set_state(self, p_enu_m: Vec3, v_enu_m_s: Vec3, q_enu_flu: Quat, omega_flu_rad_s: Vec3) -> None:
        """Put the vehicle in this state (position/velocity ENU, attitude, FLU body rates); above
        the ground it is airborne. For replays and tests."""

    def state(self) -> PlantState: ...
