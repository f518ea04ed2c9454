"""Outer predictive position law (paper eq. 20 with feed-forward) with exact constraint handling.

Law. With e = p - p_d, e' = v - v_d, the one-step prediction e(t+h) = e + h e' + (h^2/2)(u - a_d)
minimised in 1/2 |e(t+h)|^2 gives

    u* = a_d - (2/h^2) (e + h e')                                         (eq. 20, c = 0)

and the unconstrained closed loop e'' + (2/h) e' + (2/h^2) e = 0 (eq. 28: w_n = sqrt(2)/h,
zeta = 1/sqrt(2)). (The printed eq. 16 has h^2 Phi^T u where (h^2/2) Phi^T u belongs and omits a_d;
this is derived from the cost.) Because the cost's Hessian in u is (h^4/4) I, the constrained
optimum (eq. 17-20, the paper's c) is the Euclidean projection of u* onto the constraints.

Constraints on u (ENU, m/s^2), all in ONE projection (`offboard.control.qp.project`):
* no-fly zones (`offboard.control.zones`): one row per zone, `zone_mode` "barrier" (default,
  exponential CBF) or "one_step" (the paper's eq. 15);
* tilt cone as `tilt_facets` linear facets, minimum thrust as a row, maximum collective
  thrust as a ball (lazy tangent cuts) (`offboard.control.limits`).

Order and priority (documented behaviour, reported in the output):
1. u* is pre-saturated the way PX4's PositionControl does it (vertical first, then the
   horizontal part by the thrust left and the tilt limit): u_sat (`limits.presaturate`).
2. u = exact projection of u_sat onto {zones, tilt, thrust}. Usually feasible: done.
   The thrust ball is exact here (`qp.project`, multiplier search when the cuts have not
   converged). In the fallback stages below it is enforced by cuts, then, if still exceeded,
   by shortening the horizontal thrust (vertical priority; bounded time; degraded modes).
3. If infeasible, the tilt limit is softened (slack s_t >= 0 on all tilt facets, cost
   1/2|u - u_sat|^2 + 1/2 (100 s_t)^2): safety (zones) before the configured tilt limit.
4. If still infeasible, the zones are softened too (slack s_z, weight 1000): the thrust range is
   physics and is never violated; the zone violation is minimised. `infeasible=True`.
Nothing raises: a non-finite input gives a level hover command and `valid=False`.

Pure: no clocks, no I/O; time-independent (the reference carries the time).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from functools import partial
from typing import NamedTuple

import numpy as np

from offboard.control.position_params import PositionParams as PositionParams  # re-exported
from offboard.control.qp import project3_arrays, project_arrays
from offboard.control.rows import (
    FAST,
    INVALID,
    O_Q,
    O_THRUST,
    O_U,
    ONE_ROW,
    R_CLEAR,
    R_IWORST,
    R_LAZY_C,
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
    TILT_SLACK_W,
    ZONE_SLACK_W,
    Workspace,
    constrain_kernel,
    outer_step_kernel,
    slack_rows_kernel,
)
from offboard.control.setpoint import attitude_from_thrust
from offboard.control.traffic import (
    Y_AX,
    Y_OX,
    Y_VX,
    PackedTraffic,
    TrafficParams,
    TrafficTrack,
    smooth_yield,
    traffic_config,
    traffic_rows_kernel,
)
from offboard.control.types import ControlOutput, Diagnostics, Reference, VehicleState, new_attitude_target
from offboard.control.zones import zone_row
from offboard.frames import GRAVITY_M_S2, Quat, Vec3
from offboard.geometry import Zone

_BALL = (0.0, 0.0, GRAVITY_M_S2)  # thrust ball centre: |u + g e3| <= T_max


class PositionOutput(NamedTuple):
    """Result of one outer step (ENU). An immutable NamedTuple rather than a frozen dataclass:
    it is built once per control step and a 14-field frozen dataclass costs ~7x more to build.

    accel_enu_m_s2: the command u; accel_demand_enu_m_s2: u* of eq. 20 (before any limit);
    thrust_enu_m_s2: T = u + g e3; q_enu_flu, thrust_norm: the attitude setpoint;
    active: labels of the active constraints ("zone:<name or index>", "tilt", "thrust_min",
    "thrust_max"), multipliers: their KKT multipliers (m/s^2, rows of unit normal, summed per
    label); thrust_limited / tilt_limited: the demand was cut by a limit; tilt_relaxed: the tilt
    limit was softened for a zone; infeasible: the zones could not all be met within the thrust
    range (zone slack used); zone_slack_m_s2: that slack; clearance_m: smallest signed distance to
    a zone at p (no margin; inf without zones); valid: False for non-finite input."""

    accel_enu_m_s2: Vec3
    accel_demand_enu_m_s2: Vec3
    thrust_enu_m_s2: Vec3
    q_enu_flu: Quat
    thrust_norm: float
    active: tuple[str, ...] = ()
    multipliers: tuple[float, ...] = ()
    thrust_limited: bool = False
    tilt_limited: bool = False
    tilt_relaxed: bool = False
    infeasible: bool = False
    zone_slack_m_s2: float = 0.0
    clearance_m: float = math.inf
    valid: bool = True


_new_output = tuple.__new__  # PositionOutput without NamedTuple.__new__'s Python frame


class CompiledZones(NamedTuple):
    """The zones of a law prepared once per configuration: their row labels, the zones (for the
    one_step rows, computed here), and the compiled step's workspace (`offboard.control.rows`)."""

    labels: tuple[str, ...]
    zones: tuple[Zone, ...]
    work: Workspace


def _compile_zones(zones: Sequence[Zone], params: PositionParams) -> CompiledZones:
    """Per-zone constants of the rows, computed once per configuration (`rows.Workspace`)."""
    zs = tuple(zones)
    labels = tuple(f"zone:{z.name}" if z.name else f"zone:{i}" for i, z in enumerate(zs))
    return CompiledZones(labels, zs, Workspace(zs, params))


class PositionLaw:
    """The outer law configured once: `PositionLaw(params, zones).step(state, ref)` equals
    `position_step(state, ref, params, zones)`, with the per-zone constants and the constraint
    labels computed here instead of at every step (the daemon's and the simulations' path).
    Stateless between steps (no warm start): every step is a pure function of its input."""

    __slots__ = ("params", "step", "zones")

    def __init__(self, params: PositionParams, zones: Sequence[Zone] = ()) -> None:
        self.params = params
        self.zones = tuple(zones)
        compiled = _compile_zones(self.zones, params)
        #: step(state, ref) -> PositionOutput: one step of the outer law (see `position_step`),
        #: never raises; one Python frame a call: with barrier zones the one-call step, in the
        #: one_step mode a partial of `_position_step`
        labels = _row_labels(compiled, params)
        self.step: Callable[..., PositionOutput] = (
            partial(_position_step, params, compiled, labels)
            if compiled.work.one_step
            else _one_call_step(params, compiled, labels)
        )

    def __reduce__(self) -> tuple[type[PositionLaw], tuple[PositionParams, tuple[Zone, ...]]]:
        # pickled as what it is made of (stateless: the same law; the one-call step is a closure)
        return (PositionLaw, (self.params, self.zones))


_NO_OBSERVER = Diagnostics._field_defaults  # the observer's fields of a law without one (NaN)


def control_output(
    out: PositionOutput,
    disturbance_enu_m_s2: Vec3 = _NO_OBSERVER["disturbance_enu_m_s2"],
    drag_per_s: float = _NO_OBSERVER["drag_per_s"],
) -> ControlOutput:
    """A position law's output (`PositionOutput`) as a controller's answer (`ControlOutput`); the
    offset-free law adds its disturbance D and drag estimate c_hat."""
    diag = Diagnostics(
        out.active,
        out.multipliers,
        out.thrust_limited,
        out.tilt_limited,
        out.tilt_relaxed,
        out.infeasible,
        out.zone_slack_m_s2,
        out.clearance_m,
        out.accel_demand_enu_m_s2,
        out.valid,
        disturbance_enu_m_s2,
        drag_per_s,
    )
    return ControlOutput(new_attitude_target(out.q_enu_flu, out.thrust_norm), out.accel_enu_m_s2, diag)


def _row_labels(compiled: CompiledZones, params: PositionParams) -> tuple[str, ...]:
    """Label of every row of the stage-1 problem: zones, minimum thrust, tilt facets."""
    return compiled.labels + ("thrust_min",) + ("tilt",) * params.tilt_facets


def position_step(
    state: VehicleState, ref: Reference, params: PositionParams, zones: Sequence[Zone] = ()
) -> PositionOutput:
    """One step of the outer law: u* (eq. 20), limits and zones projected exactly, and the
    attitude/thrust setpoint. Never raises. (Loops that keep the same params and zones use
    `PositionLaw`, which prepares the zone constants once.)"""
    try:
        compiled = _compile_zones(zones, params)
        labels = _row_labels(compiled, params)
    except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
        return _invalid(ref, params)
    return _position_step(params, compiled, labels, state, ref)


def _invalid(ref: Reference, params: PositionParams) -> PositionOutput:
    return _invalid_yaw(getattr(ref, "yaw_enu_rad", 0.0), params)


def _invalid_yaw(yaw: object, params: PositionParams) -> PositionOutput:
    """Level hover at the hover thrust, heading `yaw` if usable: the answer to bad input."""
    yaw = yaw if isinstance(yaw, float) and math.isfinite(yaw) else 0.0
    g = GRAVITY_M_S2
    return PositionOutput(
        (0.0, 0.0, 0.0),
        (0.0, 0.0, 0.0),
        (0.0, 0.0, g),
        attitude_from_thrust(0.0, 0.0, g, yaw),
        params.hover_thrust_norm,
        valid=False,
    )


def _position_step(
    params: PositionParams,
    compiled: CompiledZones,
    row_labels: tuple[str, ...],
    state: VehicleState,
    ref: Reference,
    traffic: Sequence[TrafficTrack] | PackedTraffic = (),
    tparams: TrafficParams | None = None,
    ys: np.ndarray | None = None,
) -> PositionOutput:
    """The outer step on prepared zones (`PositionLaw.step` is this function with the first
    three arguments bound). Never raises: bad input gives `_invalid`'s hover command. Unrolled
    per axis, like `_constrain` (see there for the measured reason): the daemon's per-step path.
    `traffic`: other aircraft (`offboard.control.traffic`; records, or packed once for many steps
    as `PredictiveController` does), predicted to the sample's time.
    `ys`: the caller's right-of-way smoother (`traffic.new_yield_state`; the law itself keeps no
    state): the reference follows the offset through it, with its velocity and acceleration;
    None applies the offset as computed."""
    try:
        h = params.h_s
        px, py, pz = state.p_enu_m
        vx, vy, vz = state.v_enu_m_s
        pd, vd, ad = ref.p_enu_m, ref.v_enu_m_s, ref.a_enu_m_s2
        k0 = 2.0 / (h * h)
        k1 = 2.0 / h
        n_rows = 0
        labels: tuple[str, ...] = ()
        if traffic or ys is not None:
            tp = tparams if tparams is not None else TrafficParams()
            yx = yy = 0.0
            if traffic:
                pk = traffic if isinstance(traffic, PackedTraffic) else PackedTraffic(traffic)
                f = float  # the compiled kernel's argument types, whatever numbers the records carry
                x = np.array((px, py, pz, vx, vy, vz, 0.0, 0.0, 0.0, *pd, *vd), dtype=np.float64)
                out = np.zeros(2)
                work = compiled.work
                cfg = traffic_config(
                    tp, params.barrier_omega_rad_s, params._barrier_brake, params.barrier_omega_max_rad_s
                )
                n_rows = traffic_rows_kernel(
                    pk.tracks, pk.n, cfg, f(state.t_s), x, 0, pk.pred, pk.keep,
                    work.room(work.n_zones + pk.n), work.n_zones, out,
                )  # fmt: skip
                if n_rows:
                    yx, yy = out.tolist()
                    labels = pk.kept_labels(n_rows)
            if ys is None:
                pd = (pd[0] + yx, pd[1] + yy, pd[2])
            elif smooth_yield(ys, float(state.t_s), yx, yy, tp.yield_smooth_s, tp.yield_max_m):
                o = ys.tolist()
                pd = (pd[0] + o[Y_OX], pd[1] + o[Y_OX + 1], pd[2])
                vd = (vd[0] + o[Y_VX], vd[1] + o[Y_VX + 1], vd[2])
                ad = (ad[0] + o[Y_AX], ad[1] + o[Y_AX + 1], ad[2])
        ux = ad[0] - k0 * (px - pd[0]) - k1 * (vx - vd[0])
        uy = ad[1] - k0 * (py - pd[1]) - k1 * (vy - vd[1])
        uz = ad[2] - k0 * (pz - pd[2]) - k1 * (vz - vd[2])
        yaw = ref.yaw_enu_rad
        if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(uz) and math.isfinite(yaw)):
            return _invalid(ref, params)
        return _constrain(
            params,
            compiled,
            row_labels,
            px,
            py,
            pz,
            vx,
            vy,
            vz,
            ux,
            uy,
            uz,
            yaw,
            0.0,
            0.0,
            0.0,
            labels,
            n_rows,
        )
    except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
        return _invalid(ref, params)


def _one_call_step(
    params: PositionParams, compiled: CompiledZones, row_labels: tuple[str, ...]
) -> Callable[..., PositionOutput]:
    """`PositionLaw.step` with barrier zones: the usual step (no traffic, no right-of-way
    smoother) in one compiled call (`rows.outer_step_kernel`: u*, the presaturation, the rows,
    the shortcuts and the attitude setpoint), the general projection finished by `_general` when
    no shortcut settles it; with traffic or a smoother, `_position_step`. The same outputs as
    `position_step` (tests/control/test_position_one_call.py)."""
    work = compiled.work
    ws, io = work.ws, work.io
    h = params.h_s
    k0, k1 = 2.0 / (h * h), 2.0 / h
    hover = params.hover_thrust_norm
    general = partial(_position_step, params, compiled, row_labels)

    def step(
        state: VehicleState,
        ref: Reference,
        traffic: Sequence[TrafficTrack] | PackedTraffic = (),
        tparams: TrafficParams | None = None,
        ys: np.ndarray | None = None,
    ) -> PositionOutput:
        if traffic or ys is not None:
            return general(state, ref, traffic, tparams, ys)
        try:
            f = float  # the compiled step's argument types, whatever numbers the records carry
            px, py, pz = state.p_enu_m
            vx, vy, vz = state.v_enu_m_s
            pd, vd, ad = ref.p_enu_m, ref.v_enu_m_s, ref.a_enu_m_s2
            yaw = f(ref.yaw_enu_rad)
            outer_step_kernel(
                ws, work.rows, io, f(px), f(py), f(pz), f(vx), f(vy), f(vz), f(pd[0]), f(pd[1]),
                f(pd[2]), f(vd[0]), f(vd[1]), f(vd[2]), f(ad[0]), f(ad[1]), f(ad[2]), yaw, k0, k1, hover,
            )  # fmt: skip
            r = io.tolist()
            status = r[R_STATUS]
            if status == FAST:
                x = (r[R_SX], r[R_SY], r[R_SZ])
                labels: tuple[str, ...] = ()
                mults: tuple[float, ...] = ()
            elif status == ONE_ROW:  # the most violated row alone is the KKT point
                x = (r[R_X0], r[R_X1], r[R_X2])
                labels = (row_labels[int(r[R_IWORST])],)
                mults = (r[R_T],)
            elif status == INVALID:
                return _invalid(ref, params)
            else:
                return _general(
                    params, work, row_labels, work.res, (r[O_U], r[O_U + 1], r[O_U + 2]), yaw,
                    work.n_zones, r[R_THRUST_LIM] != 0.0, r[R_TILT_LIM] != 0.0, r[R_CLEAR],
                )  # fmt: skip
        except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
            return _invalid(ref, params)
        q = O_Q
        return _new_output(
            PositionOutput,
            (
                x, (r[O_U], r[O_U + 1], r[O_U + 2]), (x[0], x[1], x[2] + GRAVITY_M_S2),
                (r[q], r[q + 1], r[q + 2], r[q + 3]), r[O_THRUST], labels, mults,
                r[R_THRUST_LIM] != 0.0, r[R_TILT_LIM] != 0.0, False, False, 0.0, r[R_CLEAR], True,
            ),
        )  # fmt: skip

    return step


def _constrain(
    params: PositionParams,
    compiled: CompiledZones,
    row_labels: tuple[str, ...],
    px: float,
    py: float,
    pz: float,
    vx: float,
    vy: float,
    vz: float,
    ux: float,
    uy: float,
    uz: float,
    yaw: float,
    dx: float,
    dy: float,
    dz: float,
    traffic_labels: tuple[str, ...] = (),
    n_traffic: int = 0,
) -> PositionOutput:
    """Limits and zones applied to the demand u* = (ux, uy, uz) at position p and velocity v,
    exactly (see the module docstring), and the attitude/thrust setpoint.

    `n_traffic`, `traffic_labels`: other aircraft predicted to the same instant, whose
    moving-sphere rows the caller has put after the zones' in `compiled.work.rows`
    (`offboard.control.traffic.traffic_rows_kernel`), and their labels (soft with the zones in
    the last stage; their gap does not count in the clearance, which is the zones').

    (dx, dy, dz) is a known acceleration acting on the vehicle besides the commanded one (the
    offset-free law's disturbance and drag estimate, 0 for the paper's law): the vehicle's
    acceleration is u + d, so every zone row n^T (u + d) >= b becomes n^T u >= b - n^T d, while
    the tilt and thrust limits stay on u (they are limits of the thrust vector u + g e3).
    Finite inputs are the caller's duty; arithmetic trouble gives `_invalid`'s hover command.

    The presaturation, the zone rows and the two shortcuts run compiled (`rows.constrain_kernel`);
    the general projection, rare, stays in `offboard.control.qp`."""
    try:
        g = GRAVITY_M_S2
        h = params.h_s
        demand = (ux, uy, uz)
        work = compiled.work
        n_zones = work.n_zones
        n_extra = n_traffic
        rows = work.room(n_zones + n_extra) if n_extra else work.rows
        if work.one_step:  # the paper's one-step rows (zones.zone_row), before the kernel
            omega = params.barrier_omega_rad_s
            for i, zone in enumerate(compiled.zones):
                nx, ny, nz, b, d = zone_row(
                    zone, (px, py, pz), (vx, vy, vz), "one_step", h, omega, params.zone_margin_m
                )
                rows[i] = (nx, ny, nz, b, d + params.zone_margin_m)
        if n_extra:
            row_labels = row_labels[:n_zones] + traffic_labels + row_labels[n_zones:]
        kr = work.res  # the kernel's results
        f = float  # the compiled step's argument types, whatever numbers the records carry
        constrain_kernel(
            work.ws, rows, kr, n_extra, f(px), f(py), f(pz), f(vx), f(vy), f(vz),
            f(ux), f(uy), f(uz), f(dx), f(dy), f(dz),
        )  # fmt: skip
        status = kr[R_STATUS]
        sx, sy, sz = float(kr[R_SX]), float(kr[R_SY]), float(kr[R_SZ])
        thrust_limited, tilt_limited = kr[R_THRUST_LIM] != 0.0, kr[R_TILT_LIM] != 0.0
        clearance = float(kr[R_CLEAR])
        if status == FAST:
            x: tuple[float, ...] = (sx, sy, sz)
            tx, ty, tz = sx, sy, sz + g
            q = attitude_from_thrust(tx, ty, tz, yaw)
            t_norm = params.hover_thrust_norm * math.sqrt(tx * tx + ty * ty + tz * tz) / g
            return _new_output(
                PositionOutput,
                (
                    x,
                    demand,
                    (tx, ty, tz),
                    q,
                    t_norm,
                    (),
                    (),
                    thrust_limited,
                    tilt_limited,
                    False,
                    False,
                    0.0,
                    clearance,
                    True,
                ),
            )
        if status == ONE_ROW:  # the most violated row alone is the KKT point
            x0, x1, x2 = float(kr[R_X0]), float(kr[R_X1]), float(kr[R_X2])
            x = (x0, x1, x2)
            tx, ty, tz = x0, x1, x2 + g
            q = attitude_from_thrust(tx, ty, tz, yaw)
            t_norm = params.hover_thrust_norm * math.sqrt(tx * tx + ty * ty + tz * tz) / g
            return _new_output(
                PositionOutput,
                (
                    x,
                    demand,
                    (tx, ty, tz),
                    q,
                    t_norm,
                    (row_labels[int(kr[R_IWORST])],),
                    (float(kr[R_T]),),
                    thrust_limited,
                    tilt_limited,
                    False,
                    False,
                    0.0,
                    clearance,
                    True,
                ),
            )
        return _general(
            params,
            work,
            row_labels,
            kr,
            demand,
            yaw,
            n_zones + n_extra,
            thrust_limited,
            tilt_limited,
            clearance,
        )
    except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
        return _invalid_yaw(yaw, params)


def _general(
    params: PositionParams,
    work: Workspace,
    row_labels: tuple[str, ...],
    kr: np.ndarray,
    demand: Vec3,
    yaw: float,
    nzr: int,
    thrust_limited: bool,
    tilt_limited: bool,
    clearance: float,
) -> PositionOutput:
    """The rest of `_constrain` when neither shortcut holds: the general exact projection of the
    presaturated demand (in kr) on the rows work.rows[:nzr] (zones, other aircraft) and the
    limits, its fallback stages, and the attitude setpoint."""
    try:
        g = GRAVITY_M_S2
        t_max = params._t_max
        sx, sy, sz = float(kr[R_SX]), float(kr[R_SY]), float(kr[R_SZ])
        lazy_c = float(kr[R_LAZY_C])

        # 4. the general exact projection, compiled (`qp.project3_arrays`): the zone and traffic
        # rows, then the minimum-thrust row and the tilt facets (lazy), then room for the cuts
        qa, qb = work.qp_rows(nzr)
        n_rows = nzr + work.la.shape[0]
        nt = params.tilt_facets
        sc = work.scratch
        res, _ = project3_arrays(sx, sy, sz, qa, qb, n_rows, nzr + 1, lazy_c, g, _BALL, t_max, scratch=sc)
        n_extra = 0  # slack non-negativity rows appended after the n_rows rows
        tilt_relaxed = False
        infeasible = False
        zone_slack = 0.0
        if res.feasible:
            x = res.x
            act, lam = res.active, res.multipliers
        else:
            ball = _BALL
            # stage 3: soft tilt (variable 4 = 100 * s_t)
            a4, b4 = work.a4, work.b4
            slack_rows_kernel(qa, qb, n_rows, nzr + 1, nzr + nt, 1.0 / TILT_SLACK_W, 3, a4, b4)
            res = project_arrays(
                (sx, sy, sz, 0.0), a4, b4, n_rows + 1, ball, t_max, exact_ball=False, scratch=sc
            )
            n_extra = 1
            tilt_relaxed = True
            if res.feasible:
                x = res.x
                act, lam = res.active, res.multipliers
            else:
                # stage 4: soft zones too (variable 5 = 1000 * s_z)
                a5, b5 = work.a5, work.b5
                slack_rows_kernel(a4, b4, n_rows + 1, 0, nzr - 1, 1.0 / ZONE_SLACK_W, 4, a5, b5)
                res = project_arrays(
                    (sx, sy, sz, 0.0, 0.0), a5, b5, n_rows + 2, ball, t_max, exact_ball=False, scratch=sc
                )
                n_extra = 2
                infeasible = True
                if res.feasible:
                    x = res.x
                    zone_slack = max(x[4], 0.0) / ZONE_SLACK_W
                    act, lam = res.active, res.multipliers
                else:  # cannot happen with consistent thrust limits; keep the limited demand
                    x = (sx, sy, sz)
                    act, lam = (), ()
        if len(act) == 1 and not n_extra:
            idx = act[0]
            labels: tuple[str, ...] | list[str] = (row_labels[idx] if idx < n_rows else "thrust_max",)
            mults: tuple[float, ...] | list[float] = lam
        else:
            labels = []
            mults = []
            for idx, mu in zip(act, lam):
                if n_rows <= idx < n_rows + n_extra:
                    continue  # slack non-negativity rows
                lab = row_labels[idx] if idx < n_rows else "thrust_max"
                if lab in labels:
                    mults[labels.index(lab)] += mu
                else:
                    labels.append(lab)
                    mults.append(mu)
            labels, mults = tuple(labels), tuple(mults)
        u = (x[0], x[1], x[2])
        if "tilt" in labels:
            tilt_limited = True
        if "thrust_max" in labels or "thrust_min" in labels or res.ball_scaled:
            thrust_limited = True
        tx, ty, tz = u[0], u[1], u[2] + g
        q = attitude_from_thrust(tx, ty, tz, yaw)
        t_norm = params.hover_thrust_norm * math.sqrt(tx * tx + ty * ty + tz * tz) / g
        return _new_output(
            PositionOutput,
            (
                u,
                demand,
                (tx, ty, tz),
                q,
                t_norm,
                labels,
                mults,
                thrust_limited,
                tilt_limited,
                tilt_relaxed,
                infeasible,
                zone_slack,
                clearance,
                True,
            ),
        )
    except (ArithmeticError, TypeError, ValueError, IndexError, AttributeError):
        return _invalid_yaw(yaw, params)
