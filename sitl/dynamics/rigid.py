"""Rigid-body quadrotor, the paper's eqs. (2)-(5) integrated with classical RK4 (plain floats).

State: p, v (ENU), xi = (phi, theta, psi) ZYX Euler angles of R_B^E (eq. 1), Omega (body FLU).

    v_dot     = (R e3 f_T + F_ext) / m - g e3                      (2a, plus an optional world force)
    Omega_dot = J^-1 (-Omega x J Omega + tau)                      (2b; tau includes tau_d)
    p_dot     = v                                                  (3a)
    xi_dot    = T(phi, theta) Omega                                (3b, T of eq. 4)

Ground: z = 0 is the ground plane. While landed the vehicle rests (v = 0, Omega = 0, level) until
the net vertical acceleration is positive; a descent through z = 0 is a touchdown (velocities and
tilt zeroed). Yaw is kept.
"""

from __future__ import annotations

import math

from offboard.frames import GRAVITY_M_S2, Vec3, euler_zyx_to_quat, quat_to_euler_zyx
from sitl.dynamics import PlantState
from sitl.vehicle import VehicleModel

_sin = math.sin
_cos = math.cos
_tan = math.tan


class RigidBodyDynamics:
    name = "rigid"

    def __init__(self, model: VehicleModel) -> None:
        self.model = model
        self._m = model.mass_kg
        self._jx, self._jy, self._jz = model.inertia_kg_m2
        self.reset()

    def reset(self, p_enu_m: Vec3 = (0.0, 0.0, 0.0), yaw_enu_rad: float = 0.0) -> None:
        self.t_s = 0.0
        self._x = [
            float(p_enu_m[0]),
            float(p_enu_m[1]),
            float(p_enu_m[2]),
            0.0,
            0.0,
            0.0,
            0.0,
            0.0,
            float(yaw_enu_rad),
            0.0,
            0.0,
            0.0,
        ]
        self._landed = p_enu_m[2] <= 0.0
        if self._landed:
            self._x[2] = 0.0

    def set_state(self, p_enu_m: Vec3, v_enu_m_s: Vec3, q_enu_flu, omega_flu_rad_s: Vec3) -> None:
        """Put the vehicle in this state (airborne if z > 0; at z <= 0 it is landed at rest)."""
        phi, theta, psi = quat_to_euler_zyx(q_enu_flu)
        self._x = [
            float(p_enu_m[0]),
            float(p_enu_m[1]),
            float(p_enu_m[2]),
            float(v_enu_m_s[0]),
            float(v_enu_m_s[1]),
            float(v_enu_m_s[2]),
            phi,
            theta,
            psi,
            float(omega_flu_rad_s[0]),
            float(omega_flu_rad_s[1]),
            float(omega_flu_rad_s[2]),
        ]
        self._landed = p_enu_m[2] <= 0.0
        if self._landed:
            self._x[2:6] = [0.0, 0.0, 0.0, 0.0]
            self._x[6] = self._x[7] = 0.0
            self._x[9:12] = [0.0, 0.0, 0.0]

    def _deriv(self, x, f_t, tx, ty, tz, fx, fy, fz):
        m = self._m
        jx, jy, jz = self._jx, self._jy, self._jz
        phi, theta, psi = x[6], x[7], x[8]
        p, q, r = x[9], x[10], x[11]
        sf, cf = _sin(phi), _cos(phi)
        st, ct = _sin(theta), _cos(theta)
        ss, cs = _sin(psi), _cos(psi)
        a = f_t / m
        ax = a * (cf * cs * st + sf * ss) + fx / m
        ay = a * (cf * ss * st - sf * cs) + fy / m
        az = a * (cf * ct) - GRAVITY_M_S2 + fz / m
        tt = st / ct
        dphi = p + sf * tt * q + cf * tt * r
        dtheta = cf * q - sf * r
        dpsi = (sf * q + cf * r) / ct
        # Omega x J Omega
        dp = ((jy - jz) * q * r + tx) / jx
        dq = ((jz - jx) * p * r + ty) / jy
        dr = ((jx - jy) * p * q + tz) / jz
        return (x[3], x[4], x[5], ax, ay, az, dphi, dtheta, dpsi, dp, dq, dr)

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
        x = self._x
        if self._landed:
            # resting: lift off only when the net vertical force is upward
            phi, theta = x[6], x[7]
            az = thrust_n * _cos(phi) * _cos(theta) / self._m - GRAVITY_M_S2 + fz / self._m
            if az <= 0.0:
                self.t_s += dt_s
                return
            self._landed = False
        d = self._deriv
        h = dt_s
        k1 = d(x, thrust_n, tx, ty, tz, fx, fy, fz)
        x2 = [x[i] + 0.5 * h * k1[i] for i in range(12)]
        k2 = d(x2, thrust_n, tx, ty, tz, fx, fy, fz)
        x3 = [x[i] + 0.5 * h * k2[i] for i in range(12)]
        k3 = d(x3, thrust_n, tx, ty, tz, fx, fy, fz)
        x4 = [x[i] + h * k3[i] for i in range(12)]
        k4 = d(x4, thrust_n, tx, ty, tz, fx, fy, fz)
        h6 = h / 6.0
        nx = [x[i] + h6 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]) for i in range(12)]
        # keep yaw in (-pi, pi]
        if nx[8] > math.pi or nx[8] <= -math.pi:
            nx[8] = math.atan2(_sin(nx[8]), _cos(nx[8]))
        if nx[2] <= 0.0:  # touchdown
            nx[2] = 0.0
            nx[3] = nx[4] = nx[5] = 0.0
            nx[6] = nx[7] = 0.0
            nx[9] = nx[10] = nx[11] = 0.0
            self._landed = True
        self._x = nx
        self.t_s += dt_s

    def state(self) -> PlantState:
        x = self._x
        q = euler_zyx_to_quat(x[6], x[7], x[8])
        return PlantState(
            self.t_s,
            (x[0], x[1], x[2]),
            (x[3], x[4], x[5]),
            q,
            (x[6], x[7], x[8]),
            (x[9], x[10], x[11]),
            self._landed,
        )
