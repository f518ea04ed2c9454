"""Nonlinear MPC of the position loop (CasADi): the optimisation-based peer of the predictive law.

Optional: needs the `nmpc` extra (``pip install -e '.[nmpc]'``, i.e. the `casadi` package; the
`test` extra includes it).

Model (ENU, the translational model the PX4-faithful profile implies). State x = [p, v, a]
(a: the acceleration the attitude loop has reached so far), input u = the commanded
acceleration (thrust/m - g e3):

    p' = v,   v' = a - c v + d,   a' = (u - a) / tau

with tau = `lag_tau_s` (PX4's attitude response, 0.13 s on px4-sih; tau = 0 drops a and gives
the double integrator v' = u - c v + d), c = `drag_per_s` (SIH_KDV 1 N/(m/s) on the 1 kg SIH
quad: 1/s) and d a constant disturbance acceleration estimated online (`observer_bandwidth_rad_s`,
0 = none). The model is linear, so it is discretised exactly (matrix exponential, step
`step_s`, zero-order hold). The sample is first predicted `delay_s` ahead with the command in
flight (the law's dead time, 45 ms on px4-sih).

Problem (multiple shooting: the states x_1..x_N are decision variables tied by the dynamics as
equality constraints; N = `horizon_steps`):

    min  sum_{j=1..N} w_j (q_pos |p_j - p_d,j|^2 + q_vel |v_j - v_d,j|^2)
         + sum_{j=0..N-1} r_accel |u_j - u_d,j|^2 + rho_1 sum s + rho_2 sum s^2
    s.t. x_{j+1} = A x_j + B u_j + E d,   x_0 = the (delay-predicted) sample
         tan(tilt_max) (u_z + g) >= |u_xy|                     (tilt cone, as the law)
         |u + g e3| <= g t_max / t_hover,  u_z + g >= g t_min / t_hover   (thrust range)
         h_i(p_j) + s_ij >= 0, s_ij >= 0   for every zone i and every node j = 1..N

and, for a plan that stays safe when it is the fallback, the same zone rows at four points
of the brake fallback's stopping path from the last node, p_N + f (brake_time_s + tau) v_N,
f = 1/4 .. 1 (without them the 1-iteration test below flew the shifted plan to its end and then
braked 1.41 m into the sphere). (w_N = `terminal_weight`, else 1; the reference is extrapolated with constant a_d, u_d = a_d +
c v_d - d keeps the model on it). The zone functions h_i are NONLINEAR, >= 0 exactly outside
the zone grown by its margin (the predictive law's `zone_margin_m` + `extra_margin_m`):

* sphere:    (|p - o|^2 - (D + m)^2) / (2 (D + m))
* cylinder:  a smooth maximum of ((rho^2 - (R + m)^2) / (2 (R + m)), z_min - m - z, z - z_max - m)
  (rho: the horizontal distance to the axis)
* polygon prism: a smooth maximum of its edges' outward half-plane distances n_k.p_xy - c_k - m
  and the two z pieces (its convex pieces; a non-convex polygon is replaced by its convex hull,
  which contains it: conservative).

The smooth maximum is the log-sum-exp with sharpness k = `zone_sharpness_per_m` minus log(n)/k,
which is <= the true maximum: the constraint is an inner (safe) approximation, at most log(n)/k
conservative. The slacks s keep the problem feasible when the vehicle cannot stop in time; a
slack at node 1 is reported as `infeasible` (the daemon's supervisor then holds).

Solver (chosen by measurement: `python -m offboard.control.baselines.nmpc` closes the loop on
the model itself, 10 ms samples, a 5 m/s line straight through a sphere, N = 20, T = 0.05 s, on
this project's 2-core machine while it was also running other jobs, so the absolute numbers
are loaded ones): **IPOPT**, warm-started (primal and dual) from the previous solution with
`warm_start_init_point`, mu_init 1e-3 and tol 1e-4. Measured per step (median / p99, failures
of 200 steps, min clearance): IPOPT 11.4 ms / 36 ms, 0 failures, 0.70 m (tol 1e-6; with the
warm-start settings above 2.7 instead of 12 iterations per step, 8.9 ms median);
`sqpmethod` + `qrqp` (exact Hessian, convexified by regularisation, 10 iterations) 16.9 ms /
8 s, 113 failures, 0.15 m; `sqpmethod` + OSQP 31 ms / 384 ms, 160 failures, 0.05 m. The SQP
variants fail on the nonconvex zone rows (the regularised indefinite Hessian gives the
active-set QP poor steps; OSQP's ADMM does not reach active-set accuracy in its iteration cap),
IPOPT does not. A 1 s horizon as N = 10 x 0.1 s cost the same as N = 20 x 0.05 s (11.9 ms: the
per-call overhead dominates at this size), so N = 20 is kept: zone rows every 0.25 m at 5 m/s
instead of every 0.5 m. `solver` = "sqp_qrqp" / "sqp_osqp" stays selectable for comparison.

Budget and fallback: each step gets at most `max_iter` SQP iterations (a fixed, deterministic
budget: the lockstep sim stays a function of its seed; the wall time is measured per step as
for every controller). A solve that converges within the budget becomes the new plan and its
first input is applied. A solve that does not converge (iteration cap, QP failure, non-finite
numbers) is a *solver failure*: the controller applies the LAST CONVERGED PLAN SHIFTED by the
time elapsed since it was computed (its input for the current instant; the diagnostics say
"nmpc:fallback"); the next solve is warm-started from the latest iterate (so a cold start that
needs more than one step's budget converges over a few steps). Once that plan is used up (older than
the horizon) or when there never was one, it brakes: u = -v / `brake_time_s` inside the same
tilt/thrust limits ("nmpc:brake").

Solving every sample at 100 Hz is what the benchmark does; `solve_period_s` > 0 re-solves only
that often (between solves the current plan is followed in time, as in the fallback), for
autopilots whose telemetry outruns the solver.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from offboard.control.baselines.arrays import FloatArray
from offboard.control.baselines.nmpc_model import CasadiExpr, zone_function
from offboard.control.baselines.nmpc_model import discretise as discretise  # re-exported (tests)
from offboard.control.baselines.nmpc_model import require_casadi as require_casadi  # re-exported
from offboard.control.interface import ControlOutput, Diagnostics, invalid_output
from offboard.control.position import PositionParams
from offboard.control.setpoint import attitude_from_thrust
from offboard.control.types import AttitudeTarget, Reference, VehicleState
from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2
from offboard.geometry import SphereZone, Zone, min_clearance, signed_distance

SOLVERS = ("sqp_qrqp", "ipopt", "sqp_osqp")
#: where along the brake fallback's stopping path from the last node (fractions of
#: (brake_time_s + lag_tau_s) v_N) the zone rows are also imposed
BRAKE_POINTS = (0.25, 0.5, 0.75, 1.0)
#: node 1's zone slack above which the step is reported infeasible (the model says the vehicle
#: enters a zone by more than this within one step; the daemon holds after 0.1 s of it)
INFEASIBLE_SLACK_M = 0.1
_EXTRA_OPTS: dict[str, dict[str, object]] = {}


@dataclass(frozen=True, slots=True)
class NMPCParams:
    step_s: float = 0.05  #: prediction step T, s
    horizon_steps: int = 20  #: N (horizon N T = 1 s)
    q_pos: float = 10.0  #: weight on position error, 1/m^2
    q_vel: float = 1.0  #: weight on velocity error, s^2/m^2
    r_accel: float = 0.2  #: weight on u - u_d, s^4/m^2
    terminal_weight: float = 5.0  #: w_N
    lag_tau_s: float = 0.13  #: attitude-loop lag of the model (0: double integrator)
    delay_s: float = 0.045  #: sample-to-actuation dead time predicted over
    drag_per_s: float = 1.0  #: linear drag k/m of the model, 1/s
    observer_bandwidth_rad_s: float = 4.0  #: disturbance estimate (0 = no estimate)
    disturbance_max_m_s2: float = 3.0  #: clip of each axis of the estimate
    extra_margin_m: float = 0.0  #: added to the zone margin of the law's params
    zone_sharpness_per_m: float = 20.0  #: k of the smooth maximum (cylinder, prism)
    zone_horizon_m: float = 30.0  #: zones farther than this from the vehicle are left out
    slack_l1: float = 1000.0  #: rho_1
    slack_l2: float = 1000.0  #: rho_2
    solver: str = "ipopt"  #: one of SOLVERS (see the module docstring)
    max_iter: int = 20  #: iteration budget per step
    brake_time_s: float = 0.5  #: the brake fallback's velocity time constant
    solve_period_s: float = 0.0  #: re-solve at most this often (0: every sample)

    def __post_init__(self) -> None:
        for name in (
            "step_s",
            "q_pos",
            "r_accel",
            "zone_sharpness_per_m",
            "zone_horizon_m",
            "brake_time_s",
            "disturbance_max_m_s2",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(
                    f"nmpc.{name}", f"must be a positive number, got {v!r}", "give a finite value > 0"
                )
        for name in (
            "q_vel",
            "terminal_weight",
            "lag_tau_s",
            "delay_s",
            "drag_per_s",
            "observer_bandwidth_rad_s",
            "extra_margin_m",
            "slack_l1",
            "slack_l2",
            "solve_period_s",
        ):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"nmpc.{name}", f"must be >= 0, got {v!r}", "give a finite value >= 0")
        for name, lo in (("horizon_steps", 1), ("max_iter", 1)):
            v = getattr(self, name)
            if not (isinstance(v, int) and not isinstance(v, bool) and v >= lo):
                # --set passes floats: accept integral ones
                if isinstance(v, float) and v.is_integer() and v >= lo:
                    object.__setattr__(self, name, int(v))
                    continue
                raise ConfigError(
                    f"nmpc.{name}",
                    f"must be an integer >= {lo}, got {v!r}",
                    f"e.g. {name} = 20" if name == "horizon_steps" else "e.g. 10",
                )
        if self.solver not in SOLVERS:
            raise ConfigError(
                "nmpc.solver", f"unknown solver {self.solver!r}", "choose from " + ", ".join(SOLVERS)
            )


class NMPC:
    """The CasADi problem, built once for a fixed zone set; `solve` per step."""

    def __init__(
        self,
        params: NMPCParams,
        zones: Sequence[Zone] = (),
        *,
        hover_thrust_norm: float = 0.5,
        thrust_min_norm: float = 0.12,
        thrust_max_norm: float = 1.0,
        tilt_max_deg: float = 45.0,
        zone_margin_m: float = 0.0,
    ) -> None:
        ca = require_casadi()
        self.ca = ca
        self.params = params
        self.zones = tuple(zones)
        par = params
        n, t = par.horizon_steps, par.step_s
        self.lag = par.lag_tau_s > 0.0
        self.nx = 9 if self.lag else 6
        nx, nz = self.nx, len(self.zones)
        self.A, self.B, self.E = discretise(par.lag_tau_s, par.drag_per_s, t)
        g = GRAVITY_M_S2
        self.tan_tilt = math.tan(math.radians(tilt_max_deg))
        self.a_norm_max = g * thrust_max_norm / hover_thrust_norm
        self.uz_min = g * thrust_min_norm / hover_thrust_norm - g
        self.margin_m = zone_margin_m + par.extra_margin_m

        X = ca.SX.sym("X", nx, n)  # x_1..x_N
        U = ca.SX.sym("U", 3, n)  # u_0..u_{N-1}
        nb = len(BRAKE_POINTS)
        self.n_rows = n + nb  # zone rows per zone: the N nodes, then the terminal brake points
        S = ca.SX.sym("S", nz * self.n_rows)
        P = ca.SX.sym("P", nx + 3 + 9 * n)  # x0, d, then per node p_d, v_d, u_d
        cost, g_dyn, g_in = self._horizon_terms(X, U, P)
        g_zone = self._zone_rows(X, S)
        if nz:
            cost += par.slack_l1 * ca.sum1(S) + par.slack_l2 * ca.dot(S, S)
        wvar = ca.vertcat(ca.vec(X), ca.vec(U), S)
        gexp = ca.vertcat(*g_dyn, *g_in, *g_zone)
        self.n_w = int(wvar.shape[0])
        self.n_g = int(gexp.shape[0])
        self.n_dyn, self.n_in, self.n_zone = nx * n, 2 * n, nz * self.n_rows
        self._ix_u = nx * n
        self._ix_s = nx * n + 3 * n
        self._nlp = {"x": wvar, "p": P, "f": cost, "g": gexp}
        self.max_iter = par.max_iter
        self.solver = self._make_solver(par.max_iter)
        self._set_bounds()
        self._w0: FloatArray | None = None
        self._lam_x0: FloatArray | None = None
        self._lam_g0: FloatArray | None = None
        self.last_status = ""
        self.last_iterations = 0

    def _horizon_terms(
        self, X: CasadiExpr, U: CasadiExpr, P: CasadiExpr
    ) -> tuple[CasadiExpr, list[CasadiExpr], list[CasadiExpr]]:
        """(cost, dynamics rows, input rows) over the horizon: tracking cost per node (terminal
        weight on the last), the model's step as equality rows, the tilt cone and thrust ball."""
        ca, par = self.ca, self.params
        n, nx, g = par.horizon_steps, self.nx, GRAVITY_M_S2
        x0 = P[:nx]
        d = P[nx : nx + 3]
        refs = ca.reshape(P[nx + 3 :], 9, n)
        A, B, E = ca.DM(self.A), ca.DM(self.B), ca.DM(self.E)
        cost: CasadiExpr = 0
        g_dyn: list[CasadiExpr] = []
        g_in: list[CasadiExpr] = []
        xprev = x0
        for j in range(n):
            xj, uj = X[:, j], U[:, j]
            g_dyn.append(xj - (A @ xprev + B @ uj + E @ d))
            xprev = xj
            w = par.terminal_weight if (j == n - 1 and par.terminal_weight > 0) else 1.0
            ep, ev = xj[0:3] - refs[0:3, j], xj[3:6] - refs[3:6, j]
            cost += w * (par.q_pos * ca.dot(ep, ep) + par.q_vel * ca.dot(ev, ev))
            eu = uj - refs[6:9, j]
            cost += par.r_accel * ca.dot(eu, eu)
            uz = uj[2] + g
            g_in.append(self.tan_tilt * uz - ca.sqrt(uj[0] ** 2 + uj[1] ** 2 + 1e-6))
            g_in.append(uj[0] ** 2 + uj[1] ** 2 + uz**2 - self.a_norm_max**2)
        return cost, g_dyn, g_in

    def _zone_rows(self, X: CasadiExpr, S: CasadiExpr) -> list[CasadiExpr]:
        """Zone rows (with their slacks): node j of zone i at i * n_rows + j, then its terminal
        brake points."""
        ca, par = self.ca, self.params
        n = par.horizon_steps
        g_zone: list[CasadiExpr] = []
        stop_s = par.brake_time_s + par.lag_tau_s
        for i, zone in enumerate(self.zones):
            for j in range(n):
                g_zone.append(
                    zone_function(ca, zone, X[0:3, j], self.margin_m, par.zone_sharpness_per_m)
                    + S[i * self.n_rows + j]
                )
            for b, frac in enumerate(BRAKE_POINTS):
                pt = X[0:3, n - 1] + frac * stop_s * X[3:6, n - 1]
                g_zone.append(
                    zone_function(ca, zone, pt, self.margin_m, par.zone_sharpness_per_m)
                    + S[i * self.n_rows + n + b]
                )
        return g_zone

    def _set_bounds(self) -> None:
        """Variable bounds (minimum vertical acceleration, slacks >= 0) and row bounds (dynamics
        = 0, cone >= 0, ball <= 0, zones >= 0)."""
        n = self.params.horizon_steps
        lbw = np.full(self.n_w, -np.inf)
        ubw = np.full(self.n_w, np.inf)
        for j in range(n):
            lbw[self._ix_u + 3 * j + 2] = self.uz_min
        lbw[self._ix_s :] = 0.0
        self.lbw, self.ubw = lbw, ubw
        self.lbg = np.r_[np.zeros(self.n_dyn), np.tile([0.0, -np.inf], n), np.zeros(self.n_zone)]
        self.ubg = np.r_[np.zeros(self.n_dyn), np.tile([np.inf, 0.0], n), np.full(self.n_zone, np.inf)]

    def _make_solver(self, max_iter: int) -> CasadiExpr:
        ca, par = self.ca, self.params
        if par.solver == "ipopt":
            opts = {
                "ipopt.print_level": 0,
                "print_time": False,
                "ipopt.sb": "yes",
                "ipopt.max_iter": max_iter,
                "ipopt.warm_start_init_point": "yes",
                "ipopt.tol": 1e-4,
                "ipopt.mu_init": 1e-3,
                "ipopt.warm_start_bound_push": 1e-6,
                "ipopt.warm_start_mult_bound_push": 1e-6,
                "error_on_fail": False,
            }
            opts.update(_EXTRA_OPTS.get("ipopt", {}))
            return ca.nlpsol("nmpc", "ipopt", self._nlp, opts)
        else:
            qp = "qrqp" if par.solver == "sqp_qrqp" else "osqp"
            qp_opts = (
                {"print_iter": False, "print_header": False, "error_on_fail": False}
                if qp == "qrqp"
                else {
                    "osqp": {"verbose": False, "eps_abs": 1e-6, "eps_rel": 1e-6, "max_iter": 4000},
                    "error_on_fail": False,
                }
            )
            opts = {
                "qpsol": qp,
                "qpsol_options": qp_opts,
                "max_iter": max_iter,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
                "print_time": False,
                "error_on_fail": False,
                "hessian_approximation": "exact",
                "convexify_strategy": "regularize",
                "tol_pr": 1e-6,
                "tol_du": 1e-4,
            }
            opts.update(_EXTRA_OPTS.get("sqp", {}))
            return ca.nlpsol("nmpc", "sqpmethod", self._nlp, opts)

    def set_iteration_budget(self, max_iter: int) -> None:
        """Rebuild the solver with another iteration budget (the plan and warm start stay)."""
        if not (isinstance(max_iter, int) and max_iter >= 1):
            raise ConfigError("nmpc.max_iter", f"must be an integer >= 1, got {max_iter!r}")
        self.max_iter = max_iter
        self.solver = self._make_solver(max_iter)

    def reset(self) -> None:
        self._w0 = self._lam_x0 = self._lam_g0 = None

    def initial_guess(self, x0: FloatArray, u: FloatArray, d: FloatArray) -> FloatArray:
        """Roll the model out with constant input u (a cold start)."""
        n = self.params.horizon_steps
        xs: list[FloatArray] = []
        x = x0
        for _ in range(n):
            x = self.A @ x + self.B @ u + self.E @ d
            xs.append(x)
        w: FloatArray = np.r_[np.concatenate(xs), np.tile(u, n), np.zeros(self.n_w - self._ix_s)]
        return w

    def shift(self, w: FloatArray, k: int, d: FloatArray) -> FloatArray:
        """A solution vector moved k steps ahead in time (the tail repeats the last input)."""
        if k <= 0:
            return w
        n, nx = self.params.horizon_steps, self.nx
        k = min(k, n)
        X = w[: self._ix_u].reshape(n, nx)
        U = w[self._ix_u : self._ix_s].reshape(n, 3)
        Xn = np.vstack([X[k:], np.repeat(X[-1:], k, axis=0)])
        Un = np.vstack([U[k:], np.repeat(U[-1:], k, axis=0)])
        for j in range(n - k, n):  # roll the tail forward with the repeated input
            xp = Xn[j - 1] if j > 0 else X[-1]
            Xn[j] = self.A @ xp + self.B @ Un[j] + self.E @ d
        Sn = w[self._ix_s :].copy()
        shifted: FloatArray = np.r_[Xn.ravel(), Un.ravel(), Sn]
        return shifted

    def solve(
        self, x0: FloatArray, d: FloatArray, refs: FloatArray, p_now: FloatArray, warm: FloatArray | None
    ) -> tuple[bool, FloatArray, dict[str, object]]:
        """(converged, solution vector, info). `refs`: (N, 9) rows p_d, v_d, u_d."""
        par, _n = self.params, self.params.horizon_steps
        p = np.r_[x0, d, refs.ravel()]
        lbg = self.lbg.copy()
        if self.zones:
            base = self.n_dyn + self.n_in
            for i, zone in enumerate(self.zones):
                if signed_distance(zone, tuple(p_now))[0] > par.zone_horizon_m:
                    lbg[base + i * self.n_rows : base + (i + 1) * self.n_rows] = -np.inf
        if warm is None:
            warm = self.initial_guess(x0, refs[0, 6:9], d)
        kw = dict(x0=warm, p=p, lbx=self.lbw, ubx=self.ubw, lbg=lbg, ubg=self.ubg)
        if self._lam_g0 is not None:
            kw["lam_x0"] = self._lam_x0
            kw["lam_g0"] = self._lam_g0
        res = self.solver(**kw)
        stats = self.solver.stats()
        ok = bool(stats.get("success", False))
        w = np.asarray(res["x"], float).ravel()
        if not np.all(np.isfinite(w)):
            ok = False
        self.last_status = str(stats.get("return_status", ""))
        self.last_iterations = int(stats.get("iter_count", 0) or 0)
        lam_x = np.asarray(res["lam_x"], float).ravel()
        lam_g = np.asarray(res["lam_g"], float).ravel()
        if np.all(np.isfinite(lam_x)) and np.all(np.isfinite(lam_g)):
            self._lam_x0, self._lam_g0 = lam_x, lam_g
        else:
            self._lam_x0 = self._lam_g0 = None
        return ok, w, {"status": self.last_status, "iterations": self.last_iterations}

    def inputs(self, w: FloatArray) -> FloatArray:
        return w[self._ix_u : self._ix_s].reshape(self.params.horizon_steps, 3)

    def states(self, w: FloatArray) -> FloatArray:
        return w[: self._ix_u].reshape(self.params.horizon_steps, self.nx)

    def slacks(self, w: FloatArray) -> FloatArray:
        return (
            w[self._ix_s :].reshape(len(self.zones), self.n_rows)
            if self.zones
            else np.zeros((0, self.n_rows))
        )


class NMPCController:
    """NMPC behind the Controller interface (`update(state, ref) -> ControlOutput`, `reset()`).

    `position_params`: the law's PositionParams (hover thrust, thrust range, tilt limit and zone
    margin, with the autopilot's MPC_THR_HOVER / MPC_TILTMAX_AIR applied by the factory)."""

    def __init__(
        self, params: NMPCParams, position_params: PositionParams, zones: Iterable[Zone] = ()
    ) -> None:
        self.params = params
        self.position_params = position_params
        self.zones = tuple(zones)
        pp = position_params
        self.hover_thrust_norm = pp.hover_thrust_norm
        self.mpc = NMPC(
            params,
            self.zones,
            hover_thrust_norm=pp.hover_thrust_norm,
            thrust_min_norm=pp.thrust_min_norm,
            thrust_max_norm=pp.thrust_max_norm,
            tilt_max_deg=pp.tilt_max_deg,
            zone_margin_m=pp.zone_margin_m,
        )
        # the model over one 10 ms sample (observer, delay prediction) is built per dt on demand
        self._dt_cache: dict[float, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self.solver_failures = 0
        self.fallback_steps = 0
        self.solves = 0
        self.reset()

    # -- state --------------------------------------------------------------------------
    def reset(self) -> None:
        self.mpc.reset()
        self._plan_w: FloatArray | None = None  # the last converged plan
        self._plan_t_s = math.nan  # ... the time its node 0 applies from
        self._iter_w: FloatArray | None = None  # the latest iterate (the warm start)
        self._iter_t_s = math.nan
        self._t_prev: float | None = None
        self._x_model: FloatArray | None = None  # model state after the previous command
        self._u_prev = np.zeros(3)
        self._d = np.zeros(3)
        self._z0: float | None = None
        self._airborne = False
        self._last_solve_t = -math.inf
        self.last_info: dict[str, object] = {}

    def _model_dt(self, dt: float) -> tuple[FloatArray, FloatArray, FloatArray]:
        key = round(dt, 4)
        m = self._dt_cache.get(key)
        if m is None:
            if len(self._dt_cache) > 64:
                self._dt_cache.clear()
            m = discretise(self.params.lag_tau_s, self.params.drag_per_s, max(key, 1e-4))
            self._dt_cache[key] = m
        return m

    def _plan_input(self, t_s: float) -> tuple[FloatArray | None, int]:
        """The last converged plan's input at time t_s (None when there is none / it ran out)."""
        if self._plan_w is None:
            return None, 0
        k = int(math.floor((t_s - self._plan_t_s) / self.params.step_s + 1e-9))
        if k < 0 or k >= self.params.horizon_steps:
            return None, k
        return self.mpc.inputs(self._plan_w)[k], k

    def _brake(self, v: FloatArray) -> FloatArray:
        return self._limit(-v / self.params.brake_time_s - self._d + self.params.drag_per_s * v)

    def _limit(self, u: FloatArray) -> FloatArray:
        """Project u into the tilt cone and thrust range (as the problem's constraints)."""
        g = GRAVITY_M_S2
        m = self.mpc
        uz = max(u[2], m.uz_min)
        t = np.array([u[0], u[1], uz + g])
        h = math.hypot(t[0], t[1])
        hmax = m.tan_tilt * t[2]
        if h > hmax:
            t[0:2] *= hmax / h
        nrm = float(np.linalg.norm(t))
        if nrm > m.a_norm_max:
            t *= m.a_norm_max / nrm
        return np.array([t[0], t[1], t[2] - g])

    # -- one step -----------------------------------------------------------------------
    def update(self, state: VehicleState, ref: Reference) -> ControlOutput:
        try:
            p = np.asarray(state.p_enu_m, float)
            v = np.asarray(state.v_enu_m_s, float)
            pd = np.asarray(ref.p_enu_m, float)
            vd = np.asarray(ref.v_enu_m_s, float)
            ad = np.asarray(ref.a_enu_m_s2, float)
            t_s = float(state.t_s)
            if not all(np.all(np.isfinite(x)) for x in (p, v, pd, vd, ad)) or not math.isfinite(t_s):
                raise ValueError("non-finite state or reference")
            u, labels, infeasible, slack = self._step(t_s, p, v, pd, vd, ad)
            g = GRAVITY_M_S2
            tvec = (float(u[0]), float(u[1]), float(u[2] + g))
            thrust = self.hover_thrust_norm * math.sqrt(tvec[0] ** 2 + tvec[1] ** 2 + tvec[2] ** 2) / g
            thrust = min(
                self.position_params.thrust_max_norm, max(self.position_params.thrust_min_norm, thrust)
            )
            q = attitude_from_thrust(*tvec, float(ref.yaw_enu_rad))
            if not all(math.isfinite(x) for x in (*q, thrust)):
                raise ValueError("non-finite NMPC output")
            clearance = min_clearance(self.zones, state.p_enu_m) if self.zones else math.inf
            h = math.hypot(u[0], u[1])
            tilt_lim = h >= 0.999 * self.mpc.tan_tilt * (u[2] + g)
            thr_lim = float(np.linalg.norm(tvec)) >= 0.999 * self.mpc.a_norm_max
            diag = Diagnostics(
                labels,
                (),
                thr_lim,
                tilt_lim,
                False,
                infeasible,
                slack,
                clearance,
                (float(u[0]), float(u[1]), float(u[2])),
                True,
                (float(self._d[0]), float(self._d[1]), float(self._d[2])),
                self.params.drag_per_s,
            )
            return ControlOutput(AttitudeTarget(q, thrust), (float(u[0]), float(u[1]), float(u[2])), diag)
        except Exception:
            return invalid_output(self.hover_thrust_norm, self.zones, state, ref)

    def _observe(self, t_s: float, p: FloatArray, v: FloatArray) -> FloatArray:
        """Advance the model state to this sample; update the disturbance estimate; return the
        model state x at t_s (measured p, v; modelled a)."""
        par = self.params
        if self._z0 is None:
            self._z0 = float(p[2])
        if not self._airborne and abs(float(p[2]) - self._z0) > 0.3:
            self._airborne = True  # the estimate holds on the ground (contact forces)
        if self._x_model is None or self._t_prev is None:
            a = np.zeros(3)
        else:
            dt = t_s - self._t_prev
            if 0.0 < dt < 0.5:
                A, B, E = self._model_dt(dt)
                xp = A @ self._x_model + B @ self._u_prev + E @ self._d
                if par.observer_bandwidth_rad_s > 0 and self._airborne:
                    innov = v - xp[3:6]
                    gain = min(1.0, par.observer_bandwidth_rad_s * dt) / dt
                    self._d = np.clip(
                        self._d + gain * innov, -par.disturbance_max_m_s2, par.disturbance_max_m_s2
                    )
                a = xp[6:9] if self.mpc.lag else np.zeros(3)
            else:
                a = self._x_model[6:9] if self.mpc.lag else np.zeros(3)
        self._t_prev = t_s
        x: FloatArray = np.r_[p, v, a] if self.mpc.lag else np.r_[p, v]
        return x

    def _step(
        self, t_s: float, p: FloatArray, v: FloatArray, pd: FloatArray, vd: FloatArray, ad: FloatArray
    ) -> tuple[FloatArray, tuple[str, ...], bool, float]:
        par, mpc = self.params, self.mpc
        n, T = par.horizon_steps, par.step_s
        x = self._observe(t_s, p, v)
        # predict over the dead time with the command in flight
        x0 = x
        if par.delay_s > 0:
            A, B, E = self._model_dt(par.delay_s)
            x0 = A @ x + B @ self._u_prev + E @ self._d
        t0 = t_s + par.delay_s
        labels: list[str] = []
        u = None
        infeasible = False
        slack_m = 0.0
        due = par.solve_period_s <= 0 or t_s - self._last_solve_t >= par.solve_period_s - 1e-9
        if not due:
            u, _k = self._plan_input(t0)
            if u is None:
                due = True
        if due:
            tj = np.arange(1, n + 1) * T + (t0 - t_s)  # node j's time from the sample
            tj0 = tj - T  # input j's start time
            # reference at node times (constant a_d from the sample time)
            pdj = pd + np.outer(tj, vd) + 0.5 * np.outer(tj * tj, ad)
            vdj = vd + np.outer(tj, ad)
            vdu = vd + np.outer(tj0, ad)
            udj = ad + par.drag_per_s * vdu - self._d
            refs = np.hstack([pdj, vdj, udj])
            # warm start: the latest iterate (converged or not), moved to this time
            warm = None
            if self._iter_w is not None:
                k = int(round((t0 - self._iter_t_s) / T))
                if 0 <= k < n:
                    warm = mpc.shift(self._iter_w, k, self._d)
            t_c = time.perf_counter()
            ok, w, info = mpc.solve(x0, self._d, refs, p, warm)
            info["solve_s"] = time.perf_counter() - t_c
            self.solves += 1
            self._last_solve_t = t_s
            self.last_info = info
            if np.all(np.isfinite(w)):
                self._iter_w, self._iter_t_s = w, t0
            if ok:
                self._plan_w, self._plan_t_s = w, t0
                u = mpc.inputs(w)[0].copy()
                if mpc.zones:
                    s = mpc.slacks(w)
                    slack_m = float(np.max(s)) if s.size else 0.0
                    infeasible = bool(s.size and float(np.max(s[:, 0])) > INFEASIBLE_SLACK_M)
                    if slack_m > 1e-4:
                        labels.append("nmpc:slack")
            else:
                self.solver_failures += 1
                labels.append("nmpc:not_converged")
                u, _k = self._plan_input(t0)
                if u is not None:
                    labels.append("nmpc:fallback")
                    self.fallback_steps += 1
                    u = u.copy()
        if u is None:
            labels.append("nmpc:brake")
            u = self._brake(v)
        u = self._limit(np.asarray(u, float))
        self._u_prev = u
        self._x_model = x
        return u, tuple(labels), infeasible, slack_m


def solver_benchmark(
    steps: int = 200, solvers: Sequence[str] = SOLVERS, horizon: int = 20, seed: int = 0
) -> dict[str, dict[str, float]]:
    """Closed loop on the model itself (with the 10 ms sample, a sphere straight ahead, a 5 m/s
    line reference through it): per-step solve time (median, p99) and failures per solver."""
    out: dict[str, dict[str, float]] = {}
    zone = SphereZone((12.0, 0.0, 5.0), 3.0, "ball")
    for solver in solvers:
        par = NMPCParams(
            solver=solver,
            horizon_steps=horizon,
            delay_s=0.0,
            observer_bandwidth_rad_s=0.0,
            max_iter=100 if solver == "ipopt" else 10,
        )
        ctl = NMPCController(par, PositionParams(h_s=0.35, zone_margin_m=0.2), (zone,))
        A, B, _E = discretise(par.lag_tau_s, par.drag_per_s, 0.01)
        x = np.r_[0.0, 0.2, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        times, clear = [], []
        for i in range(steps):
            t = i * 0.01
            ref = Reference((5.0 * t, 0.0, 5.0), (5.0, 0.0, 0.0))
            st = VehicleState(t, tuple(x[0:3]), tuple(x[3:6]))
            t0 = time.perf_counter()
            out_i = ctl.update(st, ref)
            times.append(time.perf_counter() - t0)
            x = A @ x + B @ np.asarray(out_i.accel_enu_m_s2)
            clear.append(min_clearance((zone,), tuple(x[0:3])))
        arr = np.sort(np.array(times)) * 1e6
        out[solver] = {
            "median_us": float(np.median(arr)),
            "p99_us": float(np.percentile(arr, 99)),
            "failures": ctl.solver_failures,
            "min_clearance_m": float(min(clear)),
        }
    return out


if __name__ == "__main__":  # pragma: no cover - the solver-choice measurement
    import json
    import sys

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 20
    print(json.dumps(solver_benchmark(horizon=n), indent=1))
