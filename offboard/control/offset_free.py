"""The offset-free, lag-aware predictive position law: the paper's law when the inner loop is an
autopilot (docs/DESIGN.md sec. 3b; README "Control core").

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
from collections.abc import Iterable
from operator import sub

from offboard.control.position import (
    PositionOutput,
    PositionParams,
    _compile_zones,
    _constrain,
    _invalid_yaw,
    _row_labels,
)
from offboard.control.traffic import TrafficParams, TrafficRow, TrafficTrack, predict_rows, yield_offset
from offboard.control.types import Reference, VehicleState
from offboard.frames import Vec3
from offboard.geometry import Zone

#: a gap in the samples longer than this restarts the observer's velocity estimate (s)
_GAP_S = 0.25
#: bound on the differenced reference jerk (m/s^3): a reference switch is not a jerk
_JERK_MAX = 50.0
#: the vehicle counts as resting on the ground below the reset altitude + this (m)
_GROUND_BAND_M = 0.2
_ZERO = (0.0, 0.0, 0.0)
#: bound on the velocity-consistency filter's bias estimate (m/s)
_VB_MAX = 2.0


def _free(p: float, v: float, a: float, span: float, tau: float) -> tuple[float, float, float]:
    """(position, velocity, acceleration) weights after `span` s of free response (no input)
    of the lag a' = -a / tau from (p, v, a): v' = a, p' = v."""
    if span <= 0.0:
        return (p, v, a)
    if tau > 0.0:
        f = math.exp(-span / tau)
        i1 = tau * (1.0 - f)
        return (p + v * span + a * tau * (span - i1), v + a * i1, a * f)
    return (p + v * span, v, 0.0)


class ObserverState:
    """The observer's estimates (read-only views for logs and tests)."""

    __slots__ = ("a_hat", "d_hat", "drag", "v_hat")

    def __init__(
        self,
        d_hat: tuple[float, float, float],
        drag: float,
        v_hat: tuple[float, float, float],
        a_hat: tuple[float, float, float],
    ) -> None:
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
        self._dmax = p.disturbance_max_m_s2
        self._cmax = p.drag_max_per_s
        wb = p.velocity_bias_rad_s
        self._b1, self._b2 = 2.0 * wb, wb * wb
        self._vbias_on = wb > 0.0
        self._traffic: tuple[TrafficTrack, ...] = ()
        self._tparams = TrafficParams()
        self.reset()

    def reset(self, on_ground: bool = False) -> None:
        """Forget the estimates and the setpoint history (a new flight). `on_ground`: the flight
        starts on the ground, so the observer holds until the vehicle has climbed 0.2 m above
        the first sample after this call (the ground's reaction is no disturbance to learn)."""
        self._hold_ground = bool(on_ground)
        self._t: float | None = None
        self._vh = (0.0, 0.0, 0.0)
        self._d = (0.0, 0.0, 0.0)
        self._c = self.params.drag_per_s
        self._a = (0.0, 0.0, 0.0)  # achieved acceleration (delayed, lag-filtered command)
        self._ad_prev: tuple[float, float, float] | None = None
        self._jerk = (0.0, 0.0, 0.0)
        # setpoints sent: hist[0] is the one in force at t - delay, the rest are pending
        self._hist: list[tuple[float, float, float, float]] = [(-math.inf, 0.0, 0.0, 0.0)]
        self._ground_z = -math.inf
        self._airborne = False
        self._limited = False
        self._span = -1.0
        self._span_k = (0.0, 0.0, 0.0)
        self._w_key: list[float] = []
        self._w: list[tuple[float, float, float]] = []
        self._ph = (0.0, 0.0, 0.0)  # velocity-consistency filter: position estimate
        self._vb = (0.0, 0.0, 0.0)  # ... and the velocity bias it estimates (m/s)
        self._vraw = (0.0, 0.0, 0.0)

    def set_zones(self, zones: Iterable[Zone]) -> None:
        """Replace the no-fly zones (their row constants and labels) in flight; the observer's
        estimates and the setpoint history are kept (unlike `reset`)."""
        self.zones = tuple(zones)
        self._compiled = _compile_zones(self.zones, self.params)
        self._labels = _row_labels(self._compiled, self.params)

    def set_traffic(self, tracks: Iterable[TrafficTrack], params: TrafficParams) -> None:
        """The other aircraft for the next steps (`offboard.control.traffic`): each step predicts
        them to its constraint instant (t + delay_s) and gives each nearby one a row; () clears."""
        self._traffic = tuple(tracks)
        self._tparams = params

    @property
    def observer(self) -> ObserverState:
        return ObserverState(self._d, self._c, self._vh, self._a)

    def _lag_terms(self, span: float) -> tuple[float, float, float]:
        """exp(-span/tau), int_0^span e^{-s/tau} ds, and its integral (cached for a repeated
        span: at a steady sample rate every pending segment has the same length)."""
        if abs(span - self._span) < 1e-7:
            return self._span_k
        tau = self._tau
        if tau > 0.0:
            f = math.exp(-span / tau)
            i1 = tau * (1.0 - f)
            k = (f, i1, tau * (span - i1))
        else:
            k = (0.0, 0.0, 0.0)
        self._span, self._span_k = span, k
        return k

    def _pred_weights(
        self, hist: list[tuple[float, float, float, float]], t_eff: float, t: float
    ) -> list[tuple[float, float, float]]:
        """Weights (position, velocity, acceleration) of the achieved acceleration a(t_eff)
        (entry 0) and of each setpoint in `hist` (entries 1..n; setpoint k acts from its send
        time, shifted by the delay, until the next one) in the state predicted from t_eff to t
        through the first-order lag. O(n): two exponentials per setpoint; cached on the whole
        send pattern (a cache keyed on the first and last spans alone, as before, returned the
        weights of another pattern whenever PX4's telemetry interval alternated between 8 and
        16 ms inside the dead time, which it does)."""
        n = len(hist)
        # one basis input at a time, exact: setpoint k is forced through its own segment from
        # rest, then its (position, velocity, acceleration) evolve freely to t; the free
        # response over a span composes, so it is one step however many segments follow
        # (O(n) instead of propagating every basis through every segment: the dead time holds
        # ~15 setpoints at PX4's 125 Hz telemetry)
        bounds = [t_eff] + [hist[k][0] for k in range(1, n)] + [t]
        # the weights depend only on the bounds relative to t: a steady rate repeats them
        rel = [t - b for b in bounds]
        old = self._w_key
        if len(old) == len(rel) and max(map(abs, map(sub, rel, old))) < 1e-7:
            return self._w
        tau = self._tau
        W: list[tuple[float, float, float]] = [_free(0.0, 0.0, 1.0, t - t_eff, tau)]
        for k in range(n):
            span = bounds[k + 1] - bounds[k]
            if span <= 0.0:
                W.append((0.0, 0.0, 0.0))
                continue
            f, i1, i2 = self._lag_terms(span)
            W.append(_free(0.5 * span * span - i2, span - i1, 1.0 - f, t - bounds[k + 1], tau))
        self._w_key, self._w = rel, W
        return W

    def step(self, state: VehicleState, ref: Reference) -> tuple[PositionOutput, tuple[float, float, float]]:
        """One step (never raises; non-finite input gives the hover command, valid=False, and
        leaves the estimates untouched)."""
        p = self.params
        try:
            t = state.t_s
            px, py, pz = state.p_enu_m
            vx, vy, vz = state.v_enu_m_s
            pd, vd, ad = ref.p_enu_m, ref.v_enu_m_s, ref.a_enu_m_s2
            yaw = ref.yaw_enu_rad
            # one finiteness test for all inputs: a NaN or inf anywhere makes the sum non-finite
            if not math.isfinite(
                t
                + px
                + py
                + pz
                + vx
                + vy
                + vz
                + yaw
                + pd[0]
                + pd[1]
                + pd[2]
                + vd[0]
                + vd[1]
                + vd[2]
                + ad[0]
                + ad[1]
                + ad[2]
            ):
                return _invalid_yaw(yaw, p), _ZERO
            return self._step(t, px, py, pz, vx, vy, vz, pd, vd, ad, yaw)
        except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
            return _invalid_yaw(getattr(ref, "yaw_enu_rad", 0.0), p), _ZERO

    def _step(
        self,
        t: float,
        px: float,
        py: float,
        pz: float,
        vx: float,
        vy: float,
        vz: float,
        pd: Vec3,
        vd: Vec3,
        ad: Vec3,
        yaw: float,
    ) -> tuple[PositionOutput, Vec3]:
        """The step on finite scalars. Written out per axis and with the state in locals: it runs
        in every control period of the daemon, and `offboard bench` (case `update`) holds the
        whole call to <= 25 us; loops over axes and small helper calls cost ~1 us each."""
        tau, delay, h = self._tau, self._delay, self._h
        ax_, ay_, az_ = self._a
        hist = self._hist
        # ---- 1. the setpoint in force at t - delay (hist[0]), the lag filter and the observer
        t_prev = self._t
        if t_prev is None or t - t_prev > _GAP_S or t < t_prev:
            if t_prev is None:
                self._ground_z = pz + _GROUND_BAND_M if self._hold_ground else -math.inf
            elif t < t_prev:
                # the clock went back (e.g. the autopilot rebooted): the setpoints of the old
                # clock would sit in the history "in the future" and block its pruning until the
                # clock caught up; keep only the latest one, in force from now on
                hist[:] = [(-math.inf, *hist[-1][1:])]
            self._vh = (vx, vy, vz)
            self._ad_prev = None
            self._ph = (px, py, pz)
            self._vraw = (vx, vy, vz)
            dt = 0.0
        else:
            dt = t - t_prev
        self._t = t
        if self._vbias_on:
            bx, by, bz = self._vb
            if dt > 0.0:
                # p_hat' = v + b + l1 (p - p_hat), b' = l2 (p - p_hat): b is the low-passed
                # disagreement between the position's derivative and the velocity
                ox, oy, oz = self._vraw
                phx, phy, phz = self._ph
                phx += (0.5 * (ox + vx) + bx) * dt
                phy += (0.5 * (oy + vy) + by) * dt
                phz += (0.5 * (oz + vz) + bz) * dt
                rx, ry, rz = px - phx, py - phy, pz - phz
                k1, k2 = self._b1 * dt, self._b2 * dt
                bx += k2 * rx
                by += k2 * ry
                bz += k2 * rz
                bx = _VB_MAX if bx > _VB_MAX else (-_VB_MAX if bx < -_VB_MAX else bx)
                by = _VB_MAX if by > _VB_MAX else (-_VB_MAX if by < -_VB_MAX else by)
                bz = _VB_MAX if bz > _VB_MAX else (-_VB_MAX if bz < -_VB_MAX else bz)
                self._ph = (phx + k1 * rx, phy + k1 * ry, phz + k1 * rz)
                self._vb = (bx, by, bz)
            self._vraw = (vx, vy, vz)
            vx, vy, vz = vx + bx, vy + by, vz + bz
        t_eff = t - delay
        while len(hist) > 1 and hist[1][0] <= t_eff + 1e-9:
            del hist[0]
        c = self._c
        dx_, dy_, dz_ = self._d
        if dt > 0.0:
            _, ux0, uy0, uz0 = hist[0]
            if tau > 0.0:
                f = math.exp(-dt / tau) if abs(dt - self._span) > 1e-7 else self._span_k[0]
                nax = ux0 + (ax_ - ux0) * f
                nay = uy0 + (ay_ - uy0) * f
                naz = uz0 + (az_ - uz0) * f
            else:
                nax, nay, naz = ux0, uy0, uz0
            if self._observe:
                vhx, vhy, vhz = self._vh
                # predict v_hat over the interval (mean achieved acceleration, drag at v_hat)
                vhx += (0.5 * (ax_ + nax) + dx_ - c * vhx) * dt
                vhy += (0.5 * (ay_ + nay) + dy_ - c * vhy) * dt
                vhz += (0.5 * (az_ + naz) + dz_ - c * vhz) * dt
                ex, ey, ez = vx - vhx, vy - vhy, vz - vhz
                if not self._airborne and pz > self._ground_z:
                    self._airborne = True
                if self._airborne and not self._limited:
                    l2dt = self._l2 * dt
                    dm = self._dmax
                    dx_ += l2dt * ex
                    dy_ += l2dt * ey
                    dz_ += l2dt * ez
                    dx_ = dm if dx_ > dm else (-dm if dx_ < -dm else dx_)
                    dy_ = dm if dy_ > dm else (-dm if dy_ < -dm else dy_)
                    dz_ = dm if dz_ > dm else (-dm if dz_ < -dm else dz_)
                    self._d = (dx_, dy_, dz_)
                    if self._gamma > 0.0:
                        c -= (
                            self._gamma
                            * (vx * ex + vy * ey + vz * ez)
                            * dt
                            / (1.0 + vx * vx + vy * vy + vz * vz)
                        )
                        cm = self._cmax
                        c = 0.0 if c < 0.0 else (cm if c > cm else c)
                        self._c = c
                l1dt = self._l1 * dt
                self._vh = (vhx + l1dt * ex, vhy + l1dt * ey, vhz + l1dt * ez)
            ax_, ay_, az_ = nax, nay, naz
            self._a = (nax, nay, naz)
        if not self._observe:
            dx_ = dy_ = dz_ = 0.0
        # reference jerk by differencing the reference acceleration
        adp = self._ad_prev
        if adp is not None and dt > 0.0:
            jx, jy, jz = (ad[0] - adp[0]) / dt, (ad[1] - adp[1]) / dt, (ad[2] - adp[2]) / dt
            jn2 = jx * jx + jy * jy + jz * jz
            if jn2 > _JERK_MAX * _JERK_MAX:
                k = _JERK_MAX / math.sqrt(jn2)
                jx, jy, jz = jx * k, jy * k, jz * k
            self._jerk = (jx, jy, jz)
        else:
            jx, jy, jz = self._jerk
        self._ad_prev = ad
        # ---- 2. predict the state across the dead time with the setpoints already sent: the
        # prediction is linear in the achieved acceleration and the pending setpoints, with
        # weights that depend only on when the setpoints were sent (cached while the rate is
        # steady); the modelled disturbance D is held over the dead time
        if delay > 0.0:
            n = len(hist)
            W = self._pred_weights(hist, t_eff, t)
            Dx0, Dy0, Dz0 = dx_ - c * vx, dy_ - c * vy, dz_ - c * vz
            hd = 0.5 * delay * delay
            wp, wv, wa = W[0]
            qx = px + vx * delay + Dx0 * hd + wp * ax_
            qy = py + vy * delay + Dy0 * hd + wp * ay_
            qz = pz + vz * delay + Dz0 * hd + wp * az_
            wx, wy, wz = vx + Dx0 * delay + wv * ax_, vy + Dy0 * delay + wv * ay_, vz + Dz0 * delay + wv * az_
            bx, by, bz = wa * ax_, wa * ay_, wa * az_
            for k in range(n):
                wp, wv, wa = W[k + 1]
                _, cx, cy, cz = hist[k]
                qx += wp * cx
                qy += wp * cy
                qz += wp * cz
                wx += wv * cx
                wy += wv * cy
                wz += wv * cz
                bx += wa * cx
                by += wa * cy
                bz += wa * cz
            ax_, ay_, az_ = bx, by, bz
            # the reference at the same instant
            s1, s2, s3 = delay, hd, delay * hd / 3.0
            rpx = pd[0] + vd[0] * s1 + ad[0] * s2 + jx * s3
            rpy = pd[1] + vd[1] * s1 + ad[1] * s2 + jy * s3
            rpz = pd[2] + vd[2] * s1 + ad[2] * s2 + jz * s3
            rvx, rvy, rvz = (
                vd[0] + ad[0] * s1 + jx * s2,
                vd[1] + ad[1] * s1 + jy * s2,
                vd[2] + ad[2] * s1 + jz * s2,
            )
            rax, ray, raz = ad[0] + jx * s1, ad[1] + jy * s1, ad[2] + jz * s1
        else:
            qx, qy, qz = px, py, pz
            wx, wy, wz = vx, vy, vz
            rpx, rpy, rpz = pd
            rvx, rvy, rvz = vd
            rax, ray, raz = ad
        # ---- 3. the law at the predicted state (other aircraft at the same instant; the
        # right-of-way rule moves the reference aside)
        rows: tuple[TrafficRow, ...] = ()
        if self._traffic:
            tp = self._tparams
            rows = predict_rows(self._traffic, t + delay, (qx, qy, qz), (wx, wy, wz), tp.horizon_s)
            if rows and tp.right_of_way:
                yx, yy = yield_offset(
                    rows, (rpx, rpy, rpz), (rvx, rvy, rvz), tp.yield_buffer_m, tp.yield_lead_s
                )
                rpx += yx
                rpy += yy
        Dx, Dy, Dz = dx_ - c * wx, dy_ - c * wy, dz_ - c * wz
        ex, ey, ez = qx - rpx, qy - rpy, qz - rpz
        evx, evy, evz = wx - rvx, wy - rvy, wz - rvz
        if tau > 0.0:
            hh = 0.5 * h * h
            k3 = 6.0 / (h * h * h)
            ux = ax_ + tau * (jx + c * (ax_ + Dx) - k3 * (ex + h * evx + hh * (ax_ + Dx - rax)))
            uy = ay_ + tau * (jy + c * (ay_ + Dy) - k3 * (ey + h * evy + hh * (ay_ + Dy - ray)))
            uz = az_ + tau * (jz + c * (az_ + Dz) - k3 * (ez + h * evz + hh * (az_ + Dz - raz)))
        else:
            k0, k1 = 2.0 / (h * h), 2.0 / h
            ux = rax - Dx - k0 * ex - k1 * evx
            uy = ray - Dy - k0 * ey - k1 * evy
            uz = raz - Dz - k0 * ez - k1 * evz
        out = _constrain(
            self.params,
            self._compiled,
            self._labels,
            qx,
            qy,
            qz,
            wx,
            wy,
            wz,
            ux,
            uy,
            uz,
            yaw,
            Dx,
            Dy,
            Dz,
            rows,
        )
        # ---- 4. remember what was sent (its effect is predicted from now on)
        self._limited = out[7] or out[8]  # thrust_limited, tilt_limited
        u = out[0]
        if hist[-1][0] >= t:
            hist[-1] = (t, u[0], u[1], u[2])
        else:
            hist.append((t, u[0], u[1], u[2]))
        return out, (Dx, Dy, Dz)
