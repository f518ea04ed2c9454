"""The outer law's per-step arithmetic before the projection, compiled (`offboard.jit`): the
PX4-style presaturation of the demand, the zone rows (barrier sphere, cylinder and polygon
prism, exact signed distances), the known-acceleration shift of every row, the clearance, and
the two shortcuts that settle most steps without the general projection (u_sat meets every row;
the one most violated row alone is the KKT point). `offboard.control.position._constrain` calls
`constrain_kernel` once per step and finishes with the attitude setpoint, or hands the rows to
the general projection (`offboard.control.qp`) when neither shortcut holds.

Memory: one float64 workspace per law (`Workspace`): the parameters, the zones and the polygons'
edges, packed once; a rows array (nx, ny, nz, b, distance per row) the kernel fills with the zone
rows and reads the rows the caller adds (zones in one_step mode, other aircraft); a result array.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from offboard.control.position_params import PositionParams
from offboard.control.qp import QPScratch
from offboard.control.qp_kernels import FEAS_TOL  # the projection's tolerance, one value
from offboard.control.setpoint import attitude_from_thrust
from offboard.frames import GRAVITY_M_S2
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone, polygon_buffer, polygon_sdf2_kernel
from offboard.jit import njit, warmer

# workspace layout: parameters, then 8 numbers per zone, then the polygons' packed edges
W_TMIN, W_TMAX, W_TAN, W_COS, W_SECTOR, W_OMEGA0, W_BRAKE, W_OMEGA_MAX, W_MARGIN = range(9)
W_NLIM, W_NZONE, W_ZONES = 9, 10, 11  # limit rows, zones, offset of the zones
W_LIMITS = 12  # 4 per limit row (a0, a1, a2, b): row 0 minimum thrust, then the tilt facets
ZONE_STRIDE = 8  # kind, then up to 7 numbers (see `Workspace`)
# result layout
R_STATUS, R_SX, R_SY, R_SZ, R_THRUST_LIM, R_TILT_LIM, R_CLEAR, R_WORST, R_IWORST, R_T = range(10)
R_X0, R_X1, R_X2, R_LAZY_C, R_NROWS = 10, 11, 12, 13, 14
R_N = 15
#: `outer_step_kernel`'s results after the R_* ones (`Workspace.io`): the attitude setpoint q
#: (w, x, y, z) and thrust, u* (the demand)
O_Q, O_THRUST, O_U = R_N, R_N + 4, R_N + 5
O_N = R_N + 8
FAST, ONE_ROW, GENERAL = 0.0, 1.0, 2.0
#: res[R_STATUS] of a one-call step whose input was not finite (nothing computed, nothing kept)
INVALID = -1.0
ROW_COLS = 5  # nx, ny, nz, b, signed distance
#: weights of the slack variables of the general projection's fallback stages (soft tilt, then
#: soft zones): the slack's cost relative to the demand's
TILT_SLACK_W = 100.0
ZONE_SLACK_W = 1000.0
#: room for the thrust ball's tangent cuts after the rows of a projection (qp.project's max_cuts)
QP_CUTS = 4


@njit
def _hypot(x: float, y: float) -> float:
    """sqrt(x^2 + y^2), the same to the last bit compiled and interpreted (numba's `math.hypot`
    is the C library's, CPython's its own correctly-rounded one: they differ in the last bit for
    ~0.6 % of arguments). No overflow concern at the law's magnitudes (metres, m/s^2)."""
    return math.sqrt(x * x + y * y)


class Workspace:
    """A law's packed parameters and zones (kinds: 0 barrier sphere (ox, oy, oz, radius,
    D = radius + margin, D^2), 1 barrier cylinder (cx, cy, radius, z centre, half height), 2
    barrier polygon prism (z centre, half height, edges, convex, offset of its edges)), and the
    rows and result arrays of its steps. `one_step`: the zones are in the paper's one_step mode,
    their rows computed by the caller (`offboard.control.zones.zone_row`)."""

    __slots__ = (
        "a4",
        "a5",
        "b4",
        "b5",
        "io",
        "la",
        "lb",
        "n_zones",
        "one_step",
        "qa",
        "qb",
        "res",
        "rows",
        "scratch",
        "ws",
    )

    def __init__(self, zones: Sequence[Zone], params: PositionParams) -> None:
        self.one_step = params.zone_mode != "barrier"
        self.n_zones = len(zones)
        la, lb = params._limit_a, params._limit_b
        head = [
            params._t_min,
            params._t_max,
            params._tan_tilt,
            params._cos_sector,
            params._sector,
            params.barrier_omega_rad_s,
            params._barrier_brake,
            params.barrier_omega_max_rad_s,
            params.zone_margin_m,
            float(len(la)),
            float(len(zones)),
            0.0,
        ]
        for a, b in zip(la, lb, strict=True):
            head += [a[0], a[1], a[2], b]
        head[W_ZONES] = float(len(head))
        zbuf: list[float] = []
        pbuf: list[float] = []
        poly0 = len(head) + ZONE_STRIDE * len(zones)
        margin = params.zone_margin_m
        for zone in zones:
            if self.one_step:
                row = [3.0]
            elif type(zone) is SphereZone:
                ox, oy, oz = zone.center_enu_m
                d = zone.radius_m + margin
                row = [0.0, ox, oy, oz, zone.radius_m, d, d * d]
            elif type(zone) is CylinderZone:
                cx, cy = zone.center_enu_m
                row = [1.0, cx, cy, zone.radius_m, 0.5 * (zone.z_min_m + zone.z_max_m)]
                row.append(0.5 * (zone.z_max_m - zone.z_min_m))
            elif type(zone) is PolygonZone:
                row = [2.0, 0.5 * (zone.z_min_m + zone.z_max_m), 0.5 * (zone.z_max_m - zone.z_min_m)]
                row += [float(len(zone._edges)), 1.0 if zone._lines else 0.0, float(poly0 + len(pbuf))]
                pbuf += polygon_buffer(zone)
            else:
                raise TypeError(f"not a zone: {zone!r}")
            zbuf += row + [0.0] * (ZONE_STRIDE - len(row))
        self.ws = np.array(head + zbuf + pbuf, dtype=np.float64)
        self.rows = np.zeros((max(len(zones), 1) + 4, ROW_COLS))
        #: `outer_step_kernel`'s results (O_N); `res`, the row results, is its head (a view)
        self.io = np.zeros(O_N)
        self.res = self.io[:R_N]
        #: the limit rows (minimum thrust, tilt facets) as the general projection takes them
        self.la = np.array(la, dtype=np.float64).reshape(-1, 3)
        self.lb = np.array(lb, dtype=np.float64)
        self._qp_alloc(self.rows.shape[0] + len(la))

    def _qp_alloc(self, n_rows: int) -> None:
        cap = n_rows + 2 + QP_CUTS  # the slack stages add a row each (the zones' stage has two)
        self.qa, self.qb = np.zeros((cap, 3)), np.zeros(cap)
        self.a4, self.b4 = np.zeros((cap, 4)), np.zeros(cap)
        self.a5, self.b5 = np.zeros((cap, 5)), np.zeros(cap)
        self.scratch = QPScratch(cap)

    def qp_rows(self, n_rows: int) -> tuple[np.ndarray, np.ndarray]:
        """The general projection's rows of this step: rows[:n_rows] (zones, other aircraft) then
        the limit rows, in arrays with room for the slack stages and the ball's cuts (`qa`,
        `qb`; `a4`, `b4`, `a5`, `b5` for the stages, `scratch` for the results)."""
        m = n_rows + self.la.shape[0]
        if self.qa.shape[0] < m + 2 + QP_CUTS:
            self._qp_alloc(2 * m)
        qa, qb = self.qa, self.qb
        qa[:n_rows] = self.rows[:n_rows, :3]
        qb[:n_rows] = self.rows[:n_rows, 3]
        qa[n_rows:m] = self.la
        qb[n_rows:m] = self.lb
        return qa, qb

    def room(self, n_rows: int) -> np.ndarray:
        """The rows array, grown to hold `n_rows` rows (other aircraft come and go)."""
        if self.rows.shape[0] < n_rows:
            self.rows = np.zeros((2 * n_rows, ROW_COLS))
        return self.rows


@njit
def slack_rows_kernel(
    a: np.ndarray, b: np.ndarray, n_rows: int, first: int, last: int, w: float, col: int,
    out_a: np.ndarray, out_b: np.ndarray,
) -> None:  # fmt: skip
    """The rows of a fallback stage of the general projection: rows a[:n_rows] (n columns) with
    one more variable, the slack s (column `col` = n of out_a): rows first..last soften to
    (a_i, w) / sqrt(1 + w^2) . (x, s) >= b_i / sqrt(1 + w^2), the others keep s out, and a last
    row s >= 0 (out row n_rows). w = 1 / the slack's weight."""
    n = a.shape[1]
    nrm = math.sqrt(1.0 + w * w)
    for i in range(n_rows):
        if first <= i <= last:
            for j in range(n):
                out_a[i, j] = a[i, j] / nrm
            out_a[i, col] = w / nrm
            out_b[i] = b[i] / nrm
        else:
            for j in range(n):
                out_a[i, j] = a[i, j]
            out_a[i, col] = 0.0
            out_b[i] = b[i]
    for j in range(col):
        out_a[n_rows, j] = 0.0
    out_a[n_rows, col] = 1.0
    out_b[n_rows] = 0.0


@njit
def constrain_kernel(
    ws: np.ndarray, rows: np.ndarray, res: np.ndarray, n_extra: int, px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    ux: float, uy: float, uz: float, dx: float, dy: float, dz: float,
) -> None:  # fmt: skip
    """Presaturation, rows and shortcuts of one outer step (module doc) at position p, velocity v,
    demand u* and known acceleration d. Zone rows go to rows[:n_zones] (unless one_step mode:
    the caller put them there), the caller's `n_extra` rows follow them; results in `res`."""
    g = GRAVITY_M_S2
    t_min, t_max = ws[W_TMIN], ws[W_TMAX]
    # 1. PX4-style presaturation: vertical first, then the horizontal part by the thrust left and
    # the tilt polygon
    tz = uz + g
    thrust_limited = tilt_limited = False
    if tz < t_min:
        tz = t_min
        thrust_limited = True
    elif tz > t_max:
        tz = t_max
        thrust_limited = True
    sx, sy, sz = ux, uy, tz - g
    lazy_c = ws[W_TAN] * ws[W_COS]  # inscribed-circle slope of the tilt polygon
    hxy2 = ux * ux + uy * uy
    ct = lazy_c * tz
    lt2 = t_max * t_max - tz * tz
    # inside the inscribed circle and the thrust ball (1e-9 relative margin): nothing to cut
    if not (hxy2 < ct * ct * (1.0 - 1e-9) and hxy2 < lt2 * (1.0 - 1e-9)):
        hxy = _hypot(ux, uy)
        lim_thrust = math.sqrt(lt2 if lt2 > 0.0 else 0.0)
        lim_tilt = ws[W_TAN] * tz
        if hxy > 0.0:
            # radial extent of the inscribed polygon in the direction of u_xy
            sector = ws[W_SECTOR]
            delta = abs((math.atan2(uy, ux) + 0.5 * sector) % sector - 0.5 * sector)
            lim_tilt *= ws[W_COS] / math.cos(delta)
        lim = lim_thrust if lim_thrust < lim_tilt else lim_tilt
        if hxy > lim:
            if lim_tilt <= lim_thrust:
                tilt_limited = True
            else:
                thrust_limited = True
            f = lim / hxy
            sx = ux * f
            sy = uy * f
    # 2. zone rows (n^T u >= b, unit n), the clearance, and the slack of u_sat in every row
    n_zones = int(ws[W_NZONE])
    z0 = int(ws[W_ZONES])
    omega0 = omega = ws[W_OMEGA0]
    w2 = omega * omega
    brake = ws[W_BRAKE]  # e * braking acceleration (0: constant omega)
    omega_max = ws[W_OMEGA_MAX]
    margin = ws[W_MARGIN]
    vv = vx * vx + vy * vy + vz * vz
    clearance = math.inf
    worst = 0.0  # smallest slack n^T u_sat - b over the rows, in row iworst
    iworst = -1
    for i in range(n_zones + n_extra):
        if i < n_zones:
            k = z0 + ZONE_STRIDE * i
            kind = ws[k]
            if kind == 0.0:  # barrier sphere, H = |r|^2 - D^2
                rx, ry, rz = px - ws[k + 1], py - ws[k + 2], pz - ws[k + 3]
                r2 = rx * rx + ry * ry + rz * rz
                dist = math.sqrt(r2)
                if dist > 1e-9:
                    inv = 1.0 / dist
                    nx, ny, nz = rx * inv, ry * inv, rz * inv
                    rv = rx * vx + ry * vy + rz * vz
                    if brake > 0.0:  # speed-aware rate: peak braking s w / e <= a_brake
                        sa = -rv * inv  # approach speed
                        omega = omega_max if sa * omega_max <= brake else brake / sa
                        if omega < omega0:
                            omega = omega0
                        w2 = omega * omega
                    b = -(vv + 2.0 * omega * rv + 0.5 * w2 * (r2 - ws[k + 6])) * inv
                else:  # at the centre: an infeasible row, the slack stage takes over
                    nx, ny, nz, b = 0.0, 0.0, 1.0, 1e9
                dd = dist - ws[k + 4]
            elif kind == 3.0:  # one_step mode: the caller's row
                nx, ny, nz, b, dd = rows[i, 0], rows[i, 1], rows[i, 2], rows[i, 3], rows[i, 4]
            else:  # barrier cylinder or polygon prism: exact signed distance (geometry._combine)
                if kind == 1.0:
                    rx, ry = px - ws[k + 1], py - ws[k + 2]
                    rho = math.sqrt(rx * rx + ry * ry)
                    if rho > 0.0:
                        gx, gy = rx / rho, ry / rho
                    else:
                        gx, gy = 1.0, 0.0
                    s_h = rho - ws[k + 3]
                    zc, hh = ws[k + 4], ws[k + 5]
                else:
                    s_h, gx, gy = polygon_sdf2_kernel(
                        ws, int(ws[k + 5]), int(ws[k + 3]), ws[k + 4] != 0.0, px, py
                    )
                    zc, hh = ws[k + 1], ws[k + 2]
                hz = abs(pz - zc) - hh
                sgn = 1.0 if pz >= zc else -1.0
                if s_h > 0.0 and hz > 0.0:
                    dd = _hypot(s_h, hz)
                    nx, ny, nz = s_h / dd * gx, s_h / dd * gy, hz / dd * sgn
                elif s_h >= hz:
                    dd = s_h
                    nx, ny, nz = gx, gy, 0.0
                else:
                    dd = hz
                    nx, ny, nz = 0.0, 0.0, sgn
                nv = nx * vx + ny * vy + nz * vz
                if brake > 0.0:
                    omega = omega_max if -nv * omega_max <= brake else -brake / nv
                    if omega < omega0:
                        omega = omega0
                    w2 = omega * omega
                b = -2.0 * omega * nv - w2 * (dd - margin)
            if dd < clearance:
                clearance = dd
        else:  # another aircraft's row (its gap is not a zone clearance)
            nx, ny, nz, b, dd = rows[i, 0], rows[i, 1], rows[i, 2], rows[i, 3], rows[i, 4]
        b -= nx * dx + ny * dy + nz * dz  # the known acceleration d acts on the vehicle too
        s = nx * sx + ny * sy + nz * sz - b
        if s < worst:
            worst = s
            iworst = i
        rows[i, 0], rows[i, 1], rows[i, 2], rows[i, 3], rows[i, 4] = nx, ny, nz, b, dd
    nzr = n_zones + n_extra
    res[R_SX], res[R_SY], res[R_SZ] = sx, sy, sz
    res[R_THRUST_LIM] = 1.0 if thrust_limited else 0.0
    res[R_TILT_LIM] = 1.0 if tilt_limited else 0.0
    res[R_CLEAR], res[R_WORST], res[R_IWORST], res[R_LAZY_C], res[R_NROWS] = (
        clearance, worst, float(iworst), lazy_c, float(nzr),
    )  # fmt: skip
    if worst >= -FEAS_TOL:
        # u_sat meets every zone row; presaturate made it meet the limit rows and the ball: it is
        # the projection (the QP would return it unchanged after one scan)
        res[R_STATUS] = FAST
        return
    # 3. one row violated most: the dual method's first step puts u on that row,
    # x = u_sat + t n (t = -slack / |n|^2 > 0, the multiplier). If x meets every other row and the
    # ball, it is the KKT point with that row alone active, so the general solver is skipped.
    n0, n1, n2 = rows[iworst, 0], rows[iworst, 1], rows[iworst, 2]
    t = -worst / (n0 * n0 + n1 * n1 + n2 * n2)
    x0, x1, x2 = sx + t * n0, sy + t * n1, sz + t * n2
    res[R_T], res[R_X0], res[R_X1], res[R_X2] = t, x0, x1, x2
    res[R_STATUS] = GENERAL
    for j in range(nzr):
        if j != iworst:
            if rows[j, 0] * x0 + rows[j, 1] * x1 + rows[j, 2] * x2 - rows[j, 3] < -FEAS_TOL:
                return
    tz = x2 + g
    rr = t_max * (1.0 + 1e-12)
    lim0 = W_LIMITS
    if x2 - ws[lim0 + 3] < -FEAS_TOL or x0 * x0 + x1 * x1 + tz * tz > rr * rr:
        return
    rhs = lazy_c * tz - FEAS_TOL
    if rhs < 0.0 or x0 * x0 + x1 * x1 > rhs * rhs:  # outside the inscribed circle
        for j in range(1, int(ws[W_NLIM])):
            k = lim0 + 4 * j
            if ws[k] * x0 + ws[k + 1] * x1 + ws[k + 2] * x2 - ws[k + 3] < -FEAS_TOL:
                return
    res[R_STATUS] = ONE_ROW


@warmer
def _warm_up_rows() -> None:
    """The fallback stages' row builder as `_constrain` calls it (`offboard.jit.warm_up`; the
    presaturation and the rows are warmed with the laws, `offboard.control.interface`)."""
    a = np.zeros((3, 3))
    b = np.zeros(3)
    slack_rows_kernel(a, b, 2, 1, 1, 1.0 / TILT_SLACK_W, 3, np.zeros((3, 4)), np.zeros(3))


@njit
def outer_step_kernel(
    ws: np.ndarray, rows: np.ndarray, io: np.ndarray, px: float, py: float, pz: float,
    vx: float, vy: float, vz: float, pdx: float, pdy: float, pdz: float,
    vdx: float, vdy: float, vdz: float, adx: float, ady: float, adz: float,
    yaw: float, k0: float, k1: float, hover: float,
) -> None:  # fmt: skip
    """The paper's law's whole step in one call when no traffic and no right-of-way offset are
    in it and the zones are barriers (`position.PositionLaw.step`'s usual step): u* of eq. 20
    (gains k0 = 2/h^2, k1 = 2/h) into io[O_U:O_U + 3], `constrain_kernel` into io[:R_N], and,
    when a shortcut settles the step (FAST or ONE_ROW), the attitude setpoint and the thrust
    (`settle_kernel`); GENERAL leaves the projection to the caller. A non-finite u* or yaw sets
    io[R_STATUS] to INVALID. The arithmetic of `position._position_step` and `_constrain`, in
    the same order."""
    ux = adx - k0 * (px - pdx) - k1 * (vx - vdx)
    uy = ady - k0 * (py - pdy) - k1 * (vy - vdy)
    uz = adz - k0 * (pz - pdz) - k1 * (vz - vdz)
    io[O_U], io[O_U + 1], io[O_U + 2] = ux, uy, uz
    if not (math.isfinite(ux) and math.isfinite(uy) and math.isfinite(uz) and math.isfinite(yaw)):
        io[R_STATUS] = INVALID
        return
    constrain_kernel(ws, rows, io, 0, px, py, pz, vx, vy, vz, ux, uy, uz, 0.0, 0.0, 0.0)
    settle_kernel(io, yaw, hover)


@njit
def settle_kernel(io: np.ndarray, yaw: float, hover: float) -> tuple[bool, float, float, float]:
    """When a shortcut settled the step (io[R_STATUS] FAST or ONE_ROW): the attitude setpoint of
    its command x into io[O_Q:O_Q + 4] and the thrust (hover * |x + g e3| / g) into
    io[O_THRUST]; returns (True, x). Otherwise nothing is written: (False, 0, 0, 0)."""
    status = io[R_STATUS]
    if status == FAST:
        x0, x1, x2 = io[R_SX], io[R_SY], io[R_SZ]
    elif status == ONE_ROW:
        x0, x1, x2 = io[R_X0], io[R_X1], io[R_X2]
    else:
        return False, 0.0, 0.0, 0.0
    g = GRAVITY_M_S2
    tx, ty, tz = x0, x1, x2 + g
    w, qx, qy, qz = attitude_from_thrust(tx, ty, tz, yaw)
    io[O_Q], io[O_Q + 1], io[O_Q + 2], io[O_Q + 3] = w, qx, qy, qz
    io[O_THRUST] = hover * math.sqrt(tx * tx + ty * ty + tz * tz) / g
    return True, x0, x1, x2
