"""The offset-free, lag-aware predictive position law: the paper's law when the inner loop is an
autopilot (DESIGN.md sec. 3b; README "Control core").

On a real PX4 the attitude loop is PX4's, not the paper's, and the vehicle has drag: the
acceleration the vehicle achieves lags the command, and part of it is not commanded at all. Two
additions keep the paper's predictive form and remove both causes of error.

Model (ENU, per axis, m/s^2)::

    v' = a + d_hat - c_hat v          (achieved acceleration a, constant disturbance d_hat,
                                       linear drag c_hat = k/m, 1/s)
    a' = (u - a) / tau                (first-order response of attitude + thrust, tau = lag_tau_s)

and a dead time `delay_s` between a telemetry sample and the moment a setpoint computed from it
starts acting (transport, the autopilot's setpoint handling, the estimator).

Law. With e = p - p_d, the third-order prediction e(t+h) = e + h e' + (h^2/2) e'' + (h^3/6) e'''
(e'' = a + D - a_d, e''' = (u - a)/tau - c_hat (a + D) - j_d, D = d_hat - c_hat v) minimised in
1/2 |e(t+h)|^2 gives

    u* = a + tau [ j_d + c_hat (a + D) - (6/h^3) (e + h e' + (h^2/2)(a + D - a_d)) ]

whose unconstrained closed loop on the model is s^3 + (3/h) s^2 + (6/h^2) s + 6/h^3 = 0 (Routh:
stable for every h > 0). With tau = 0 it falls back to the paper's eq. 20 with the disturbance
added: u* = a_d - D - (2/h^2)(e + h e'). The cost's Hessian in u is isotropic, so the constrained
optimum is still the Euclidean projection of u* (`position._constrain`): the tilt cone and the
thrust range bound u (the thrust vector is u + g e3), and every no-fly-zone row bounds the
vehicle's acceleration u + D (D is a known acceleration on its right-hand side), so the zones stay
exact with the compensation in place.

Dead time. The state used is the measured one predicted `delay_s` ahead with the model and the
setpoints already sent (they act during that time), and the reference is taken at the same
instant (Taylor shift with the reference's velocity, acceleration and differenced jerk).

Observer (no velocity differentiation): v_hat' = a + D + l1 (v - v_hat), d_hat' = l2 (v - v_hat)
with both poles at `observer_bandwidth_rad_s` (l1 = 2 w, l2 = w^2); `a` is the acceleration the
vehicle is believed to achieve (the limited command, delayed by `delay_s` and lag-filtered), never
the raw demand, so d_hat does not absorb the lag or the limits. Drag: c_hat' = -gamma v^T (v -
v_hat) / (1 + |v|^2) (the Lyapunov adaptation law for the regressor -v; gamma = `drag_adapt`,
bounded to [0, drag_max_per_s]). d_hat is bounded to +-disturbance_max_m_s2 per axis. Both hold
(stop integrating) while the vehicle rests on the ground (after `reset(on_ground=True)`: until it
has climbed 0.2 m above the first sample) and while the command is thrust- or
tilt-limited (anti-windup). `reset()` (the daemon calls it when a flight starts) clears them.

Stateful by design (the observer, the lag filter and the setpoint history); time comes only from
the samples (`VehicleState.t_s`). No clocks, no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Iterable

from offboard.control.position import (
    PositionOutput, PositionParams, _compile_zones, _constrain, _invalid_yaw, _row_labels,
)
from offboard.control.types import Reference, VehicleState
from offboard.geometry import Zone

#: a gap in the samples longer than this restarts the observer's velocity estimate (s)
_GAP_S = 0.25
#: bound on the differenced reference jerk (m/s^3): a reference switch is not a jerk
_JERK_MAX = 50.0
#: the vehicle counts as resting on the ground below the reset altitude + this (m)
_GROUND_BAND_M = 0.2


class ObserverState:
    """The observer's estimates (read-only views for logs and tests)."""

    __slots__ = ("d_hat", "drag", "v_hat", "a_hat")

    def __init__(self, d_hat: tuple[float, float, float], drag: float,
                 v_hat: tuple[float, float, float], a_hat: tuple[float, float, float]) -> None:
        self.d_hat = d_hat
        self.drag = drag
        self.v_hat = v_hat
        self.a_hat = a_hat


class OffsetFreeLaw:
    """The offset-free, lag-aware outer law configured once (`params`, `zones`); `step(state,
    ref)` -> (PositionOutput, d_total_enu_m_s2). Stateful: see the module docstring."""

    def __init__(self, params: PositionParams, zones: Iterable[Zone] = ()) -> None:
        self.params = params
        self.zones = tuple(zones)
        self._compiled = _compile_zones(self.zones, params)
        self._labels = _row_labels(self._compiled, params)
        p = params
        w = p.observer_bandwidth_rad_s
        self._l1, self._l2 = 2.0 * w, w * w
        self._observe = w > 0.0
        self._gamma = p.drag_adapt
        self._tau = p.lag_tau_s
        self._delay = p.delay_s
        self._h = p.h_s
        self.reset()

    def reset(self, on_ground: bool = False) -> None:
        """Forget the estimates and the setpoint history (a new flight). `on_ground`: the flight
        starts on the ground, so the observer holds until the vehicle has climbed 0.2 m above
        the first sample after this call (the ground's reaction is no disturbance to learn)."""
        self._hold_ground = bool(on_ground)
        self._t: float | None = None
        self._vh = [0.0, 0.0, 0.0]
        self._d = [0.0, 0.0, 0.0]
        self._c = self.params.drag_per_s
        self._a = [0.0, 0.0, 0.0]        # achieved acceleration (delayed, lag-filtered command)
        self._ad_prev: tuple[float, float, float] | None = None
        self._jerk = (0.0, 0.0, 0.0)
        self._hist: deque[tuple[float, float, float, float]] = deque()  # (t_sent, u)
        self._ground_z = -math.inf
        self._airborne = False
        self._limited = False

    @property
    def observer(self) -> ObserverState:
        return ObserverState(tuple(self._d), self._c, tuple(self._vh), tuple(self._a))  # type: ignore[arg-type]

    # -- the command in force at a time, from the setpoint history -------------------------
    def _command_at(self, t: float) -> tuple[float, float, float]:
        """The last command sent at or before `t` (zero-order hold; hover before the first)."""
        u = (0.0, 0.0, 0.0)
        for ts, ux, uy, uz in self._hist:
            if ts <= t + 1e-9:
                u = (ux, uy, uz)
            else:
                break
        return u

    def step(self, state: VehicleState, ref: Reference) -> tuple[PositionOutput, tuple[float, float, float]]:
        p = self.params
        try:
            t = state.t_s
            px, py, pz = state.p_enu_m
            vx, vy, vz = state.v_enu_m_s
            pd, vd, ad = ref.p_enu_m, ref.v_enu_m_s, ref.a_enu_m_s2
            yaw = ref.yaw_enu_rad
            if not all(map(math.isfinite, (t, px, py, pz, vx, vy, vz, yaw, *pd, *vd, *ad))):
                return _invalid_yaw(yaw, p), (0.0, 0.0, 0.0)
        except (TypeError, ValueError, AttributeError):
            return _invalid_yaw(getattr(ref, "yaw_enu_rad", 0.0), p), (0.0, 0.0, 0.0)
        try:
            return self._step(t, px, py, pz, vx, vy, vz, pd, vd, ad, yaw)
        except (ArithmeticError, TypeError, ValueError, IndexError):
            return _invalid_yaw(yaw, p), (0.0, 0.0, 0.0)

    def _step(self, t, px, py, pz, vx, vy, vz, pd, vd, ad, yaw):
        p = self.params
        tau, delay, h = self._tau, self._delay, self._h
        a = self._a
        hist = self._hist
        # ---- 1. observer and lag filter up to this sample
        t_prev = self._t
        if t_prev is None or t - t_prev > _GAP_S or t < t_prev:
            if t_prev is None:
                self._ground_z = pz + _GROUND_BAND_M if self._hold_ground else -math.inf
            self._vh = [vx, vy, vz]
            self._ad_prev = None
            dt = 0.0
        else:
            dt = t - t_prev
        self._t = t
        if dt > 0.0:
            uin = self._command_at(t - delay)
            a0x, a0y, a0z = a
            if tau > 0.0:
                f = math.exp(-dt / tau)
                for i in range(3):
                    a[i] = uin[i] + (a[i] - uin[i]) * f
            else:
                a[0], a[1], a[2] = uin
            if self._observe:
                vh, d, c = self._vh, self._d, self._c
                # predict v_hat over the interval (mean achieved acceleration, drag at v_hat)
                vh[0] += (0.5 * (a0x + a[0]) + d[0] - c * vh[0]) * dt
                vh[1] += (0.5 * (a0y + a[1]) + d[1] - c * vh[1]) * dt
                vh[2] += (0.5 * (a0z + a[2]) + d[2] - c * vh[2]) * dt
                ex, ey, ez = vx - vh[0], vy - vh[1], vz - vh[2]
                if not self._airborne and pz > self._ground_z:
                    self._airborne = True
                hold = (not self._airborne) or self._limited
                if not hold:
                    l2dt = self._l2 * dt
                    dm = p.disturbance_max_m_s2
                    for i, e in enumerate((ex, ey, ez)):
                        di = d[i] + l2dt * e
                        d[i] = dm if di > dm else (-dm if di < -dm else di)
                    if self._gamma > 0.0:
                        vv = vx * vx + vy * vy + vz * vz
                        c -= self._gamma * (vx * ex + vy * ey + vz * ez) * dt / (1.0 + vv)
                        cm = p.drag_max_per_s
                        c = 0.0 if c < 0.0 else (cm if c > cm else c)
                        self._c = c
                # correct v_hat with the innovation
                l1dt = self._l1 * dt
                vh[0] += l1dt * ex
                vh[1] += l1dt * ey
                vh[2] += l1dt * ez
        d = self._d if self._observe else (0.0, 0.0, 0.0)
        c = self._c
        # reference jerk by differencing the reference acceleration
        adp = self._ad_prev
        if adp is not None and dt > 0.0:
            jx, jy, jz = (ad[0] - adp[0]) / dt, (ad[1] - adp[1]) / dt, (ad[2] - adp[2]) / dt
            jn = math.sqrt(jx * jx + jy * jy + jz * jz)
            if jn > _JERK_MAX:
                k = _JERK_MAX / jn
                jx, jy, jz = jx * k, jy * k, jz * k
            self._jerk = (jx, jy, jz)
        self._ad_prev = (ad[0], ad[1], ad[2])
        jx, jy, jz = self._jerk
        # ---- 2. predict the state across the dead time with the setpoints already sent
        qx, qy, qz = px, py, pz
        wx, wy, wz = vx, vy, vz
        bx, by, bz = a[0], a[1], a[2]
        if delay > 0.0:
            t_from = t - delay
            seg_t = t - delay
            u_cur = self._command_at(t_from)
            pending = [e for e in hist if e[0] > t_from + 1e-9]
            for k in range(len(pending) + 1):
                t_next = pending[k][0] if k < len(pending) else t
                span = t_next - seg_t
                if span > 0.0:
                    dx_, dy_, dz_ = d[0] - c * wx, d[1] - c * wy, d[2] - c * wz
                    if tau > 0.0:
                        f = math.exp(-span / tau)
                        i1 = tau * (1.0 - f)            # int_0^span e^{-s/tau} ds
                        i2 = tau * (span - i1)          # int_0^span int_0^s e^{-r/tau} dr ds
                    else:
                        f, i1, i2 = 0.0, 0.0, 0.0
                    half = 0.5 * span * span
                    qx += wx * span + (u_cur[0] + dx_) * half + (bx - u_cur[0]) * i2
                    qy += wy * span + (u_cur[1] + dy_) * half + (by - u_cur[1]) * i2
                    qz += wz * span + (u_cur[2] + dz_) * half + (bz - u_cur[2]) * i2
                    wx += (u_cur[0] + dx_) * span + (bx - u_cur[0]) * i1
                    wy += (u_cur[1] + dy_) * span + (by - u_cur[1]) * i1
                    wz += (u_cur[2] + dz_) * span + (bz - u_cur[2]) * i1
                    bx = u_cur[0] + (bx - u_cur[0]) * f
                    by = u_cur[1] + (by - u_cur[1]) * f
                    bz = u_cur[2] + (bz - u_cur[2]) * f
                    seg_t = t_next
                if k < len(pending):
                    e = pending[k]
                    u_cur = (e[1], e[2], e[3])
            # the reference at the same instant
            s_, s2, s3 = delay, 0.5 * delay * delay, delay * delay * delay / 6.0
            rpx = pd[0] + vd[0] * s_ + ad[0] * s2 + jx * s3
            rpy = pd[1] + vd[1] * s_ + ad[1] * s2 + jy * s3
            rpz = pd[2] + vd[2] * s_ + ad[2] * s2 + jz * s3
            rvx, rvy, rvz = vd[0] + ad[0] * s_ + jx * s2, vd[1] + ad[1] * s_ + jy * s2, vd[2] + ad[2] * s_ + jz * s2
            rax, ray, raz = ad[0] + jx * s_, ad[1] + jy * s_, ad[2] + jz * s_
        else:
            rpx, rpy, rpz = pd
            rvx, rvy, rvz = vd
            rax, ray, raz = ad
        # ---- 3. the law at the predicted state
        Dx, Dy, Dz = d[0] - c * wx, d[1] - c * wy, d[2] - c * wz
        ex, ey, ez = qx - rpx, qy - rpy, qz - rpz
        evx, evy, evz = wx - rvx, wy - rvy, wz - rvz
        if tau > 0.0:
            hh = 0.5 * h * h
            k3 = 6.0 / (h * h * h)
            ux = bx + tau * (jx + c * (bx + Dx) - k3 * (ex + h * evx + hh * (bx + Dx - rax)))
            uy = by + tau * (jy + c * (by + Dy) - k3 * (ey + h * evy + hh * (by + Dy - ray)))
            uz = bz + tau * (jz + c * (bz + Dz) - k3 * (ez + h * evz + hh * (bz + Dz - raz)))
        else:
            k0, k1 = 2.0 / (h * h), 2.0 / h
            ux = rax - Dx - k0 * ex - k1 * evx
            uy = ray - Dy - k0 * ey - k1 * evy
            uz = raz - Dz - k0 * ez - k1 * evz
        out = _constrain(p, self._compiled, self._labels, qx, qy, qz, wx, wy, wz, ux, uy, uz, yaw,
                         Dx, Dy, Dz)
        # ---- 4. remember what was sent (its effect is predicted from now on)
        self._limited = out.thrust_limited or out.tilt_limited
        u = out.accel_enu_m_s2
        if hist and hist[-1][0] >= t:
            hist.pop()
        hist.append((t, u[0], u[1], u[2]))
        keep_from = t - delay - 0.1
        while len(hist) > 2 and hist[1][0] <= keep_from:
            hist.popleft()
        return out, (Dx, Dy, Dz)
