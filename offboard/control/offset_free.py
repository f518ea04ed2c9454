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

import numpy as np

from offboard.control.lag_kernel import (
    IO_C,
    IO_D,
    IO_Q,
    IO_THRUST,
    IO_U,
    M_A,
    M_C,
    M_D,
    M_DT,
    M_HIST,
    M_HN,
    M_Q,
    M_U,
    M_VH,
    M_W,
    M_WGT,
    demand_kernel,
    new_io,
    new_memory,
    pred_weights_kernel,
    predict_kernel,
    remember_kernel,
    reset_memory,
    update_kernel,
)
from offboard.control.position import (
    PositionOutput,
    PositionParams,
    _compile_zones,
    _constrain,
    _general,
    _invalid_yaw,
    _row_labels,
    control_output,
)
from offboard.control.rows import (
    FAST,
    INVALID,
    ONE_ROW,
    R_CLEAR,
    R_IWORST,
    R_STATUS,
    R_SX,
    R_SY,
    R_SZ,
    R_T,
    R_THRUST_LIM,
    R_TILT_LIM,
    R_X0,
    R_X1,
    R_X2,
)
from offboard.control.traffic import (
    Y_T,
    PackedTraffic,
    TrafficParams,
    TrafficTrack,
    new_yield_state,
    repack,
    smooth_yield,
    traffic_config,
    traffic_rows_kernel,
)
from offboard.control.types import ControlOutput, Diagnostics, Reference, VehicleState, new_attitude_target
from offboard.frames import Vec3
from offboard.geometry import Zone

_ZERO = (0.0, 0.0, 0.0)
_new_tuple = tuple.__new__  # a NamedTuple without its __new__'s Python frame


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
        self._work = self._compiled.work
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
        self._packed = PackedTraffic(())
        self._tparams = TrafficParams()
        self._tcfg = self._traffic_config(self._tparams)
        self._yield_out = np.zeros(2)  # `traffic_rows_kernel`'s right-of-way offset
        self._hover = float(p.hover_thrust_norm)
        #: `update_kernel`'s results: the row results (read by `_general` as a Workspace.res),
        #: the attitude setpoint, u*, D, c_hat
        self._io = new_io()
        #: the estimates, the setpoint history and the step's intermediate values
        #: (`offboard.control.lag_kernel`): one float64 array the compiled steps work on
        self._m = new_memory(
            self._tau, self._delay, self._h, self._l1, self._l2, self._b1, self._b2,
            self._gamma, self._dmax, self._cmax, self._vbias_on, self._observe,
        )  # fmt: skip
        self.reset()

    def reset(self, on_ground: bool = False) -> None:
        """Forget the estimates and the setpoint history (a new flight). `on_ground`: the flight
        starts on the ground, so the observer holds until the vehicle has climbed 0.2 m above
        the first sample after this call (the ground's reaction is no disturbance to learn)."""
        reset_memory(self._m, self.params.drag_per_s, bool(on_ground))
        self._ys = new_yield_state()

    def set_zones(self, zones: Iterable[Zone]) -> None:
        """Replace the no-fly zones (their row constants and labels) in flight; the observer's
        estimates and the setpoint history are kept (unlike `reset`)."""
        self.zones = tuple(zones)
        self._compiled = _compile_zones(self.zones, self.params)
        self._work = self._compiled.work
        self._labels = _row_labels(self._compiled, self.params)

    def set_traffic(self, tracks: Iterable[TrafficTrack], params: TrafficParams) -> None:
        """The other aircraft for the next steps (`offboard.control.traffic`): each step predicts
        them to its constraint instant (t + delay_s) and gives each nearby one a row; () clears."""
        self._traffic = tuple(tracks)
        self._packed = repack(self._packed, self._traffic)
        if params is not self._tparams:
            self._tcfg = self._traffic_config(params)
        self._tparams = params

    def _traffic_config(self, tp: TrafficParams) -> np.ndarray:
        p = self.params
        return traffic_config(tp, p.barrier_omega_rad_s, p._barrier_brake, p.barrier_omega_max_rad_s)

    @property
    def observer(self) -> ObserverState:
        m = self._m.tolist()
        return ObserverState(
            (m[M_D], m[M_D + 1], m[M_D + 2]),
            m[M_C],
            (m[M_VH], m[M_VH + 1], m[M_VH + 2]),
            (m[M_A], m[M_A + 1], m[M_A + 2]),
        )

    @property
    def drag_estimate_per_s(self) -> float:
        """c_hat, the drag estimate (1/s)."""
        return float(self._m[M_C])

    @property
    def _hist(self) -> list[tuple[float, float, float, float]]:
        """The setpoint history: hist[0] is the one in force at t - delay, the rest are pending."""
        m = self._m
        n = int(m[M_HN])
        flat = m[M_HIST : M_HIST + 4 * n].tolist()
        return [(flat[4 * k], flat[4 * k + 1], flat[4 * k + 2], flat[4 * k + 3]) for k in range(n)]

    def _pred_weights(
        self, hist: list[tuple[float, float, float, float]], t_eff: float, t: float
    ) -> list[tuple[float, float, float]]:
        """The prediction's weights (`lag_kernel.pred_weights_kernel`) for the history `hist`,
        computed afresh with this law's lag (for tests and analysis: the step's own weights are
        cached in its memory)."""
        m = new_memory(self._tau, self._delay, self._h, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, False, False)
        reset_memory(m, 0.0, False)
        for k, row in enumerate(hist):
            m[M_HIST + 4 * k : M_HIST + 4 * k + 4] = row
        m[M_HN] = float(len(hist))
        nb = pred_weights_kernel(m, t_eff, t)
        w = m[M_WGT : M_WGT + 3 * nb].tolist()
        return [(w[3 * k], w[3 * k + 1], w[3 * k + 2]) for k in range(nb)]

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
        """The step on finite scalars: the observer, the lag filter, the setpoint history and
        the dead-time prediction, then the demand, compiled (`offboard.control.lag_kernel`);
        other aircraft and the right-of-way rule in between, then the exact projection."""
        m = self._m
        f = float  # the compiled step's argument types, whatever numbers the records carry
        ys = self._ys
        work = self._work
        predict_kernel(
            m, f(t), f(px), f(py), f(pz), f(vx), f(vy), f(vz), f(pd[0]), f(pd[1]), f(pd[2]),
            f(vd[0]), f(vd[1]), f(vd[2]), f(ad[0]), f(ad[1]), f(ad[2]),
        )  # fmt: skip
        # ---- 3. the law at the predicted state (other aircraft at the same instant; the
        # right-of-way rule moves the reference aside)
        n_rows = 0
        shifted = False
        if self._traffic or ys[Y_T] == ys[Y_T]:  # traffic now, or an offset that may still decay
            tp = self._tparams
            yx = yy = 0.0
            if self._traffic:
                pk = self._packed
                n_rows = traffic_rows_kernel(
                    pk.tracks, pk.n, self._tcfg, f(t + self._delay), m, M_Q, pk.pred, pk.keep,
                    work.room(work.n_zones + pk.n), work.n_zones, self._yield_out,
                )  # fmt: skip
                if n_rows:
                    yx, yy = self._yield_out.tolist()
            shifted = smooth_yield(ys, t, yx, yy, tp.yield_smooth_s, tp.yield_max_m)
            if not shifted and not self._traffic:
                ys[Y_T] = math.nan  # at rest and nothing around: skip the smoother until traffic returns
        demand_kernel(m, ys, shifted)
        qx, qy, qz, wx, wy, wz = m[M_Q : M_W + 3].tolist()
        ux, uy, uz, Dx, Dy, Dz = m[M_U : M_DT + 3].tolist()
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
            self._packed.kept_labels(n_rows) if n_rows else (),
            n_rows,
        )
        # ---- 4. remember what was sent (its effect is predicted from now on)
        u = out[0]
        remember_kernel(m, t, u[0], u[1], u[2], out[7] or out[8])  # thrust_limited, tilt_limited
        return out, (Dx, Dy, Dz)

    def _finish(self, r: list[float], t: float, yaw: float) -> tuple[PositionOutput, Vec3]:
        """`update_kernel`'s step when no shortcut settled it (results `r`): the general
        projection, the setpoint and `remember_kernel` (GENERAL), or the hover command for a
        non-finite input (INVALID: the memory untouched)."""
        if r[R_STATUS] == INVALID:
            return _invalid_yaw(yaw, self.params), _ZERO
        work = self._work
        out = _general(
            self.params, work, self._labels, self._io, (r[IO_U], r[IO_U + 1], r[IO_U + 2]), yaw,
            work.n_zones, r[R_THRUST_LIM] != 0.0, r[R_TILT_LIM] != 0.0, r[R_CLEAR],
        )  # fmt: skip
        u = out[0]
        remember_kernel(self._m, t, u[0], u[1], u[2], out[7] or out[8])  # thrust_limited, tilt_limited
        return out, (r[IO_D], r[IO_D + 1], r[IO_D + 2])

    def answer(self, out: PositionOutput, dist: Vec3) -> ControlOutput:
        """A step's result (`step`) as a controller's answer: `position.control_output` with
        this law's disturbance D and drag estimate c_hat."""
        return control_output(out, dist, float(self._m[M_C]))

    def control(self, state: VehicleState, ref: Reference) -> ControlOutput:
        """`answer(*step(state, ref))`, the daemon's call, with its usual step (no traffic, no
        right-of-way offset: `update_kernel`) answered without the intermediate PositionOutput:
        the same ControlOutput, field for field (tests/control/test_offset_free_answer.py). Never raises
        for bad input (the hover command, valid=False)."""
        ys = self._ys
        work = self._work
        if self._traffic or ys[Y_T] == ys[Y_T] or work.one_step:
            return self.answer(*self.step(state, ref))
        try:
            f = float
            px, py, pz = state.p_enu_m
            vx, vy, vz = state.v_enu_m_s
            pdx, pdy, pdz = ref.p_enu_m
            vdx, vdy, vdz = ref.v_enu_m_s
            adx, ady, adz = ref.a_enu_m_s2
            t = f(state.t_s)
            yaw = f(ref.yaw_enu_rad)
            io = self._io
            update_kernel(
                self._m, work.ws, work.rows, io, ys, t, f(px), f(py), f(pz), f(vx), f(vy), f(vz),
                f(pdx), f(pdy), f(pdz), f(vdx), f(vdy), f(vdz), f(adx), f(ady), f(adz), yaw,
                self._hover,
            )  # fmt: skip
            r = io.tolist()
            status = r[R_STATUS]
            if status == FAST:
                x = (r[R_SX], r[R_SY], r[R_SZ])
                labels: tuple[str, ...] = ()
                mults: tuple[float, ...] = ()
            elif status == ONE_ROW:  # the most violated row alone is the KKT point
                x = (r[R_X0], r[R_X1], r[R_X2])
                labels = (self._labels[int(r[R_IWORST])],)
                mults = (r[R_T],)
            else:
                return self.answer(*self._finish(r, t, yaw))
        except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
            return self.answer(_invalid_yaw(getattr(ref, "yaw_enu_rad", 0.0), self.params), _ZERO)
        q = IO_Q
        diag = _new_tuple(
            Diagnostics,
            (
                labels, mults, r[R_THRUST_LIM] != 0.0, r[R_TILT_LIM] != 0.0, False, False, 0.0,
                r[R_CLEAR], (r[IO_U], r[IO_U + 1], r[IO_U + 2]), True,
                (r[IO_D], r[IO_D + 1], r[IO_D + 2]), r[IO_C],
            ),
        )  # fmt: skip
        target = new_attitude_target((r[q], r[q + 1], r[q + 2], r[q + 3]), r[IO_THRUST])
        return _new_tuple(ControlOutput, (target, x, diag))
