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
from collections.abc import Sequence

import numpy as np

from offboard.frames import GRAVITY_M_S2, Vec3, euler_zyx_to_quat, quat_to_euler_zyx
from offboard.jit import njit
from sitl.dynamics.base import PlantState
from sitl.vehicle import VehicleModel

_sin = math.sin
_cos = math.cos
_PI = math.pi


@njit
def _deriv(phi, theta, psi, p, q, r, a, gx, gy, gz, tx, ty, tz, jx, jy, jz, jyz, jzx, jxy):
    """(v_dot, xi_dot, Omega_dot) of eqs. (2a), (3b), (2b) at attitude xi, body rates Omega;
    `a` = f_T / m, (gx, gy, gz) = F_ext / m, j.. = J differences (jyz = J_y - J_z, ...)."""
    sf, cf = _sin(phi), _cos(phi)
    st, ct = _sin(theta), _cos(theta)
    ss, cs = _sin(psi), _cos(psi)
    tt = st / ct
    return (
        a * (cf * cs * st + sf * ss) + gx,
        a * (cf * ss * st - sf * cs) + gy,
        a * (cf * ct) - GRAVITY_M_S2 + gz,
        p + sf * tt * q + cf * tt * r,
        cf * q - sf * r,
        (sf * q + cf * r) / ct,
        (jyz * q * r + tx) / jx,  # -Omega x J Omega + tau
        (jzx * p * r + ty) / jy,
        (jxy * p * q + tz) / jz,
    )


def rk4_step(
    x: Sequence[float],
    h: float,
    thrust_n: float,
    tx: float,
    ty: float,
    tz: float,
    fx: float,
    fy: float,
    fz: float,
    mass_kg: float,
    inertia_kg_m2: Vec3,
) -> tuple[float, ...]:
    """One classical RK4 step of eqs. (2)-(5) with thrust, FLU torque and ENU world force held:
    x = (p ENU, v ENU, xi = (phi, theta, psi), Omega FLU) -> the state `h` later, yaw wrapped to
    (-pi, pi]. No ground. The one rigid-body integrator of the project: the SITL's `rigid`
    backend and the closed-loop study (offboard.evaluation.closed_loop) both step with it
    (`rk4_kernel`, compiled, on the state as a tuple of 12 floats)."""
    xt = x if type(x) is tuple else tuple(x)
    return rk4_kernel(
        xt, float(h), float(thrust_n), float(tx), float(ty), float(tz), float(fx), float(fy), float(fz),
        float(mass_kg), float(inertia_kg_m2[0]), float(inertia_kg_m2[1]), float(inertia_kg_m2[2]),
    )  # fmt: skip


@njit
def rk4_kernel(
    x: tuple[float, ...], h: float, thrust_n: float, tx: float, ty: float, tz: float,
    fx: float, fy: float, fz: float, mass_kg: float, jx: float, jy: float, jz: float,
) -> tuple[float, ...]:  # fmt: skip
    """`rk4_step` compiled (`offboard.jit`): the stages are scalars (p_dot = v needs no
    derivative call; the velocities of each stage are v + c h v_dot)."""
    m = mass_kg
    jyz, jzx, jxy = jy - jz, jz - jx, jx - jy
    a = thrust_n / m
    gx, gy, gz = fx / m, fy / m, fz / m
    px, py, pz, vx, vy, vz, phi, th, psi, p, q, r = x
    hh = 0.5 * h
    k1 = _deriv(phi, th, psi, p, q, r, a, gx, gy, gz, tx, ty, tz, jx, jy, jz, jyz, jzx, jxy)
    vx2, vy2, vz2 = vx + hh * k1[0], vy + hh * k1[1], vz + hh * k1[2]
    k2 = _deriv(
        phi + hh * k1[3], th + hh * k1[4], psi + hh * k1[5], p + hh * k1[6], q + hh * k1[7], r + hh * k1[8],
        a, gx, gy, gz, tx, ty, tz, jx, jy, jz, jyz, jzx, jxy,
    )  # fmt: skip
    vx3, vy3, vz3 = vx + hh * k2[0], vy + hh * k2[1], vz + hh * k2[2]
    k3 = _deriv(
        phi + hh * k2[3], th + hh * k2[4], psi + hh * k2[5], p + hh * k2[6], q + hh * k2[7], r + hh * k2[8],
        a, gx, gy, gz, tx, ty, tz, jx, jy, jz, jyz, jzx, jxy,
    )  # fmt: skip
    vx4, vy4, vz4 = vx + h * k3[0], vy + h * k3[1], vz + h * k3[2]
    k4 = _deriv(
        phi + h * k3[3], th + h * k3[4], psi + h * k3[5], p + h * k3[6], q + h * k3[7], r + h * k3[8],
        a, gx, gy, gz, tx, ty, tz, jx, jy, jz, jyz, jzx, jxy,
    )  # fmt: skip
    h6 = h / 6.0
    psi_n = psi + h6 * (k1[5] + 2.0 * k2[5] + 2.0 * k3[5] + k4[5])
    if psi_n > _PI or psi_n <= -_PI:  # keep yaw in (-pi, pi]
        psi_n = math.atan2(_sin(psi_n), _cos(psi_n))
    return (
        px + h6 * (vx + 2.0 * vx2 + 2.0 * vx3 + vx4),
        py + h6 * (vy + 2.0 * vy2 + 2.0 * vy3 + vy4),
        pz + h6 * (vz + 2.0 * vz2 + 2.0 * vz3 + vz4),
        vx + h6 * (k1[0] + 2.0 * k2[0] + 2.0 * k3[0] + k4[0]),
        vy + h6 * (k1[1] + 2.0 * k2[1] + 2.0 * k3[1] + k4[1]),
        vz + h6 * (k1[2] + 2.0 * k2[2] + 2.0 * k3[2] + k4[2]),
        phi + h6 * (k1[3] + 2.0 * k2[3] + 2.0 * k3[3] + k4[3]),
        th + h6 * (k1[4] + 2.0 * k2[4] + 2.0 * k3[4] + k4[4]),
        psi_n,
        p + h6 * (k1[6] + 2.0 * k2[6] + 2.0 * k3[6] + k4[6]),
        q + h6 * (k1[7] + 2.0 * k2[7] + 2.0 * k3[7] + k4[7]),
        r + h6 * (k1[8] + 2.0 * k2[8] + 2.0 * k3[8] + k4[8]),
    )


#: the rigid plant's memory (`RigidBodyDynamics.x`): the 12 states of `rk4_step`, then 1.0
#: while landed (resting on the ground), else 0.0
X_LANDED = 12
X_N = 13


@njit
def rigid_step_kernel(
    x, thrust_n: float, tx: float, ty: float, tz: float, dt_s: float,
    fx: float, fy: float, fz: float, mass_kg: float, jx: float, jy: float, jz: float,
) -> None:  # fmt: skip
    """`RigidBodyDynamics.step` on its memory `x` (in place): resting on the ground until the
    net vertical acceleration is upward, one `rk4_kernel` step, a touchdown at z <= 0
    (velocities and tilt zeroed, yaw kept)."""
    if x[X_LANDED] != 0.0:
        az = thrust_n * _cos(x[6]) * _cos(x[7]) / mass_kg - GRAVITY_M_S2 + fz / mass_kg
        if az <= 0.0:
            return
        x[X_LANDED] = 0.0
    xt = (x[0], x[1], x[2], x[3], x[4], x[5], x[6], x[7], x[8], x[9], x[10], x[11])
    nx = rk4_kernel(xt, dt_s, thrust_n, tx, ty, tz, fx, fy, fz, mass_kg, jx, jy, jz)
    if nx[2] <= 0.0:  # touchdown
        x[0], x[1], x[8] = nx[0], nx[1], nx[8]
        for i in (2, 3, 4, 5, 6, 7, 9, 10, 11):
            x[i] = 0.0
        x[X_LANDED] = 1.0
        return
    for i in range(12):
        x[i] = nx[i]


class RigidBodyDynamics:
    name = "rigid"

    def __init__(self, model: VehicleModel) -> None:
        self.model = model
        #: the model's mass and principal inertia as floats (the compiled step's argument types)
        self.mass_kg = float(model.mass_kg)
        self.inertia_kg_m2 = (
            float(model.inertia_kg_m2[0]),
            float(model.inertia_kg_m2[1]),
            float(model.inertia_kg_m2[2]),
        )
        #: `rigid_step_kernel`'s memory (`X_*`)
        self.x = np.zeros(X_N)
        self.reset()

    @property
    def landed(self) -> bool:
        """True while the vehicle rests on the ground."""
        return self.x[X_LANDED] != 0.0

    def reset(self, p_enu_m: Vec3 = (0.0, 0.0, 0.0), yaw_enu_rad: float = 0.0) -> None:
        self.t_s = 0.0
        x = self.x
        x[:] = 0.0
        x[0], x[1], x[2] = float(p_enu_m[0]), float(p_enu_m[1]), float(p_enu_m[2])
        x[8] = float(yaw_enu_rad)
        if p_enu_m[2] <= 0.0:
            x[2] = 0.0
            x[X_LANDED] = 1.0

    def set_state(self, p_enu_m: Vec3, v_enu_m_s: Vec3, q_enu_flu, omega_flu_rad_s: Vec3) -> None:
        """Put the vehicle in this state (airborne if z > 0; at z <= 0 it is landed at rest)."""
        phi, theta, psi = quat_to_euler_zyx(q_enu_flu)
        x = self.x
        x[0:3] = p_enu_m
        x[3:6] = v_enu_m_s
        x[6], x[7], x[8] = phi, theta, psi
        x[9:12] = omega_flu_rad_s
        x[X_LANDED] = 0.0
        if p_enu_m[2] <= 0.0:
            x[2:8] = 0.0
            x[9:12] = 0.0
            x[X_LANDED] = 1.0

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
        j = self.inertia_kg_m2
        rigid_step_kernel(self.x, thrust_n, tx, ty, tz, dt_s, fx, fy, fz, self.mass_kg, j[0], j[1], j[2])
        self.t_s += dt_s

    def state(self) -> PlantState:
        x = self.x.tolist()
        q = euler_zyx_to_quat(x[6], x[7], x[8])
        return PlantState(
            self.t_s,
            (x[0], x[1], x[2]),
            (x[3], x[4], x[5]),
            q,
            (x[6], x[7], x[8]),
            (x[9], x[10], x[11]),
            x[X_LANDED] != 0.0,
        )
