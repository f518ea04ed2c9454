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

from offboard.errors import ConfigError
from sitl.dynamics.base import Dynamics, PlantState
from sitl.dynamics.jsbsim_backend import JsbsimDynamics
from sitl.dynamics.rigid import RigidBodyDynamics
from sitl.vehicle import VehicleModel

__all__ = ["BACKENDS", "Dynamics", "JsbsimDynamics", "PlantState", "RigidBodyDynamics", "make_dynamics"]

BACKENDS = ("jsbsim", "rigid")


def make_dynamics(name: str, model: VehicleModel, dt_s: float) -> Dynamics:
    """Build a backend by name (`jsbsim` or `rigid`) for steps of `dt_s`."""
    if name == "rigid":
        return RigidBodyDynamics(model)
    if name == "jsbsim":
        return JsbsimDynamics(model, dt_s)
    raise ConfigError("--dynamics", f"unknown backend {name!r}", f"choose one of {', '.join(BACKENDS)}")
