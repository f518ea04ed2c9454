"""Linear MPC of the position loop solved with OSQP: what an MPC user would pick instead.

Optional: needs the `mpc` extra (``pip install -e '.[mpc]'``, i.e. the `osqp` package).

Formulation (ENU, per control step; the error model is the same double integrator the
predictive law uses, with w = u - a_d and the reference extrapolated with constant a_d):

    x = [e, ė] in R^6 (e = p - p_d),   x_{j+1} = A x_j + B w_j,   A = [[I, T I], [0, I]],
    B = [[T²/2 I], [T I]]  (exact zero-order-hold discretisation with step T = `step_s`),

    min   Σ_{j=1..N} x_jᵀ Q x_j + Σ_{j=0..N-1} w_jᵀ R w_j          (Q = diag(q_pos I, q_vel I),
                                                                   R = r I; x_N weighted by
                                                                   `terminal_weight` x Q)
    s.t.  x_0 = current error,
          u_min - a_d <= w_j <= u_max - a_d                       (acceleration box: the tilt
                                                                   and thrust limits as a box,
                                                                   |u_xy| <= g tan(tilt) / sqrt 2
                                                                   per axis, u_z in thrust range)
          d_i(p̄_0) + ∇d_iᵀ (p_d,j + e_j - p̄_0) >= margin_i,   j = 1..N, each zone i,

where d_i is the zone's signed distance (offboard.geometry) linearised at the current position
p̄_0. Every zone here is convex, so its signed distance is convex outside it and the linearisation
under-estimates it: the half-space is an inner (safe) approximation of the free space. Zone rows
are kept for all zones in a fixed sparsity pattern (OSQP is set up once and warm-started); zones
farther than `zone_horizon_m` get -inf lower bounds. The first input w_0 is applied:
u = a_d + w_0. If OSQP does not return a solution, the unconstrained LQ-like fallback
u = a_d - K x_0 (the first step of the unconstrained problem) is used and flagged.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from types import ModuleType
from typing import TypedDict

import numpy as np

from offboard.control.baselines.arrays import FloatArray
from offboard.control.baselines.smpc import constrained_command
from offboard.control.position import PositionOutput, PositionParams
from offboard.control.types import Reference, VehicleState
from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2
from offboard.geometry import Zone, signed_distance


class MPCDiagnostics(TypedDict):
    """What `LinearMPC.solve` says besides u: OSQP's status ("fallback: ..." when the PD
    fallback replaced an unusable solution) and the indices of the zones within the horizon."""

    status: str
    zones_considered: list[int]


@dataclass(frozen=True, slots=True)
class LinearMPCParams:
    step_s: float = 0.05  #: prediction step T
    horizon_steps: int = 20  #: N (horizon N T = 1 s)
    q_pos: float = 10.0  #: weight on position error (1/m²)
    q_vel: float = 1.0  #: weight on velocity error (s²/m²)
    r_accel: float = 0.2  #: weight on w (s⁴/m²)
    terminal_weight: float = 5.0  #: x_N weighted by terminal_weight * Q
    tilt_max_rad: float = math.radians(45.0)
    accel_up_max_m_s2: float = GRAVITY_M_S2  #: thrust max 2 m g -> +g upward
    accel_down_max_m_s2: float = 0.8 * GRAVITY_M_S2  #: thrust min 0.2 m g
    zone_margin_m: float = 0.0
    zone_horizon_m: float = 30.0
    max_iter: int = 200

    def __post_init__(self) -> None:
        for name in (
            "step_s",
            "q_pos",
            "r_accel",
            "tilt_max_rad",
            "accel_up_max_m_s2",
            "accel_down_max_m_s2",
            "zone_horizon_m",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ConfigError(f"linear_mpc.{name}", f"must be a positive number, got {v!r}")
        for name in ("q_vel", "terminal_weight", "zone_margin_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ConfigError(f"linear_mpc.{name}", f"must be >= 0, got {v!r}")
        if not (isinstance(self.horizon_steps, int) and self.horizon_steps >= 1):
            raise ConfigError(
                "linear_mpc.horizon_steps", f"must be an integer >= 1, got {self.horizon_steps!r}"
            )


def _require_osqp() -> tuple[ModuleType, ModuleType]:
    try:  # optional: OSQP (and the SciPy it brings) come with the mpc extra, not the base install
        import osqp
        import scipy.sparse as sp
    except ImportError as exc:
        raise ConfigError(
            "--controller",
            "linear_mpc needs the optional OSQP solver",
            "pip install -e '.[mpc]' (installs osqp)",
        ) from exc
    return osqp, sp


class LinearMPC:
    """The OSQP problem, set up once for a fixed number of zones; `solve` per step."""

    def __init__(self, params: LinearMPCParams, zones: Sequence[Zone] = ()) -> None:
        osqp, sp = _require_osqp()
        self.params = params
        self.zones = tuple(zones)
        n, t = params.horizon_steps, params.step_s
        i3 = np.eye(3)
        a = np.block([[i3, t * i3], [np.zeros((3, 3)), i3]])
        b = np.vstack([0.5 * t * t * i3, t * i3])
        self._a, self._b = a, b
        nx, nu = 6 * n, 3 * n
        self._nx, self._nu = nx, nu
        q = np.diag([params.q_pos] * 3 + [params.q_vel] * 3)
        qs = [q] * (n - 1) + [params.terminal_weight * q if params.terminal_weight > 0 else q]
        p_mat = sp.block_diag(
            [sp.csc_matrix(2 * m) for m in qs] + [sp.identity(nu) * 2 * params.r_accel], format="csc"
        )
        # Dynamics: x_{j+1} - A x_j - B w_j = 0 (x_0 given -> rhs A x_0 for j = 0).
        ax = sp.kron(sp.identity(n), -sp.identity(6)) + sp.kron(sp.eye(n, k=-1), a)
        bu = sp.kron(sp.identity(n), b)
        a_eq = sp.hstack([ax, bu])
        a_box = sp.hstack([sp.csc_matrix((nu, nx)), sp.identity(nu)])
        nz = len(self.zones)
        # Zone rows: one per zone per step, touching e_j (the first 3 entries of x_j).
        rows: list[int] = []
        cols: list[int] = []
        for i in range(nz):
            for j in range(n):
                for k in range(3):
                    rows.append(i * n + j)
                    cols.append(6 * j + k)
        self._zone_rows = (np.array(rows, dtype=int), np.array(cols, dtype=int))
        a_zone = sp.csc_matrix((np.ones(len(rows)), self._zone_rows), shape=(nz * n, nx + nu))
        a_csc = sp.vstack([a_eq, a_box, a_zone], format="csc")
        a_csc.sort_indices()
        self._a_mat = a_csc
        self._n_eq, self._n_box, self._n_zone = 6 * n, nu, nz * n
        m = self._a_mat.shape[0]
        self._l = np.zeros(m)
        self._u = np.zeros(m)
        self._q = np.zeros(nx + nu)
        self._solver = osqp.OSQP()
        self._solver.setup(
            P=p_mat,
            q=self._q,
            A=self._a_mat,
            l=self._l,
            u=self._u,
            verbose=False,
            warm_starting=True,
            polishing=False,
            max_iter=params.max_iter,
            eps_abs=1e-5,
            eps_rel=1e-5,
        )
        # Map from (row, col) of the zone block to the index in A's CSC data array.
        self._zone_data_idx = np.empty(len(rows), dtype=int)
        base = self._n_eq + self._n_box
        for idx, (r, c) in enumerate(zip(*self._zone_rows)):
            start, end = a_csc.indptr[c], a_csc.indptr[c + 1]
            pos = np.searchsorted(a_csc.indices[start:end], base + r)
            self._zone_data_idx[idx] = start + pos
        self.last_status = ""

    def accel_bounds(self) -> tuple[FloatArray, FloatArray]:
        """(u_min, u_max) of the acceleration box, m/s²."""
        p = self.params
        h = GRAVITY_M_S2 * math.tan(p.tilt_max_rad) / math.sqrt(2.0)
        return (np.array([-h, -h, -p.accel_down_max_m_s2]), np.array([h, h, p.accel_up_max_m_s2]))

    def solve(
        self,
        e_m: Sequence[float] | FloatArray,
        ed_m_s: Sequence[float] | FloatArray,
        a_d_m_s2: Sequence[float],
        p_enu_m: Sequence[float],
        p_d_enu_m: Sequence[float],
        v_d_enu_m_s: Sequence[float],
    ) -> tuple[FloatArray, MPCDiagnostics]:
        """u (m/s², ENU) for the current error; diagnostics {status, active_zones}."""
        par, n, t = self.params, self.params.horizon_steps, self.params.step_s
        x0 = np.r_[np.asarray(e_m, float), np.asarray(ed_m_s, float)]
        a_d = np.asarray(a_d_m_s2, float)
        self._l[:] = 0.0
        self._u[:] = 0.0
        ax0 = self._a @ x0
        self._l[:6] = -ax0
        self._u[:6] = -ax0
        umin, umax = self.accel_bounds()
        lo = np.tile(umin - a_d, n)
        hi = np.tile(umax - a_d, n)
        self._l[self._n_eq : self._n_eq + self._n_box] = lo
        self._u[self._n_eq : self._n_eq + self._n_box] = hi
        base = self._n_eq + self._n_box
        data = self._a_mat.data.copy()
        p0 = np.asarray(p_enu_m, float)
        pd0 = np.asarray(p_d_enu_m, float)
        vd = np.asarray(v_d_enu_m_s, float)
        active: list[int] = []
        for i, zone in enumerate(self.zones):
            d0, grad = signed_distance(zone, p_enu_m)
            g = np.asarray(grad, float)
            for j in range(n):
                tj = (j + 1) * t
                pdj = pd0 + vd * tj + 0.5 * a_d * tj * tj
                row = base + i * n + j
                # d0 + g.(pdj + e_j - p0) >= margin  <=>  g.e_j >= margin - d0 - g.(pdj - p0)
                data[self._zone_data_idx[(i * n + j) * 3 : (i * n + j) * 3 + 3]] = g
                if d0 > par.zone_horizon_m:
                    self._l[row] = -np.inf
                else:
                    self._l[row] = par.zone_margin_m - d0 - float(g @ (pdj - p0))
                self._u[row] = np.inf
            if d0 <= par.zone_horizon_m:
                active.append(i)
        self._solver.update(Ax=data, l=self._l, u=self._u)
        res = self._solver.solve(raise_error=False)
        status = str(res.info.status)
        self.last_status = status
        w = res.x[self._nx : self._nx + 3] if res.x is not None else None
        if w is None or not np.all(np.isfinite(w)):
            # Fallback: PD on the error, then the box (flagged in the diagnostics).
            k_p, k_d = par.q_pos**0.5, 2.0 * (par.q_pos**0.25)
            w = np.clip(-k_p * x0[:3] - k_d * x0[3:], lo[:3], hi[:3])
            status = "fallback: " + status
        return a_d + np.asarray(w, float), {"status": status, "zones_considered": active}


class LinearMPCController:
    """Linear MPC + the predictive controller's exact constraint stage (tilt cone, thrust range
    and zone barrier rows via `smpc.constrained_command`), so it never commands more than the
    same limits allow. `step(state, ref)` returns the control core's PositionOutput."""

    def __init__(
        self, params: LinearMPCParams, position_params: PositionParams, zones: Iterable[Zone] = ()
    ) -> None:
        self.params = params
        self.position_params = position_params
        self.zones = tuple(zones)
        self.mpc = LinearMPC(params, self.zones)
        self.last_diagnostics: MPCDiagnostics | None = None

    def step(self, state: VehicleState, ref: Reference) -> PositionOutput:
        e = np.subtract(state.p_enu_m, ref.p_enu_m)
        ed = np.subtract(state.v_enu_m_s, ref.v_enu_m_s)
        u, diag = self.mpc.solve(e, ed, ref.a_enu_m_s2, state.p_enu_m, ref.p_enu_m, ref.v_enu_m_s)
        self.last_diagnostics = diag
        return constrained_command(state, ref, u, self.position_params, self.zones)
