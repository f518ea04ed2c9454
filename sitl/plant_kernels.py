"""The plant side of one inner step, compiled (`offboard.jit`; hot path): the actuators' limits,
SIH's angular damper and drag, and the whole step of the rotor model on the rigid plant.

`InnerLoop._inner_step` (sitl.inner_loop) runs one of two ways, with the same kernels:

* in general: the gyro, PX4's inner loop (or the paper's law), `clamp_kernel`,
  `body_loads_kernel`, then in Python what only some flights have (disturbances, wind, faults, a
  recorded external force), then the plant's own step (JSBSim or `rigid_step_kernel`) and the
  estimator's push;
* the rotor model flown by PX4's controller with nothing of that list: `rotor_actuate_kernel`,
  the gyro, `px4_inner_step_kernel`, the clamp and the loads in one call, then the plant's step
  (JSBSim) and the EKF2 push; on the rigid plant `rotor_rigid_step_kernel` adds the rigid step
  and the push to it, and `rotor_rigid_steps_kernel` runs the steps until the next outer step
  or setpoint in one call. The same functions in the same order: the same numbers.

Memory: the kernels work in place on the arrays their owners keep (`Gyro.gs`, `Px4RateLoop.st`,
`RigidBodyDynamics.x`, ...); `io` holds what one step leaves for Python (`IO_*`)."""

from __future__ import annotations

from offboard.frames import euler_zyx_to_quat
from offboard.jit import njit
from sitl.dynamics.rigid import rigid_step_kernel
from sitl.ekf2_model import ekf2_push_kernel
from sitl.px4_sih import px4_inner_step_kernel
from sitl.sensors import gyro_kernel

#: `io`: the gyro's sample (FLU, rad/s), the thrust (N) and FLU torque (N m) the actuators applied
#: (within the limits, before damping and drag)
IO_OMEGA, IO_THRUST, IO_TORQUE = 0, 3, 4
IO_N = 7
#: the limits (`lim`): FLU torque maxima (N m), thrust maximum (N); `sat`: inner steps clamped,
#: per torque axis, then thrust (float64 counters)
LIM_THRUST = 3

#: PX4's quaternion of the rigid plant's Euler angles, compiled from the one source
#: (`offboard.frames.euler_zyx_to_quat`, which the interpreter keeps calling as it is)
_quat = njit(euler_zyx_to_quat)


@njit
def clamp_kernel(lim, sat, f: float, tx: float, ty: float, tz: float) -> tuple[float, float, float, float]:
    """The plant's own actuator limits: thrust into [0, lim[3]], each FLU torque into +-lim[i],
    whatever the inner loop commanded; each clamp counted in `sat` (steps, per axis)."""
    lx, ly, lz = lim[0], lim[1], lim[2]
    if tx > lx or tx < -lx:
        tx = lx if tx > 0.0 else -lx
        sat[0] += 1.0
    if ty > ly or ty < -ly:
        ty = ly if ty > 0.0 else -ly
        sat[1] += 1.0
    if tz > lz or tz < -lz:
        tz = lz if tz > 0.0 else -lz
        sat[2] += 1.0
    f_max = lim[LIM_THRUST]
    if f > f_max or f < 0.0:
        f = f_max if f > 0.0 else 0.0
        sat[3] += 1.0
    return f, tx, ty, tz


@njit
def body_loads_kernel(
    tx: float, ty: float, tz: float, w0: float, w1: float, w2: float, kw: float,
    v0: float, v1: float, v2: float, a0: float, a1: float, a2: float, kv: float,
) -> tuple[float, float, float, float, float, float]:  # fmt: skip
    """SIH's angular damper -kw omega on the FLU torque (true body rates w; kw > 0) and its
    first-order drag -kv (v - wind) as an ENU force (kv > 0; zero force otherwise): the torque
    and the force. `a` is the wind's velocity (zeros without wind: v - 0 is v exactly)."""
    if kw > 0.0:
        tx, ty, tz = tx - kw * w0, ty - kw * w1, tz - kw * w2
    fx = fy = fz = 0.0
    if kv > 0.0:
        fx, fy, fz = -kv * (v0 - a0), -kv * (v1 - a1), -kv * (v2 - a2)
    return tx, ty, tz, fx, fy, fz


@njit
def rotor_actuate_kernel(
    gs, gn, gk: int, st, c, rc, u, out, lim, sat, io,
    w0: float, w1: float, w2: float, qw: float, qx: float, qy: float, qz: float, landed: bool,
    v0: float, v1: float, v2: float,
    dw: float, dx: float, dy: float, dz: float, rates_sp: bool, s0: float, s1: float, s2: float,
    yaw_rate_sp: float, thrust_sp: float, armed: bool, kw: float, kv: float,
) -> tuple[float, float, float, float, float, float, float]:  # fmt: skip
    """The rotor model flown by PX4's inner loop, up to the plant, nothing else acting: the gyro
    on the true rates w (row `gk` of `gn`), `px4_inner_step_kernel` on the true attitude q and the
    setpoint (d: attitude, s: rates when `rates_sp`), the clamp, the damper and the drag on the
    true velocity v. Returns the thrust (N), FLU torque (N m) and ENU force (N) for the plant's
    step; the gyro's sample and what was applied go to `io`."""
    o0, o1, o2 = gyro_kernel(gs, gn, gk, w0, w1, w2)
    io[IO_OMEGA], io[IO_OMEGA + 1], io[IO_OMEGA + 2] = o0, o1, o2
    px4_inner_step_kernel(
        st, c, rc, u, o0, o1, o2, qw, qx, qy, qz, rates_sp, s0, s1, s2,
        dw, dx, dy, dz, yaw_rate_sp, thrust_sp, armed, landed, out,
    )  # fmt: skip
    f, tx, ty, tz = clamp_kernel(lim, sat, out[0], out[1], out[2], out[3])
    io[IO_THRUST], io[IO_TORQUE], io[IO_TORQUE + 1], io[IO_TORQUE + 2] = f, tx, ty, tz
    tx, ty, tz, fx, fy, fz = body_loads_kernel(tx, ty, tz, w0, w1, w2, kw, v0, v1, v2, 0.0, 0.0, 0.0, kv)
    return max(f, 0.0), tx, ty, tz, fx, fy, fz


@njit
def rotor_rigid_step_kernel(
    gs, gn, gk: int, st, c, rc, u, out, lim, sat, io, x, es, ec, en, ek: int,
    dw: float, dx: float, dy: float, dz: float, rates_sp: bool, s0: float, s1: float, s2: float,
    yaw_rate_sp: float, thrust_sp: float, armed: bool,
    dt: float, t_next: float, mass_kg: float, jx: float, jy: float, jz: float, kw: float, kv: float,
) -> int:  # fmt: skip
    """One inner step of the rotor model flown by PX4's inner loop on the rigid plant, nothing
    else acting: `rotor_actuate_kernel` on the plant's state `x`, the rigid step to `t_next`,
    and the EKF2 push (row `ek` of `en`; `es` empty: no EKF2). Returns the EKF2's next row."""
    qw, qx, qy, qz = _quat(x[6], x[7], x[8])
    f, tx, ty, tz, fx, fy, fz = rotor_actuate_kernel(
        gs, gn, gk, st, c, rc, u, out, lim, sat, io, x[9], x[10], x[11], qw, qx, qy, qz,
        x[12] != 0.0, x[3], x[4], x[5], dw, dx, dy, dz, rates_sp, s0, s1, s2,
        yaw_rate_sp, thrust_sp, armed, kw, kv,
    )  # fmt: skip
    rigid_step_kernel(x, f, tx, ty, tz, dt, fx, fy, fz, mass_kg, jx, jy, jz)
    if es.shape[0] == 0:
        return ek
    qw, qx, qy, qz = _quat(x[6], x[7], x[8])
    return ekf2_push_kernel(es, ec, en, ek, qw, qx, qy, qz, t_next)


#: `rec`, one row per step of `rotor_rigid_steps_kernel`: the simulated time after the step
#: (steps x dt), the applied FLU torque (N m), the plant's Euler angles (ENU/FLU ZYX, rad)
REC_T, REC_TORQUE, REC_EULER = 0, 1, 4
REC_N = 7


@njit
def rotor_rigid_steps_kernel(
    n: int, gs, gn, gk: int, st, c, rc, u, out, lim, sat, io, x, es, ec, en, ek: int,
    dw: float, dx: float, dy: float, dz: float, rates_sp: bool, s0: float, s1: float, s2: float,
    yaw_rate_sp: float, thrust_sp: float, armed: bool,
    dt: float, t: float, mass_kg: float, jx: float, jy: float, jz: float, kw: float, kv: float,
    k0: int, rec,
) -> tuple[int, float]:  # fmt: skip
    """`n` consecutive `rotor_rigid_step_kernel` steps on one setpoint (the gyro's rows gk,
    gk + 1, ...; the plant's clock from `t`, t += dt per step): the EKF2's next row and the
    plant's clock after them. With `rec` not empty, its row i records step i (`REC_*`; the
    simulated time counted from `k0` steps)."""
    record = rec.shape[0] > 0
    for i in range(n):
        t = t + dt
        ek = rotor_rigid_step_kernel(
            gs, gn, gk + i, st, c, rc, u, out, lim, sat, io, x, es, ec, en, ek,
            dw, dx, dy, dz, rates_sp, s0, s1, s2, yaw_rate_sp, thrust_sp, armed,
            dt, t, mass_kg, jx, jy, jz, kw, kv,
        )  # fmt: skip
        if record:
            rec[i, REC_T] = (k0 + i + 1) * dt
            rec[i, REC_TORQUE] = io[IO_TORQUE]
            rec[i, REC_TORQUE + 1] = io[IO_TORQUE + 1]
            rec[i, REC_TORQUE + 2] = io[IO_TORQUE + 2]
            rec[i, REC_EULER], rec[i, REC_EULER + 1], rec[i, REC_EULER + 2] = x[6], x[7], x[8]
    return ek, t
