"""Plant dynamics behind one interface (ENU world, FLU body, SI units).

Two backends, selected by name with `make_dynamics`:

* ``rigid``: RK4 of the paper's eqs. (2)-(5) exactly (Euler-angle attitude, xi_dot = T(phi, theta)
  Omega), plain floats.
* ``jsbsim`` (the default): JSBSim 1.3 with the quadrotor aircraft shipped in
  ``sitl/dynamics/aircraft/quadrotor``, a flat-like non-rotating spherical planet with constant
  g = 9.80665 m/s^2, external body force and moments, four contact points (feet).

Both take collective thrust (N, along body +z), body torque (N m, FLU) and an optional extra
world force (N, ENU: wind) held over one step of `dt_s`, and both start landed. `PlantState` is
what either reports.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from offboard.errors import ConfigError
from offboard.frames import Quat, Vec3
from sitl.vehicle import VehicleModel

BACKENDS = ("jsbsim", "rigid")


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


def make_dynamics(name: str, model: VehicleModel, dt_s: float) -> Dynamics:
    """Build a backend by name (`jsbsim` or `rigid`) for steps of `dt_s`."""
    if name == "rigid":
        from sitl.dynamics.rigid import RigidBodyDynamics

        return RigidBodyDynamics(model)
    if name == "jsbsim":
        from sitl.dynamics.jsbsim_backend import JsbsimDynamics

        return JsbsimDynamics(model, dt_s)
    raise ConfigError("--dynamics", f"unknown backend {name!r}", f"choose one of {', '.join(BACKENDS)}")
