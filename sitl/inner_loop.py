"""The emulated PX4's control loops over the plant: the position cascade for hold, land and
take-off (`_outer_step`, at outer_hz), the inner attitude loop (`_inner_step`, at inner_hz:
the paper's predictive law or PX4's attitude/rate controller turn the attitude setpoint into
body torque, with the true attitude and a noisy gyro), the rotor model's PX4 inner loop, and
the plant step with its actuator limits, external forces and faults."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from offboard.control.attitude import attitude_step
from offboard.control.baselines.px4 import (
    Px4AttitudeParams,
    Px4PositionParams,
    attitude_from_thrust_dir,
    px4_attitude_rate_sp,
    px4_rate_control,
    velocity_control,
)
from offboard.control.types import VehicleState
from offboard.frames import Vec3, deg_to_rad, quat_to_euler_zyx
from offboard.jit import warmer
from sitl.commander import Commander
from sitl.disturbances import thrust_disturbance_n, torque_disturbance_nm
from sitl.dynamics.rigid import RigidBodyDynamics, rk4_step
from sitl.ekf2_model import Ekf2Estimator, Ekf2Params
from sitl.plant_kernels import (
    IO_N,
    IO_THRUST,
    IO_TORQUE,
    REC_N,
    body_loads_kernel,
    clamp_kernel,
    rotor_actuate_kernel,
    rotor_rigid_steps_kernel,
)
from sitl.px4_modes import AUTO_LAND, AUTO_LOITER, AUTO_TAKEOFF, MANUAL_MODES, OFFBOARD
from sitl.px4_sih import (
    R_PER,
    Px4InnerParams,
    Px4RateLoop,
    px4_inner_step_kernel,
    rotor_coefficients,
    rotor_output_kernel,
)
from sitl.sensors import Gyro, GyroNoiseParams
from sitl.setpoints import SetpointIntake
from sitl.vehicle import VehicleModel

_NO_RATES = (0.0, 0.0, 0.0)
#: the fused step's EKF2 memory without an EKF2 (empty: no push), and its record without a
#: recorder
_NO_EKF = (np.zeros(0), np.zeros(0), np.zeros((0, 6)), 0)
_NO_REC = np.zeros((0, REC_N))


class InnerLoop(Commander, SetpointIntake):
    """Outer and inner control loops and the plant step."""

    # ------------------------------------------------------------------ time
    def advance(self, duration_s: float) -> None:
        n = int(round(duration_s / self.dt_s))
        left = max(n, 1) if duration_s > 0 else 0
        while left > 0:
            left -= self._inner_step(left)

    def _apply_offboard(self) -> None:
        """The attitude/thrust (or rate) setpoint of OFFBOARD: the setpoint flown now."""
        sp = self.flown_setpoint()
        if sp is None:
            self._thrust_sp = 0.0
            return
        self._thrust_sp = sp.thrust_norm
        if sp.q_enu_flu is not None:
            self._att_sp = sp.q_enu_flu
            self._rates_sp = None
            self._yaw_rate_sp = sp.rates_flu_rad_s[2] if sp.rates_flu_rad_s is not None else 0.0
        else:
            self._rates_sp = sp.rates_flu_rad_s

    def _outer_step(self, dt: float) -> None:
        """Mode-dependent attitude/thrust setpoint (runs at outer_hz). PX4's own position control
        (hold, take-off, land) flies on its estimate, as PX4 does (the truth where the profile
        puts the truth on the wire)."""
        s = self.wire_state
        mode = self.mode
        if mode == OFFBOARD:
            self._apply_offboard()
            return
        self._rates_sp = None
        p = self.params
        pp = self._position_params()
        vs = VehicleState(self.t_s, s.p_enu_m, s.v_enu_m_s, s.q_enu_flu, self.omega_meas)
        tx, ty, tz = self._hold_target
        px, py, pz = s.p_enu_m
        vx = pp.xy_p * (tx - px)
        vy = pp.xy_p * (ty - py)
        n = math.hypot(vx, vy)
        if n > pp.xy_vel_max_m_s:
            vx, vy = vx * pp.xy_vel_max_m_s / n, vy * pp.xy_vel_max_m_s / n
        if mode == AUTO_LAND or mode in MANUAL_MODES:
            agl = pz - self.home_enu_m[2]
            vz = -(p["MPC_LAND_CRWL"] if agl < 1.0 else p["MPC_LAND_SPEED"])
        elif mode == AUTO_TAKEOFF:
            vz = min(p["MPC_TKO_SPEED"], max(-pp.z_vel_max_dn_m_s, pp.z_p * (tz - pz)))
            if abs(tz - pz) < 0.1:
                self._enter_mode(AUTO_LOITER, user=False)
                self._hold_target = (tx, ty, tz)
        else:
            vz = min(max(pp.z_p * (tz - pz), -pp.z_vel_max_dn_m_s), pp.z_vel_max_up_m_s)
        att, _, self._pos_state = velocity_control(
            vs, (vx, vy, vz), (0.0, 0.0, 0.0), self._hold_yaw, pp, self._pos_state, dt
        )
        if mode == AUTO_LAND or mode in MANUAL_MODES:
            if s.on_ground:
                self._touched_down = True
            if self._touched_down:
                # ground contact while descending: cut thrust and stay down (PX4's land detector
                # ramps the thrust to zero at "ground contact")
                att = replace(
                    att, q_enu_flu=attitude_from_thrust_dir((0.0, 0.0, 1.0), self._hold_yaw), thrust_norm=0.0
                )
        else:
            self._touched_down = False
        self._att_sp = att.q_enu_flu
        self._thrust_sp = att.thrust_norm
        self._yaw_rate_sp = 0.0
        if self.cfg.attitude_controller == "predictive":
            self._record_xi(self.t_s, quat_to_euler_zyx(att.q_enu_flu))

    def _position_params(self) -> Px4PositionParams:
        p = self.params
        key = (
            p["MPC_THR_HOVER"],
            p["MPC_THR_MIN"],
            p["MPC_THR_MAX"],
            p["MPC_TILTMAX_AIR"],
            p["MPC_XY_VEL_MAX"],
            p["MPC_Z_VEL_MAX_UP"],
            p["MPC_Z_VEL_MAX_DN"],
        )
        if getattr(self, "_pp_key", None) != key:
            self._pp_key = key
            self._pp = Px4PositionParams(
                thr_hover=key[0],
                thr_min=key[1],
                thr_max=key[2],
                tilt_max_rad=deg_to_rad(key[3]),
                xy_vel_max_m_s=key[4],
                z_vel_max_up_m_s=key[5],
                z_vel_max_dn_m_s=key[6],
            )
        return self._pp

    def _inner_step(self, left: int = 1) -> int:
        """One inner step, or with the fused step up to `left` of them (until the next outer
        step or delayed setpoint); returns how many it took."""
        dt = self.dt_s
        m = self.model
        if self.t_s + 1e-12 >= self._outer_due:
            # supervisor (failsafes, land detector) and position loop at outer_hz
            self._outer_due = self.t_s + self._outer_period - 1e-12
            self._supervise()
            if self.armed:
                self._outer_step(self._outer_period)
        pending = self._sp_pending
        if (
            pending
            and self.armed
            and self.mode == OFFBOARD
            and pending[0].t_s + self.cfg.setpoint_delay_s <= self.t_s + 1e-9
        ):
            # a delayed setpoint falls due between outer steps: the inner loop takes it now (PX4's
            # attitude controller reads the latest setpoint at every gyro sample)
            self._apply_offboard()
        if (
            self._fusable
            and self.external_force_enu_n is None
            and (self._rates_sp is not None or self.attitude_controller != "predictive" or not self.armed)
        ):
            hook = self.after_inner_step
            if not self._rigid:
                self._actuated_step(dt)
            elif hook is None or self.after_inner_steps is not None:
                n = self._quiet_steps(left) if left > 1 else 1
                self._fused_steps(dt, n)
                return n
            else:  # one step a call: a hook watches every step
                self._fused_steps(dt, 1)
            if hook is not None:
                hook(self)
            return 1
        s = self.state
        w = s.omega_flu_rad_s
        self.omega_meas = om = self.gyro.measure(w[0], w[1], w[2], dt)
        fc = self.cfg.faults
        if fc is not None:
            b = fc.gyro_bias(self.t_s)
            if b is not None:
                self.omega_meas = om = (om[0] + b[0], om[1] + b[1], om[2] + b[2])
        lim, sat = self._lim, self.saturation.counts
        if self._px4_loop is not None:
            f, tx, ty, tz = clamp_kernel(lim, sat, *self._rotor_step(s, om, dt))
        else:
            if not self.armed:
                f_cmd = 0.0
                tau = (0.0, 0.0, 0.0)
            else:
                f_cmd = self._thrust_sp * m.thrust_max_n
                tau = self._attitude_control(s, om, dt)
            self.torque_cmd = tau
            # the actuators saturate the command (whatever the inner law asked), then lag
            f_cmd, tx, ty, tz = clamp_kernel(lim, sat, f_cmd, tau[0], tau[1], tau[2])
            if m.motor_tau_s > 0.0:
                a = 1.0 - math.exp(-dt / m.motor_tau_s)
                self._f_act += (f_cmd - self._f_act) * a
                ta = self._tau_act
                self._tau_act = (
                    ta[0] + (tx - ta[0]) * a,
                    ta[1] + (ty - ta[1]) * a,
                    ta[2] + (tz - ta[2]) * a,
                )
                f = self._f_act
                tx, ty, tz = self._tau_act
            else:
                f = f_cmd
        io = self._io
        io[IO_THRUST], io[IO_TORQUE], io[IO_TORQUE + 1], io[IO_TORQUE + 2] = f, tx, ty, tz
        # SIH's angular damper and its drag on airspeed (the wind's velocity), always on (the
        # model's coefficients); a wind without drag pushes with its own force model
        kv, wind, v = self._kv, self.wind, s.v_enu_m_s
        air = wind.velocity_enu_m_s(dt) if kv > 0.0 and wind is not None else _NO_RATES
        tx, ty, tz, fx, fy, fz = body_loads_kernel(
            tx, ty, tz, w[0], w[1], w[2], self._kw, v[0], v[1], v[2], air[0], air[1], air[2], kv
        )
        if kv <= 0.0 and wind is not None:
            fx, fy, fz = wind.force_enu_n(v, dt)
        if self.cfg.disturbances and self.armed:
            t = self.t_s
            f = f + thrust_disturbance_n(t)
            d = torque_disturbance_nm(t)
            tx, ty, tz = tx + d[0], ty + d[1], tz + d[2]
        xf = self.external_force_enu_n
        if xf is not None:  # a force the model does not explain (sitl.replay: the record's)
            fx, fy, fz = fx + xf[0], fy + xf[1], fz + xf[2]
        if fc is not None:
            f = f * fc.thrust_scale(self.t_s)
            g = fc.gust_force_enu_n(self.t_s)
            if g is not None:
                fx, fy, fz = fx + g[0], fy + g[1], fz + g[2]
        self.dyn.step(max(f, 0.0), tx, ty, tz, dt, fx, fy, fz)
        self._n_steps += 1
        self.t_s = self._n_steps * dt
        self.state = state = self.dyn.state()
        if self.estimator is not None:
            self.estimator.push(state)
        if self.after_inner_step is not None:
            self.after_inner_step(self)
        return 1

    def _actuated_step(self, dt: float) -> None:
        """`_inner_step` of the rotor model flown by PX4's inner loop with nothing else acting
        (no faults, wind, disturbances, external force) on a plant other than the rigid one:
        `rotor_actuate_kernel` (the same arithmetic in the same order as the general step),
        then the plant's step and the estimator's push."""
        loop = self._px4_loop
        assert loop is not None
        rc = self._rotor_coefficients(dt)
        gyro = self.gyro
        gk = gyro.next_rows(dt)
        s = self.state
        w, q, v = s.omega_flu_rad_s, s.q_enu_flu, s.v_enu_m_s
        d, r = self._att_sp, self._rates_sp
        use_rates = r is not None
        if r is None:
            r = _NO_RATES
        f, tx, ty, tz, fx, fy, fz = rotor_actuate_kernel(
            gyro.gs, gyro.nb, gk, loop.st, loop.c, rc, self._rotor_u, self._rotor_out, self._lim,
            self.saturation.counts, self._io, w[0], w[1], w[2], q[0], q[1], q[2], q[3], s.on_ground,
            v[0], v[1], v[2], d[0], d[1], d[2], d[3], use_rates, r[0], r[1], r[2], self._yaw_rate_sp,
            self._thrust_sp, self.armed, self._kw, self._kv,
        )  # fmt: skip
        self.dyn.step(f, tx, ty, tz, dt, fx, fy, fz)
        self._n_steps += 1
        self.t_s = self._n_steps * dt
        self.state = state = self.dyn.state()
        if self.estimator is not None:
            self.estimator.push(state)

    def _quiet_steps(self, left: int) -> int:
        """How many of the next `left` inner steps (this one and up to left - 1 more) run on
        this step's setpoint: until an outer step falls due or a delayed setpoint comes in (the
        tests `_inner_step` makes before each step, made ahead on the steps' own clock)."""
        dt, k0, outer_due = self.dt_s, self._n_steps, self._outer_due
        pending = self._sp_pending
        sp_due = math.inf
        if pending and self.armed and self.mode == OFFBOARD:
            sp_due = pending[0].t_s + self.cfg.setpoint_delay_s
        n = 1
        left = min(left, self._rec.shape[0])  # what a recorder's rows can hold
        while n < left:
            t = (k0 + n) * dt  # the sim time before step n, as `_inner_step` computes it
            if t + 1e-12 >= outer_due or sp_due <= t + 1e-9:
                break
            n += 1
        return n

    def _fused_steps(self, dt: float, n: int) -> None:
        """`n` inner steps of the rotor model flown by PX4's inner loop on the rigid plant with
        nothing else acting (no faults, wind, disturbances, external force) on one setpoint:
        one call of `rotor_rigid_steps_kernel`, the same arithmetic in the same order as `n`
        general steps; a recorder that takes several steps (`after_inner_steps`) gets their
        rows. The plant's state (`state`) is built when it is next read."""
        loop = self._px4_loop
        assert loop is not None
        rc = self._rotor_coefficients(dt)
        gyro = self.gyro
        gk = gyro.next_rows(dt, n)
        est = self.estimator
        if est is None:
            es, ec, en, ek = _NO_EKF
        else:
            es, ec, en, ek = est.kernel_memory(n)
        dyn = self.dyn
        assert isinstance(dyn, RigidBodyDynamics)  # `_rigid`
        d, r = self._att_sp, self._rates_sp
        use_rates = r is not None
        if r is None:
            r = _NO_RATES
        j = dyn.inertia_kg_m2
        hook = self.after_inner_steps
        rec = self._rec if hook is not None else _NO_REC
        ek, dyn.t_s = rotor_rigid_steps_kernel(
            n, gyro.gs, gyro.nb, gk, loop.st, loop.c, rc, self._rotor_u, self._rotor_out, self._lim,
            self.saturation.counts, self._io, dyn.x, es, ec, en, ek,
            d[0], d[1], d[2], d[3], use_rates, r[0], r[1], r[2], self._yaw_rate_sp, self._thrust_sp,
            self.armed, dt, dyn.t_s, dyn.mass_kg, j[0], j[1], j[2], self._kw, self._kv, self._n_steps, rec,
        )  # fmt: skip
        if est is not None:
            est.pushed(ek)
        self._n_steps += n
        self.t_s = self._n_steps * dt
        self.state = None
        if hook is not None:
            hook(self, rec[:n].tolist())

    def _rotor_coefficients(self, dt: float):
        """The rotor model's per-call numbers for `dt` (recomputed when the model or dt changes)."""
        m = self.model
        if m is not self._per_unit_model or dt != self._rotor_dt:  # the model is frozen: once per model
            self._per_unit_model, self._rotor_dt = m, dt
            self._rotor_c = rotor_coefficients(m, dt)
        return self._rotor_c

    def _rotor_step(self, s, om: Vec3, dt: float) -> tuple[float, float, float, float]:
        """Rotor model: PX4's inner loop (sitl.px4_sih, one compiled kernel per step) -> rotor
        commands -> SIH rotor lag -> (collective thrust N, FLU torque N m)."""
        loop = self._px4_loop
        assert loop is not None  # the rotor model's loop (sim_state builds it with the rotors)
        self._rotor_coefficients(dt)
        out = self._rotor_out
        if self.armed and self._rates_sp is None and self.attitude_controller == "predictive":
            loop.filter_gyro(om)  # the filters run on every sample, whichever law flies
            xi_d, xi_d_dot, xi_d_ddot = self._xi_reference()
            tau = attitude_step(s.euler_rad, om, xi_d, xi_d_dot, xi_d_ddot, self._att_params).torque_flu_nm
            rc = self._rotor_c
            rotor_output_kernel(
                loop.st, rc, self._rotor_u, self._thrust_sp,
                tau[0] / rc[R_PER], tau[1] / rc[R_PER + 1], tau[2] / rc[R_PER + 2], True, out,
            )  # fmt: skip
        else:
            q, d, r = s.q_enu_flu, self._att_sp, self._rates_sp
            use_rates = r is not None
            if r is None:
                r = _NO_RATES
            px4_inner_step_kernel(
                loop.st, loop.c, self._rotor_c, self._rotor_u, om[0], om[1], om[2],
                q[0], q[1], q[2], q[3], use_rates, r[0], r[1], r[2],
                d[0], d[1], d[2], d[3], self._yaw_rate_sp, self._thrust_sp, self.armed, s.on_ground, out,
            )  # fmt: skip
        return float(out[0]), float(out[1]), float(out[2]), float(out[3])

    def _attitude_control(self, s, om: Vec3, dt: float) -> Vec3:
        m = self.model
        if self._rates_sp is not None:
            rate_sp = self._rates_sp
        elif self.attitude_controller == "predictive":
            xi_d, xi_d_dot, xi_d_ddot = self._xi_reference()
            out = attitude_step(s.euler_rad, om, xi_d, xi_d_dot, xi_d_ddot, self._att_params)
            t = out.torque_flu_nm
            return (t[0], t[1], t[2])
        else:
            rate_sp = px4_attitude_rate_sp(s.q_enu_flu, self._att_sp, self._yaw_rate_sp, self.px4_att)
        tau, self._rate_state = px4_rate_control(
            om, rate_sp, m.inertia_kg_m2, m.torque_max_nm, self.px4_att, self._rate_state, dt
        )
        return tau


@warmer
def _warm_up_plant() -> None:
    """The plant's compiled steps with the argument types flight passes (`offboard.jit.warm_up`):
    PX4's inner loop on the rotor model, armed and not, on attitude and on rate setpoints, the
    rotor output of the predictive branch, and the rigid-body RK4."""
    loop = Px4RateLoop(Px4AttitudeParams(), Px4InnerParams(), 0.0025)
    rc = rotor_coefficients(VehicleModel(rotor_thrust_max_n=5.0), 0.0025)
    u = np.zeros(4)
    out = np.zeros(7)
    for armed in (False, True):
        for rates in (False, True):
            px4_inner_step_kernel(
                loop.st, loop.c, rc, u, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, rates, 0.0, 0.0, 0.0,
                1.0, 0.0, 0.0, 0.0, 0.0, 0.5, armed, False, out,
            )  # fmt: skip
    loop.filter_gyro((0.0, 0.0, 0.0))
    rotor_output_kernel(loop.st, rc, u, 0.5, 0.0, 0.0, 0.0, True, out)
    rk4_step((0.0,) * 12, 0.0025, 9.8, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, (0.025, 0.025, 0.03))
    # the rest of the inner step: the general path's pieces and the fused step (with and
    # without an EKF2), on the rigid plant
    lim, sat, io = np.ones(4), np.zeros(4), np.zeros(IO_N)
    clamp_kernel(lim, sat, 0.5, 0.0, 0.0, 0.0)
    body_loads_kernel(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.1)
    gyro = Gyro(GyroNoiseParams(), 0)
    dyn = RigidBodyDynamics(VehicleModel())
    dyn.step(0.0, 0.0, 0.0, 0.0, 0.0025)
    est = Ekf2Estimator(Ekf2Params(), 0.0025, 0)
    for (es, ec, en, ek), rec in ((_NO_EKF, _NO_REC), (est.kernel_memory(2), np.zeros((2, REC_N)))):
        gk = gyro.next_rows(0.0025, 2)  # before `gyro.nb` is read: it may draw a new block
        rotor_rigid_steps_kernel(
            2, gyro.gs, gyro.nb, gk, loop.st, loop.c, rc, u, out,
            lim, sat, io, dyn.x, es, ec, en, ek, 1.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.5,
            True, 0.0025, 0.0, 1.0, 0.025, 0.025, 0.03, 0.0, 0.0, 0, rec,
        )  # fmt: skip
    gyro.measure(0.0, 0.0, 0.0, 0.0025)
    gk = gyro.next_rows(0.0025)
    rotor_actuate_kernel(
        gyro.gs, gyro.nb, gk, loop.st, loop.c, rc, u, out, lim, sat, io, 0.0, 0.0, 0.0,
        1.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, False, 0.0, 0.0, 0.0, 0.0, 0.5,
        True, 0.0, 0.0,
    )  # fmt: skip
