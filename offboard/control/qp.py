"""Exact Euclidean projection onto a polyhedron (plus an optional ball), by the dual active-set
method of Goldfarb and Idnani (1983), for a handful of variables; its loops compiled
(`offboard.control.qp_kernels`), the adapters and the rare ends of the ball here.

Problem: min 1/2 |x - x0|^2  s.t.  a_i^T x >= b_i (i = 0..m-1)  [and |x[:3] + c| <= R].

This is the paper's KKT solution of eq. 17-20 generalised to several simultaneously active
constraints: the unconstrained optimum x0 is moved onto the active constraints with the exact
multipliers (the paper's c = sum of lambda_i a_i). The dual method starts from x0, repeatedly adds
the most violated constraint and drops constraints whose multiplier would turn negative, so it
ends at the unique KKT point in finitely many steps, or proves the constraints infeasible (the
new constraint's normal lies in the span of the active ones with no multiplier to decrease).

The optional ball |x[:3] + c| <= R (collective thrust limit, x[:3] = u, c = (0, 0, g)) is
enforced by tangent cuts added lazily: while the solution leaves the ball, the tangent
half-space at the radial point is appended and the dual method continues (any violated valid
inequality may be added); one cut is exact when the ball is the only active constraint. If the
solution still leaves the ball after `max_cuts` cuts, the exact KKT point is found by a 1-D
search on the ball's multiplier (`_ball_search`, rare: thrust saturation plus zones).

Rows are expected with unit-norm a_i (multipliers are then in the units of x per unit of
constraint violation); the solver does not normalise them.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from offboard.control.qp_kernels import (
    S_ITER,
    S_M,
    S_Q,
    S_STATUS,
    S_X,
    ST_BALL_OUT,
    ST_CUT_ACTIVE,
    ST_INFEASIBLE,
    _bs_scale,
    _p3_kernel,
    _pn_kernel,
    _polish_kernel,
)
from offboard.frames import Vec3
from offboard.jit import warmer


class QPResult(NamedTuple):
    """`x`: the projection; `active`: indices of the active rows (cuts of the ball get indices
    m, m+1, ...); `multipliers`: lambda >= 0 of the active rows, same order; `feasible`: False
    when the rows contradict each other (then `x` is the last dual iterate, not feasible);
    `iterations`: constraint additions made; `ball_scaled`: the result was scaled onto the ball
    (exact_ball=False, or, radially, when the rows do not meet the ball)."""

    x: tuple[float, ...]
    active: tuple[int, ...]
    multipliers: tuple[float, ...]
    feasible: bool
    iterations: int
    ball_scaled: bool = False


def project(
    x0: Sequence[float],
    rows_a: Sequence[Sequence[float]],
    rows_b: Sequence[float],
    ball_c: Sequence[float] | None = None,
    ball_r: float = math.inf,
    max_cuts: int = 4,
    max_iter: int = 60,
    exact_ball: bool = True,
    lazy_cone: tuple[int, float, float] | None = None,
) -> QPResult:
    """Project x0 onto {x : a_i^T x >= b_i} (and the ball |x[:3] + ball_c| <= ball_r).

    With `exact_ball=False` a solution still outside the ball after `max_cuts` cuts is brought
    onto it by shortening the first two components of x + c only (vertical priority, as PX4;
    `ball_scaled=True`) instead of the exact multiplier search: bounded time for the fallback
    stages of the position law, and the minimum-thrust row (on the third component) is kept.

    `lazy_cone = (k, c, gz)` (3 variables only) says rows k.. are facets of a polygonal cone
    |(x0, x1)| <= c' (x2 + gz) whose inscribed circle has c' >= c: they are scanned only when
    all other rows hold and (x0, x1) is outside the circle |(x0, x1)| <= c (x2 + gz), in which
    case every facet holds. The dual method may add any violated row, so this is exact.

    Three variables (the outer loop's case) go to `project3`, an unrolled version of the same
    dual method; other sizes to the general loop below."""
    n = len(x0)
    if n == 3:
        if lazy_cone is None:
            k, lc, lg = len(rows_a), 0.0, 0.0
        else:
            k, lc, lg = lazy_cone
        return project3(
            float(x0[0]),
            float(x0[1]),
            float(x0[2]),
            list(rows_a),
            list(rows_b),
            k,
            lc,
            lg,
            ball_c,
            ball_r,
            max_cuts,
            max_iter,
            exact_ball,
        )
    return _project_n(x0, rows_a, rows_b, ball_c, ball_r, max_cuts, max_iter, exact_ball)


_new_result = tuple.__new__


def project3(
    x: float,
    y: float,
    z: float,
    A: list[Sequence[float]],
    B: list[float],
    k: int,
    lazy_c: float,
    lazy_g: float,
    ball_c: Sequence[float] | None,
    ball_r: float,
    max_cuts: int = 4,
    max_iter: int = 60,
    exact_ball: bool = True,
) -> QPResult:
    """`project` for 3 variables (the outer loop's hot path): the same Goldfarb-Idnani dual
    active-set method, with the active set of at most 3 rows solved in closed form (1 row:
    scalar; 2 rows: 2x2 normal equations; 3 rows: the inverse by cross products, primal
    direction 0), compiled (`_p3_kernel`). `A`, `B` are lists owned by the caller that the
    ball's tangent cuts are appended to (rows len(A) on entry and after); rows k..len(A)-1 on
    entry are lazy cone facets (see `project`; k = len(A) for none). `project3_arrays` is the
    same on arrays the caller keeps (the position law's path)."""
    m0 = len(A)
    cap = m0 + max_cuts + 1
    Aa = np.empty((cap, 3))
    Ba = np.empty(cap)
    if m0:
        Aa[:m0] = A
        Ba[:m0] = B
    res, m = project3_arrays(
        x, y, z, Aa, Ba, m0, k, lazy_c, lazy_g, ball_c, ball_r, max_cuts, max_iter, exact_ball
    )
    for i in range(m0, m):  # the cuts, appended to the caller's rows as documented
        A.append(tuple(Aa[i].tolist()))
        B.append(float(Ba[i]))
    return res


class QPScratch:
    """The compiled loops' output arrays, kept by a caller that projects at every step."""

    __slots__ = ("act", "lam", "out")

    def __init__(self, cap: int) -> None:
        self.act = np.empty(cap + 1, np.int64)
        self.lam = np.empty(cap + 1)
        self.out = np.empty(S_X + 3)


def project3_arrays(
    x: float,
    y: float,
    z: float,
    Aa: np.ndarray,
    Ba: np.ndarray,
    m0: int,
    k: int,
    lazy_c: float,
    lazy_g: float,
    ball_c: Sequence[float] | None,
    ball_r: float,
    max_cuts: int = 4,
    max_iter: int = 60,
    exact_ball: bool = True,
    scratch: QPScratch | None = None,
) -> tuple[QPResult, int]:
    """`project3` on rows Aa[:m0] (3 columns), Ba[:m0], with room for `max_cuts` more (the ball's
    tangent cuts are written there); returns the result and the number of rows with the cuts.
    The rare ends stay in Python: the exact ball search when the cuts have not converged, the
    polish of a final cut onto the sphere, the vertical-priority scaling (exact_ball=False)."""
    use_ball = ball_c is not None and ball_r < math.inf
    if use_ball:
        bcx, bcy, bcz = float(ball_c[0]), float(ball_c[1]), float(ball_c[2])  # type: ignore[index]
    else:
        bcx = bcy = bcz = 0.0
    sc = scratch if scratch is not None else QPScratch(Aa.shape[0])
    act, lam, out = sc.act, sc.lam, sc.out
    x0, y0, z0 = float(x), float(y), float(z)
    f = float
    _p3_kernel(
        x0, y0, z0, Aa, Ba, int(m0), int(k), f(lazy_c), f(lazy_g), use_ball, bcx, bcy, bcz, f(ball_r),
        int(max_cuts) if use_ball else 0, int(max_iter), act, lam, out,
    )  # fmt: skip
    o = out.tolist()
    status, iterations, q, m = int(o[S_STATUS]), int(o[S_ITER]), int(o[S_Q]), int(o[S_M])
    xs: Vec3 = (o[S_X], o[S_X + 1], o[S_X + 2])
    active = tuple(act[:q].tolist())
    lams = lam[:q].tolist()
    if status == ST_INFEASIBLE:
        return _new_result(QPResult, (xs, active, tuple(lams), False, iterations, False)), m
    if status == ST_BALL_OUT:
        if exact_ball:
            # ball_c is not None here (use_ball)
            rs = _ball_search((x0, y0, z0), Aa[:m0].tolist(), Ba[:m0].tolist(), ball_c, ball_r, max_iter)  # type: ignore[arg-type]
            return rs, m
        vx, vy, vz = _vertical_priority(xs[0], xs[1], xs[2], bcx, bcy, bcz, ball_r)
        lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
        return _new_result(QPResult, ((vx, vy, vz), active, lam_out, True, iterations, True)), m
    if status == ST_CUT_ACTIVE:  # a tangent cut is active: put the point on the sphere itself
        xs = _polish_on_ball((x0, y0, z0), xs, Aa, Ba, act, q, m0, (bcx, bcy, bcz), float(ball_r), out)
    lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
    return _new_result(QPResult, (xs, active, lam_out, True, iterations, False)), m


def _polish_on_ball(
    x0: Vec3,
    x: Vec3,
    A: np.ndarray,
    B: np.ndarray,
    active: np.ndarray,
    q: int,
    m0: int,
    c: Vec3,
    r: float,
    out: np.ndarray,
) -> Vec3:
    """The exact projection for the final active set when a ball cut is in it.

    Tangent cuts are an outer approximation: the dual loop stops once x is within
    r*(1 + 1e-12) of the sphere, but near tangency that violation (~1e-12) leaves x up to
    ~sqrt(violation * r) (1e-7) away along the sphere. With the active linear rows L (rows
    active[:q] below m0) as equalities, the exact point is the projection of x0 onto {L} ∩
    sphere: the sphere point along x0 + c (no row), the nearest point of the circle plane ∩
    sphere (one row), or the nearer of the two points line ∩ sphere (two rows). It replaces x
    only when it satisfies every original row and lies within 1e-6 of x (the same active set,
    refined); otherwise x is kept. Compiled (`_polish_kernel`); `out` is 3 floats of scratch."""
    _polish_kernel(
        x0[0], x0[1], x0[2], x[0], x[1], x[2], A, B, active, q, m0, c[0], c[1], c[2], r, out
    )  # fmt: skip
    o = out.tolist()
    return (o[0], o[1], o[2])


def _vertical_priority(
    x: float, y: float, z: float, cx: float, cy: float, cz: float, r: float
) -> tuple[float, float, float]:
    """(x, y, z) brought onto the ball |(x, y, z) + c| <= r by PX4's vertical priority: the
    third component of x + c kept (at most r), the first two shortened (exact_ball=False)."""
    tx, ty, tz = x + cx, y + cy, z + cz
    tz = min(tz, r)
    hxy = math.hypot(tx, ty)
    f = math.sqrt(max(r * r - tz * tz, 0.0)) / hxy if hxy > 0.0 else 0.0
    return tx * f - cx, ty * f - cy, tz - cz


def _project_n(
    x0: Sequence[float],
    rows_a: Sequence[Sequence[float]],
    rows_b: Sequence[float],
    ball_c: Sequence[float] | None,
    ball_r: float,
    max_cuts: int,
    max_iter: int,
    exact_ball: bool,
) -> QPResult:
    """`project` for any number of variables (the fallback stages use 4 and 5)."""
    n = len(x0)
    m0 = len(rows_a)
    cap = m0 + max_cuts + 1
    Aa = np.empty((cap, n))
    Ba = np.empty(cap)
    if m0:
        Aa[:m0] = rows_a
        Ba[:m0] = rows_b
    return project_arrays(x0, Aa, Ba, m0, ball_c, ball_r, max_cuts, max_iter, exact_ball)


def project_arrays(
    x0: Sequence[float],
    Aa: np.ndarray,
    Ba: np.ndarray,
    m0: int,
    ball_c: Sequence[float] | None,
    ball_r: float,
    max_cuts: int = 4,
    max_iter: int = 60,
    exact_ball: bool = True,
    scratch: QPScratch | None = None,
) -> QPResult:
    """`project` (any number of variables, the columns of Aa) on rows Aa[:m0], Ba[:m0] with room
    for `max_cuts` more: the dual loop compiled (`_pn_kernel`), the ball's rare ends here."""
    xa = np.array([float(v) for v in x0])
    use_ball = ball_c is not None and math.isfinite(ball_r)
    b = [float(v) for v in ball_c] if ball_c is not None else [0.0, 0.0, 0.0]
    sc = scratch if scratch is not None else QPScratch(Aa.shape[0])
    act, lam, out = sc.act, sc.lam, sc.out
    _pn_kernel(
        xa, Aa, Ba, int(m0), use_ball, b[0], b[1], b[2], float(ball_r), int(max_cuts) if use_ball else 0,
        int(max_iter), act, lam, out,
    )  # fmt: skip
    o = out.tolist()
    status, iterations, q = int(o[S_STATUS]), int(o[S_ITER]), int(o[S_Q])
    x = xa.tolist()
    active = tuple(act[:q].tolist())
    lams = lam[:q].tolist()
    if status == ST_INFEASIBLE:
        return QPResult(tuple(x), active, tuple(lams), False, iterations)
    if status == ST_BALL_OUT:
        if exact_ball:
            return _ball_search(x0, Aa[:m0].tolist(), Ba[:m0].tolist(), b, ball_r, max_iter)
        x[0], x[1], x[2] = _vertical_priority(x[0], x[1], x[2], b[0], b[1], b[2], ball_r)
        lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
        return QPResult(tuple(x), active, lam_out, True, iterations, True)
    lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
    return QPResult(tuple(x), active, lam_out, True, iterations)


def _ball_search(
    x0: Sequence[float],
    rows_a: Sequence[Sequence[float]],
    rows_b: Sequence[float],
    c: Sequence[float],
    R: float,
    max_iter: int,
) -> QPResult:
    """Exact solution when the ball is active and the cuts have not converged: for a ball
    multiplier mu >= 0, x(mu) = argmin 1/2|x - x0|^2 + mu/2 |x[:3] + c|^2 over the polyhedron
    is a projection in the scaled variable y = D x, D = diag(sqrt(1+mu) I3, I); |x(mu)[:3] + c|
    decreases with mu, and the KKT point has |x(mu*)[:3] + c| = R (Illinois regula falsi). Rare
    (thrust saturation with zones): the search runs here, each point's scaling and projection
    compiled (`_bs_scale`, then `_p3_kernel` or `_pn_kernel`; one kernel holding the whole search
    took 14 s to compile, a quarter of all the kernels)."""
    n = len(x0)
    m0 = len(rows_a)
    xa = np.array([float(v) for v in x0])
    Aa = np.empty((m0 + 1, n))
    Ba = np.empty(m0 + 1)
    if m0:
        Aa[:m0] = rows_a
        Ba[:m0] = rows_b
    ca = np.array([float(c[0]), float(c[1]), float(c[2])])
    A2 = np.empty((m0 + 1, n))
    B2 = np.empty(m0 + 1)
    y0 = np.empty(n)
    sc = QPScratch(m0 + 1)
    act, lam, out = sc.act, sc.lam, sc.out
    inf = math.inf

    def solve(mu: float) -> tuple[list[float], QPResult, float]:
        s = math.sqrt(1.0 + mu)
        _bs_scale(mu, xa, Aa, Ba, m0, ca, A2, B2, y0)
        if n == 3:
            y = y0.tolist()
            _p3_kernel(
                y[0],
                y[1],
                y[2],
                A2,
                B2,
                m0,
                m0,
                0.0,
                0.0,
                False,
                0.0,
                0.0,
                0.0,
                inf,
                0,
                max_iter,
                act,
                lam,
                out,
            )
            o = out.tolist()
            xs = o[S_X : S_X + 3]
        else:
            _pn_kernel(y0, A2, B2, m0, False, 0.0, 0.0, 0.0, inf, 0, max_iter, act, lam, out)
            o = out.tolist()
            xs = y0.tolist()
        q = int(o[S_Q])
        feasible = o[S_STATUS] != ST_INFEASIBLE
        lams = lam[:q].tolist()
        if feasible:
            lams = [v if v > 0.0 else 0.0 for v in lams]
        r = QPResult(tuple(xs), tuple(act[:q].tolist()), tuple(lams), feasible, int(o[S_ITER]))
        x = [xs[k] / s if k < 3 else xs[k] for k in range(n)]
        dist = math.sqrt(sum((x[k] + c[k]) ** 2 for k in range(3)))
        return x, r, dist - R

    lo, hi = 0.0, 1.0
    _x_lo, _r_lo, f_lo = solve(lo)
    x_hi, r_hi, f_hi = solve(hi)
    doublings = 0
    while f_hi > 0.0 and doublings < 40:
        lo, f_lo = hi, f_hi
        hi *= 4.0
        x_hi, r_hi, f_hi = solve(hi)
        doublings += 1
    if f_hi > 0.0 or not r_hi.feasible:
        # the polyhedron does not meet the ball
        return QPResult(tuple(x_hi), r_hi.active, r_hi.multipliers, False, r_hi.iterations, True)
    side = 0
    x, r, mu = x_hi, r_hi, hi
    for _ in range(60):
        mu = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        x, r, f = solve(mu)
        if abs(f) <= 1e-13 * R or hi - lo <= 1e-15 * hi:
            break
        if f > 0.0:
            lo, f_lo = mu, f
            if side == 1:
                f_hi *= 0.5
            side = 1
        else:
            hi, f_hi = mu, f
            if side == -1:
                f_lo *= 0.5
            side = -1
    s = math.sqrt(1.0 + mu)
    # stationarity in x: x - x0 = sum lambda_i a_i - mu (x + c), with lambda_i = lambda_y,i / |a_i/D|;
    # the ball's multiplier per unit radial normal is mu R
    lams_x: list[float] = []
    for j, lam_y in zip(r.active, r.multipliers):
        a = rows_a[j]
        na = math.sqrt(sum((a[k] / s if k < 3 else a[k]) ** 2 for k in range(n)))
        lams_x.append(lam_y / na)
    return QPResult(
        tuple(x), tuple(r.active) + (m0,), tuple(lams_x) + (mu * R,), r.feasible, r.iterations, False
    )


@warmer
def _warm_up_qp() -> None:
    """The compiled loops as the outer law's stages call them (`offboard.jit.warm_up`): 3
    variables with the thrust ball, the lazy tilt cone and a cut; 4 variables with the ball;
    the exact ball search and the polish onto the sphere."""
    g = 9.81
    rows: list[Sequence[float]] = [(1.0, 0.0, 0.0), (0.0, 0.0, 1.0), (0.6, 0.0, 0.8)]
    project3(3.0, 0.0, 25.0, rows, [4.0, -g + 1.0, -5.0], 2, 1.0, g, (0.0, 0.0, g), 20.0)
    project(
        (3.0, 0.0, 25.0, 0.0), [(1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)], [4.0, 0.0], (0.0, 0.0, g), 20.0
    )
    _ball_search((3.0, 0.0, 25.0), [(1.0, 0.0, 0.0)], [4.0], (0.0, 0.0, g), 20.0, 60)
    a = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    _polish_on_ball(
        (5.0, 0.0, 30.0), (4.0, 0.0, 10.19), a, np.array([4.0, -20.0]), np.array([0, 1]), 2, 1, (0.0, 0.0, g), 20.0,
        np.empty(3),
    )  # fmt: skip
