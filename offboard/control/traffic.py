"""Other aircraft as moving no-fly spheres in the position law.

A track is another aircraft as the law sees it: its last reported position and velocity (ENU,
this vehicle's local frame, m and m/s) at `t_s` on this vehicle's clock, and the centre-to-centre
distance it must be kept from (`radius_m`: the required separation, plus the intruder's own
radius, plus the navigation margin). The law predicts it at constant velocity to the instant
its constraint is evaluated and grows the distance with the report's age (`growth_m_s`).

The row (docs/DESIGN.md sec. 3's sphere barrier, in relative coordinates): with r = p - o and
v_r = v - v_o, H = |r|^2 - D^2, H' = 2 r.v_r, H'' = 2|v_r|^2 + 2 r.(a - a_o); constant velocity
means a_o = 0. H'' + 2 w H' + w^2 H >= 0 is linear in this vehicle's acceleration a = u + d:

    n.(u + d) >= share * b,   n = r/|r|,   b = -(|v_r|^2 + 2 w r.v_r + w^2 H / 2) / |r|

so the barrier accounts for the closing speed (w is the zones' speed-aware rate, from the
closing speed). `share` is the part of the avoidance this vehicle takes: 1 for an aircraft that
does not avoid (ADS-B traffic, any vehicle not declared cooperative), 1/2 for a cooperative one
running this law, which applies the same row from its side (-n).(a_j) >= b/2: the two sum to
n.(a_i - a_j) >= b, the full barrier (the reciprocal rule of Wang, Ames and Egerstedt's safety
barrier certificates for multi-robot collision avoidance, 2017).

Deadlock. A symmetric encounter (two vehicles head-on on one line, an antipodal swap) is an
equilibrium of the projection: every row's normal lies along the line, so both vehicles brake
and stop facing each other. The rule that breaks it is the rules of the air's: **each yields to
its right**. While the reference closes on an aircraft with a predicted miss distance below the
required one (plus `yield_buffer_m`), the reference moves to the right of the line of sight by
what lacks (`yield_offset`, from `yield_lead_s` before the closest approach to 1 s after). Two
vehicles head-on then both move right and pass left side to left side; they never yield the
same way in the world frame; an overtaking vehicle passes to the right of the one it overtakes,
which moves to its own right (the other way). The offset moves only the reference the
projection tracks, never a row: the barrier keeps its guarantee whatever it does.

Smoothing. The offset as computed jumps: every report of another aircraft restarts its
constant-velocity prediction (at 10 Hz, by up to 0.6 m in a four-vehicle crowd), and a track
entering or leaving the horizon adds or removes its whole share. The law tracks its reference
stiffly, so a 0.6 m step is a saturated tilt command; in a crowd each vehicle's swerve moves the
others' offsets and the fleet fell into a limit cycle at the tilt limit (encounter seed 136:
5.9 m/s on a 1.3 m/s mission, the disturbance observer fooled by the attitude lag, and a loss of
separation). So the reference follows the offset through a critically damped second-order
filter (`smooth_yield`, time constant `yield_smooth_s`, its target capped at `yield_max_m`),
with the filter's velocity, acceleration and jerk fed forward: a continuous reference whose
acceleration steps by at most what a target step over the time constant squared gives.

Compiled (`offboard.jit`): a law's whole traffic step is one call, `traffic_rows_kernel`, on
the tracks packed once per set of records (`PackedTraffic`): the prediction
(`predict_rows_kernel`), the right-of-way offset (`yield_offset_kernel`) and the rows
(`sphere_rows_kernel`); `predict_rows`, `yield_offset` and `moving_sphere_row` are the same
kernels on records. Pure functions of (tracks, state, time): no clocks, no I/O.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from offboard.control.rows import _hypot
from offboard.errors import ConfigError
from offboard.jit import njit

Vec3 = tuple[float, float, float]

#: one predicted row input: (label, ox, oy, oz, vox, voy, voz, D, share)
TrafficRow = tuple[str, float, float, float, float, float, float, float, float]


@dataclass(frozen=True, slots=True)
class TrafficTrack:
    """Another aircraft at its last report (see the module docstring). `label` names its row
    in the law's active set ("traffic:<source>:<id>")."""

    label: str
    p_enu_m: Vec3
    v_enu_m_s: Vec3
    t_s: float
    radius_m: float
    share: float = 1.0
    growth_m_s: float = 0.0


@dataclass(frozen=True)
class TrafficParams:
    """How the law keeps clear of other aircraft.

    separation_m: required centre-to-centre distance between two vehicles, m.
    margin_m: added to it for the navigation error of both estimates (each vehicle flies on its
        own autopilot's estimate and sees the other's), m.
    growth_m_s: the required distance grows by this per second of a report's age (the
        constant-velocity prediction's uncertainty), m/s.
    timeout_s: a track not refreshed for this long is dropped (with a log line), s.
    horizon_s: only aircraft that could close the gap within this time get a row, s.
    right_of_way: yield to the right (the reference moves aside, `yield_offset`); False: the
        rows alone (a symmetric encounter then deadlocks).
    yield_buffer_m: the reference passes at the required distance plus this, m.
    yield_lead_s: the reference is fully aside from this long before the closest approach, s.
    yield_smooth_s: time constant of the critically damped filter the reference follows the
        offset through (`smooth_yield`), s; 0 applies the offset as computed.
    yield_max_m: the offset's target is capped at this length (several aircraft's offsets
        add), m.
    reciprocal: share the avoidance with cooperative vehicles (1/2 each) instead of taking all
        of it."""

    separation_m: float = 3.0
    margin_m: float = 2.0
    growth_m_s: float = 0.5
    timeout_s: float = 3.0
    horizon_s: float = 6.0
    right_of_way: bool = True
    yield_buffer_m: float = 1.0
    yield_lead_s: float = 4.0
    yield_smooth_s: float = 1.0
    yield_max_m: float = 6.0
    reciprocal: bool = True

    def __post_init__(self) -> None:
        for name, unit, lo in (
            ("separation_m", "m", 0.0),
            ("margin_m", "m", 0.0),
            ("growth_m_s", "m/s", 0.0),
            ("timeout_s", "s", 1e-3),
            ("horizon_s", "s", 1e-3),
            ("yield_buffer_m", "m", 0.0),
            ("yield_lead_s", "s", 1e-3),
            ("yield_smooth_s", "s", 0.0),
            ("yield_max_m", "m", 0.0),
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < lo:
                raise ConfigError(
                    f"traffic.{name}",
                    f"{v!r} is not a number >= {lo:g}",
                    f"give {unit} as a number >= {lo:g}",
                )
        if not isinstance(self.reciprocal, bool):
            raise ConfigError(
                "traffic.reciprocal", f"{self.reciprocal!r} is not true or false", "give true or false"
            )


#: a packed track's columns (`PackedTraffic.tracks`): position and velocity (ENU, m, m/s), the
#: report's time (s), the required distance (m), its growth (m/s) and the share
T_P, T_V, T_T, T_R, T_G, T_S = 0, 3, 6, 7, 8, 9
TRACK_COLS = 10
#: a predicted track's columns (`PackedTraffic.pred`, `predict_rows_kernel`): its position and
#: velocity at the instant (ENU), the distance D it must be kept from (m) and the share
PRED_COLS = 8


class PackedTraffic:
    """Tracks as the compiled row kernel reads them (`traffic_rows_kernel`): one float64 row per
    track (`TRACK_COLS`), their labels, and room for the predictions (`pred`, `PRED_COLS` per
    track) and for which tracks those are (`keep`). Built once per `set_traffic`, only when the
    tracks are other records than the last ones (`same_tracks`); a law's steps fill `pred`."""

    __slots__ = ("keep", "labels", "n", "pred", "source", "tracks")

    def __init__(self, tracks: Sequence[TrafficTrack]) -> None:
        n = len(tracks)
        self.n = n
        self.source = tuple(tracks)
        self.labels = tuple(t.label for t in tracks)
        flat: list[float] = []
        for t in tracks:
            flat += t.p_enu_m
            flat += t.v_enu_m_s
            flat += (t.t_s, t.radius_m, t.growth_m_s, t.share)
        self.tracks = np.array(flat, dtype=np.float64).reshape(n, TRACK_COLS)
        self.pred = np.zeros((n, PRED_COLS))
        self.keep = np.zeros(n, dtype=np.int64)

    def __len__(self) -> int:
        return self.n

    def same_tracks(self, tracks: Sequence[TrafficTrack]) -> bool:
        """Whether `tracks` are the very records packed here, in the same order (a daemon's
        picture hands the same records over at every sample until the next report)."""
        src = self.source
        return len(tracks) == len(src) and all(a is b for a, b in zip(tracks, src, strict=True))

    def kept_labels(self, m: int) -> tuple[str, ...]:
        """The labels of the `m` tracks the last prediction kept, in its order."""
        if m == self.n:
            return self.labels  # all of them, in order
        labels = self.labels
        return tuple(labels[i] for i in self.keep[:m].tolist())

    def rows(self, m: int) -> tuple[TrafficRow, ...]:
        """The last prediction's `m` rows as `TrafficRow` tuples (label first)."""
        pred = self.pred[:m].tolist()
        return tuple((label, *row) for label, row in zip(self.kept_labels(m), pred, strict=True))


def repack(packed: PackedTraffic, tracks: Sequence[TrafficTrack]) -> PackedTraffic:
    """`packed` if it holds these very tracks, else the tracks packed anew."""
    return packed if packed.same_tracks(tracks) else PackedTraffic(tracks)


#: a law's traffic configuration (`traffic_config`): horizon (s), right of way (1/0), yield
#: buffer (m), yield lead (s), the barrier rate, the speed-aware brake and the rate's cap
C_HORIZON, C_ROW, C_BUFFER, C_LEAD, C_OMEGA, C_BRAKE, C_OMEGA_MAX = range(7)


def traffic_config(tp: TrafficParams, omega: float, brake: float, omega_max: float) -> np.ndarray:
    """The numbers `traffic_rows_kernel` reads: `tp`'s and the position law's barrier rate
    `omega`, speed-aware `brake` and `omega_max` (`moving_sphere_row`)."""
    return np.array(
        [
            tp.horizon_s,
            1.0 if tp.right_of_way else 0.0,
            tp.yield_buffer_m,
            tp.yield_lead_s,
            omega,
            brake,
            omega_max,
        ],
        dtype=np.float64,
    )


@njit
def predict_rows_kernel(
    tr: np.ndarray, n: int, t_s: float, px: float, py: float, pz: float, vx: float, vy: float,
    vz: float, horizon_s: float, pred: np.ndarray, keep: np.ndarray,
) -> int:  # fmt: skip
    """`predict_rows` on packed tracks `tr[:n]` (`PackedTraffic`): the kept tracks' predictions
    into `pred[:m]` (`PRED_COLS`), their indices into `keep[:m]`; returns m."""
    m = 0
    for i in range(n):
        age = t_s - tr[i, T_T]
        if age < 0.0:
            age = 0.0
        wx, wy, wz = tr[i, T_V], tr[i, T_V + 1], tr[i, T_V + 2]
        ox = tr[i, T_P] + wx * age
        oy = tr[i, T_P + 1] + wy * age
        oz = tr[i, T_P + 2] + wz * age
        D = tr[i, T_R] + tr[i, T_G] * age
        rx, ry, rz = px - ox, py - oy, pz - oz
        dist = math.sqrt(rx * rx + ry * ry + rz * rz)
        if dist > 1e-9:
            closing = -(rx * (vx - wx) + ry * (vy - wy) + rz * (vz - wz)) / dist
        else:
            closing = 0.0
        if dist - D > (closing if closing > 1.0 else 1.0) * horizon_s + 2.0:
            continue
        pred[m, 0] = ox
        pred[m, 1] = oy
        pred[m, 2] = oz
        pred[m, 3] = wx
        pred[m, 4] = wy
        pred[m, 5] = wz
        pred[m, 6] = D
        pred[m, 7] = tr[i, T_S]
        keep[m] = i
        m += 1
    return m


def predict_rows(
    tracks: Sequence[TrafficTrack], t_s: float, p: Vec3, v: Vec3, horizon_s: float
) -> tuple[TrafficRow, ...]:
    """The tracks predicted to `t_s` (constant velocity, distance grown with the age), keeping
    those that could reach the required distance within `horizon_s` at the current closing
    speed (plus 2 s at 1 m/s for slow closures): (label, o, v_o, D, share) each. The law runs
    `predict_rows_kernel` on its `PackedTraffic`; this is the same on records."""
    pk = PackedTraffic(tracks)
    f = float
    m = predict_rows_kernel(
        pk.tracks, pk.n, f(t_s), f(p[0]), f(p[1]), f(p[2]), f(v[0]), f(v[1]), f(v[2]), f(horizon_s),
        pk.pred, pk.keep,
    )  # fmt: skip
    return pk.rows(m)


@njit
def yield_offset_kernel(
    pred: np.ndarray, m: int, px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    buffer_m: float, lead_s: float,
) -> tuple[float, float]:  # fmt: skip
    """`yield_offset` on the predicted rows `pred[:m]` (`PRED_COLS`), the reference at
    (px, py, pz) moving at (vx, vy, vz)."""
    ox = oy = 0.0
    for j in range(m):
        qx, qy, qz = pred[j, 0], pred[j, 1], pred[j, 2]
        wx, wy, wz = pred[j, 3], pred[j, 4], pred[j, 5]
        D = pred[j, 6]
        rx, ry, rz = qx - px, qy - py, qz - pz  # line of sight, the reference -> the other
        ux, uy, uz = vx - wx, vy - wy, vz - wz  # the reference's velocity relative to the other
        uu = ux * ux + uy * uy + uz * uz
        if uu < 1e-6:
            continue  # no relative motion: nothing to pass
        t_cpa = (rx * ux + ry * uy + rz * uz) / uu
        if t_cpa <= -1.0:
            continue  # passed more than 1 s ago
        mx, my, mz = rx - ux * t_cpa, ry - uy * t_cpa, rz - uz * t_cpa
        miss = math.sqrt(mx * mx + my * my + mz * mz)
        lack = D + buffer_m - miss
        if lack <= 0.0:
            continue
        if t_cpa > lead_s:
            near = 1.0 - (t_cpa - lead_s) / lead_s
            if not near > 0.0:
                near = 0.0
        elif t_cpa < 0.0:
            near = 1.0 + t_cpa
        else:
            near = 1.0
        h = _hypot(rx, ry)
        if h < 1e-9 or near <= 0.0:
            # straight above or below: sideways along the relative velocity's right instead
            h = _hypot(ux, uy)
            if h < 1e-9 or near <= 0.0:
                continue
            rx, ry = ux, uy
        k = lack * near / h
        ox += ry * k  # right of (rx, ry) in ENU: (ry, -rx)
        oy -= rx * k
    return ox, oy


def _pack_rows(rows: Sequence[TrafficRow]) -> np.ndarray:
    """`TrafficRow` records as `PRED_COLS` rows (the label dropped)."""
    return np.array([r[1:] for r in rows], dtype=np.float64).reshape(len(rows), PRED_COLS)


def yield_offset(
    rows: Sequence[TrafficRow], p_ref: Vec3, v_ref: Vec3, buffer_m: float, lead_s: float
) -> tuple[float, float]:
    """The right-of-way offset of the reference (ENU x, y, m). For each aircraft the reference
    (where this vehicle is meant to be, moving as it is meant to move) closes on at constant
    velocity with a miss distance below D + `buffer_m`, the reference moves to the right of the
    horizontal line of sight by what lacks (D + buffer - miss), in full from `lead_s` before the
    closest approach until 1 s after it (ramped over `lead_s` before and 1 s after). Computed on
    the reference, not on the vehicle, so that yielding does not feed back into it. Zero when
    nothing conflicts. (The law runs `yield_offset_kernel` on its predictions.)"""
    f = float
    p, v = p_ref, v_ref
    ox, oy = yield_offset_kernel(
        _pack_rows(rows), len(rows), f(p[0]), f(p[1]), f(p[2]), f(v[0]), f(v[1]), f(v[2]), f(buffer_m),
        f(lead_s),
    )  # fmt: skip
    return float(ox), float(oy)


#: `smooth_yield`'s state: offset x, y (m); its velocity (m/s), acceleration (m/s^2) and jerk
#: (m/s^3) in x, y; the time of the last update (s, NaN before the first)
Y_OX, Y_VX, Y_AX, Y_JX, Y_T = 0, 2, 4, 6, 8
YIELD_STATE_N = 9
#: a gap between updates longer than this counts as this long (s)
_YIELD_DT_MAX_S = 0.25


def new_yield_state() -> np.ndarray:
    """A `smooth_yield` state at rest: no offset, no update yet."""
    s = np.zeros(YIELD_STATE_N)
    s[Y_T] = math.nan
    return s


@njit
def smooth_yield(s: np.ndarray, t_s: float, tx: float, ty: float, tau_s: float, cap_m: float) -> bool:
    """Move the reference's right-of-way offset toward (tx, ty) (ENU, m; capped at `cap_m`) over
    the time since the last call, through a critically damped second-order filter of time
    constant `tau_s` solved exactly for a target held over the interval (stable at any step),
    and leave in `s` the offset and its velocity, acceleration and jerk (the reference's feed
    forward). `tau_s` <= 0: the offset is the target (no derivatives). Returns whether any
    offset is in force (False: the reference is the mission's)."""
    n = math.sqrt(tx * tx + ty * ty)
    if n > cap_m:
        k = cap_m / n if n > 0.0 else 0.0
        tx *= k
        ty *= k
    t0 = s[Y_T]
    dt = t_s - t0 if t0 == t0 else 0.0
    if dt < 0.0:
        dt = 0.0
    elif dt > _YIELD_DT_MAX_S:
        dt = _YIELD_DT_MAX_S
    s[Y_T] = t_s
    if tau_s <= 0.0:
        s[Y_OX], s[Y_OX + 1] = tx, ty
        for i in range(Y_VX, Y_T):
            s[i] = 0.0
        return tx != 0.0 or ty != 0.0
    if (
        tx == 0.0
        and ty == 0.0
        and s[Y_OX] == 0.0
        and s[Y_OX + 1] == 0.0
        and s[Y_VX] == 0.0
        and s[Y_VX + 1] == 0.0
    ):
        return False
    w = 1.0 / tau_s
    f = math.exp(-w * dt)
    active = False
    for i, tgt in ((0, tx), (1, ty)):
        e0 = s[Y_OX + i] - tgt
        v0 = s[Y_VX + i]
        c = v0 + w * e0
        e = (e0 + c * dt) * f
        v = (v0 - w * c * dt) * f
        if abs(e) < 1e-6 and abs(v) < 1e-6 and tgt == 0.0:
            e = v = 0.0  # settled at no offset: the reference is the mission's again
        a = -w * w * e - 2.0 * w * v
        s[Y_OX + i] = tgt + e
        s[Y_VX + i] = v
        s[Y_AX + i] = a
        s[Y_JX + i] = -w * w * v - 2.0 * w * a
        if s[Y_OX + i] != 0.0 or v != 0.0:
            active = True
    return active


def yield_at_rest(s: np.ndarray) -> bool:
    """Whether a `smooth_yield` state holds no offset and no motion (the reference is the
    mission's)."""
    o = s.tolist()
    return bool(o[Y_OX] == 0.0 and o[Y_OX + 1] == 0.0 and o[Y_VX] == 0.0 and o[Y_VX + 1] == 0.0)


@njit
def sphere_rows_kernel(
    pred: np.ndarray, m: int, px: float, py: float, pz: float, vx: float, vy: float, vz: float,
    omega: float, brake: float, omega_max: float, rows: np.ndarray, row0: int,
) -> None:  # fmt: skip
    """The moving-sphere rows of the predicted tracks `pred[:m]` into `rows[row0:row0 + m]`
    (nx, ny, nz, b, gap_m each: `moving_sphere_row`), this vehicle at (px, py, pz) moving at
    (vx, vy, vz)."""
    for j in range(m):
        k = row0 + j
        D = pred[j, 6]
        rx, ry, rz = px - pred[j, 0], py - pred[j, 1], pz - pred[j, 2]
        ux, uy, uz = vx - pred[j, 3], vy - pred[j, 4], vz - pred[j, 5]
        r2 = rx * rx + ry * ry + rz * rz
        dist = math.sqrt(r2)
        if dist <= 1e-9:
            rows[k, 0] = 0.0
            rows[k, 1] = 0.0
            rows[k, 2] = 1.0
            rows[k, 3] = 1e9
            rows[k, 4] = -D
            continue
        rv = rx * ux + ry * uy + rz * uz
        w = omega
        if brake > 0.0:
            sa = -rv / dist
            w = omega_max if sa * omega_max <= brake else brake / sa
            if omega > w:
                w = omega
        b = -(ux * ux + uy * uy + uz * uz + 2.0 * w * rv + 0.5 * w * w * (r2 - D * D)) / dist
        rows[k, 0] = rx / dist
        rows[k, 1] = ry / dist
        rows[k, 2] = rz / dist
        rows[k, 3] = pred[j, 7] * b
        rows[k, 4] = dist - D


@njit
def traffic_rows_kernel(
    tr: np.ndarray, n: int, cfg: np.ndarray, t_s: float, x: np.ndarray, x0: int, pred: np.ndarray,
    keep: np.ndarray, rows: np.ndarray, row0: int, out: np.ndarray,
) -> int:  # fmt: skip
    """A law's whole traffic step in one call: the packed tracks `tr[:n]` predicted to `t_s`
    (`predict_rows_kernel`, into `pred` and `keep`), the right-of-way offset of the reference
    into out[0:2] (`yield_offset_kernel`; 0 with the rule off or nothing near) and the kept
    tracks' rows into `rows[row0:]` (`sphere_rows_kernel`). x[x0:x0 + 6] is the position and
    velocity the rows are for, x[x0 + 9:x0 + 15] the reference's (the offset-free law's memory
    holds them so); `cfg` is `traffic_config`'s. Returns how many tracks were kept."""
    px, py, pz, vx, vy, vz = x[x0], x[x0 + 1], x[x0 + 2], x[x0 + 3], x[x0 + 4], x[x0 + 5]
    m = predict_rows_kernel(tr, n, t_s, px, py, pz, vx, vy, vz, cfg[C_HORIZON], pred, keep)
    yx = yy = 0.0
    if m and cfg[C_ROW] != 0.0:
        yx, yy = yield_offset_kernel(
            pred, m, x[x0 + 9], x[x0 + 10], x[x0 + 11], x[x0 + 12], x[x0 + 13], x[x0 + 14],
            cfg[C_BUFFER], cfg[C_LEAD],
        )  # fmt: skip
    sphere_rows_kernel(
        pred, m, px, py, pz, vx, vy, vz, cfg[C_OMEGA], cfg[C_BRAKE], cfg[C_OMEGA_MAX], rows, row0
    )
    out[0] = yx
    out[1] = yy
    return m


def moving_sphere_row(
    row: TrafficRow,
    p: Vec3,
    v: Vec3,
    omega: float,
    brake: float = 0.0,
    omega_max: float = 4.0,
) -> tuple[float, float, float, float, float]:
    """(nx, ny, nz, b, gap_m) of one predicted track: n.a >= b on this vehicle's acceleration a
    (the module docstring's row, its share applied), and the current gap |r| - D. `brake` > 0:
    the zones' speed-aware rate (w = clamp(brake / closing speed, omega, omega_max); `brake` is
    e times the braking acceleration, as `PositionParams._barrier_brake`). The law runs
    `sphere_rows_kernel` on its predictions (inside `traffic_rows_kernel`); this is the same on
    one record."""
    out = np.zeros((1, 5))
    f = float
    sphere_rows_kernel(
        _pack_rows((row,)), 1, f(p[0]), f(p[1]), f(p[2]), f(v[0]), f(v[1]), f(v[2]), f(omega), f(brake),
        f(omega_max), out, 0,
    )  # fmt: skip
    nx, ny, nz, b, gap = out[0].tolist()
    return nx, ny, nz, b, gap


__all__ = [
    "PRED_COLS",
    "TRACK_COLS",
    "YIELD_STATE_N",
    "PackedTraffic",
    "TrafficParams",
    "TrafficRow",
    "TrafficTrack",
    "moving_sphere_row",
    "new_yield_state",
    "predict_rows",
    "predict_rows_kernel",
    "repack",
    "smooth_yield",
    "sphere_rows_kernel",
    "traffic_config",
    "traffic_rows_kernel",
    "yield_at_rest",
    "yield_offset",
    "yield_offset_kernel",
]
