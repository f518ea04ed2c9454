"""Thrust and attitude setpoint from the commanded acceleration (paper eq. 21-22).

T = u + g e3 (ENU, per unit mass): f_T = m |T| (eq. 21); PX4's normalized thrust is
t = t_h |T| / g with hover thrust t_h (MPC_THR_HOVER). The attitude puts body z along T with
heading psi: y_c = (-sin psi, cos psi, 0), x_b = y_c x z_b / |.|, y_b = z_b x x_b (PX4's
bodyzToAttitude), R = [x_b y_b z_b]. Its ZYX Euler angles are exactly eq. 22's
(phi_d, theta_d) with yaw psi wherever eq. 22 is defined (T_z > 0), and it has no Euler
singularity. |T| = 0 gives a level attitude (body z = up) with heading psi; x_b is taken from
the heading when z_b is (numerically) along y_c, i.e. at 90 deg roll.
"""

from __future__ import annotations

import math

from offboard.frames import GRAVITY_M_S2, Quat, rotmat_elements_to_quat
from offboard.jit import njit


@njit
def attitude_from_thrust(tx: float, ty: float, tz: float, yaw_enu_rad: float) -> Quat:
    """q_enu_flu with body z along T = (tx, ty, tz) and ZYX yaw `yaw_enu_rad`. Compiled
    (`offboard.jit`): the outer law's setpoint at every step."""
    n = math.sqrt(tx * tx + ty * ty + tz * tz)
    if n < 1e-12:
        zx, zy, zz = 0.0, 0.0, 1.0
    else:
        zx, zy, zz = tx / n, ty / n, tz / n
    sy, cy = math.sin(yaw_enu_rad), math.cos(yaw_enu_rad)
    # x_b = y_c x z_b with y_c = (-sy, cy, 0)
    xx, xy, xz = cy * zz, sy * zz, -sy * zy - cy * zx
    nx = math.sqrt(xx * xx + xy * xy + xz * xz)
    if nx < 1e-9:  # z_b along y_c (90 deg roll): keep the heading direction for x_b
        xx, xy, xz = cy, sy, 0.0
        nx = 1.0
    xx, xy, xz = xx / nx, xy / nx, xz / nx
    # y_b = z_b x x_b
    yx = zy * xz - zz * xy
    yy = zz * xx - zx * xz
    yz = zx * xy - zy * xx
    return rotmat_elements_to_quat(xx, yx, zx, xy, yy, zy, xz, yz, zz)


def thrust_norm_from_accel(tx: float, ty: float, tz: float, hover_thrust_norm: float) -> float:
    """PX4 normalized thrust t = t_h |T| / g."""
    return hover_thrust_norm * math.sqrt(tx * tx + ty * ty + tz * tz) / GRAVITY_M_S2


def euler_eq22(ux: float, uy: float, uz: float, yaw_rad: float) -> tuple[float, float]:
    """The paper's eq. 22 (roll_d, pitch_d), as printed, for comparison (defined for u_z + g > 0)."""
    g = GRAVITY_M_S2
    theta = math.atan((ux * math.cos(yaw_rad) + uy * math.sin(yaw_rad)) / (uz + g))
    phi = math.atan(math.cos(theta) * (ux * math.sin(yaw_rad) - uy * math.cos(yaw_rad)) / (uz + g))
    return phi, theta
