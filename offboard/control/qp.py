"""Exact Euclidean projection onto a polyhedron (plus an optional ball), by the dual active-set
method of Goldfarb and Idnani (1983), for a handful of variables; its loops compiled
(`offboard.jit`: `_p3_kernel` for 3 variables, `_pn_kernel` for any), the rare ends of the ball
in Python.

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

from offboard.frames import Vec3
from offboard.jit import njit, warmer

#: feasibility tolerance on a_i^T x - b_i (units of x)
FEAS_TOL = 1e-9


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


#: `_p3_kernel` / `_pn_kernel` status codes (out[S_STATUS])
ST_DONE, ST_INFEASIBLE, ST_BALL_OUT, ST_CUT_ACTIVE = 0, 1, 2, 3
#: `out` slots: status, dual iterations, active rows, rows in A (with the cuts), then x
S_STATUS, S_ITER, S_Q, S_M, S_X = 0, 1, 2, 3, 4


@njit
def _p3_kernel(
    x: float, y: float, z: float, A: np.ndarray, B: np.ndarray, m0: int, k: int,
    lazy_c: float, lazy_g: float, use_ball: bool, bcx: float, bcy: float, bcz: float,
    ball_r: float, max_cuts: int, max_iter: int, active: np.ndarray, lam: np.ndarray,
    out: np.ndarray,
) -> None:  # fmt: skip
    """`project3`'s dual active-set loop, compiled: rows A[:m0] (3 columns), B[:m0], rows k..m0-1
    lazy cone facets, tangent cuts of the ball appended at A[m0:] (room for `max_cuts`). Leaves
    the iterate in out[S_X:S_X + 3], the active rows and multipliers in active[:q], lam[:q] and
    the status (ST_*) in out: the ball's exact handling and the polish stay in `project3`."""
    tol = FEAS_TOL
    q = 0
    iterations = 0
    cuts = 0
    m = m0
    ball_thr2 = 0.0
    if use_ball:
        ball_thr = ball_r * (1.0 + 1e-12) + tol
        ball_thr2 = ball_thr * ball_thr
    lazy = k < m0
    r0 = r1 = r2 = 0.0
    status = ST_DONE
    while True:
        p = -1
        worst = -tol
        for i in range(k):
            s = A[i, 0] * x + A[i, 1] * y + A[i, 2] * z - B[i]
            if s < worst:
                inact = True
                for j in range(q):
                    if active[j] == i:
                        inact = False
                if inact:
                    worst = s
                    p = i
        if p < 0:
            if lazy:
                rhs = lazy_c * (z + lazy_g) - tol
                if rhs < 0.0 or x * x + y * y > rhs * rhs:
                    for i in range(k, m0):
                        s = A[i, 0] * x + A[i, 1] * y + A[i, 2] * z - B[i]
                        if s < worst:
                            inact = True
                            for j in range(q):
                                if active[j] == i:
                                    inact = False
                            if inact:
                                worst = s
                                p = i
            if p < 0:
                for i in range(m0, m):  # ball cuts
                    s = A[i, 0] * x + A[i, 1] * y + A[i, 2] * z - B[i]
                    if s < worst:
                        inact = True
                        for j in range(q):
                            if active[j] == i:
                                inact = False
                        if inact:
                            worst = s
                            p = i
        if p < 0 and use_ball and cuts < max_cuts:
            tx, ty, tz = x + bcx, y + bcy, z + bcz
            nt2 = tx * tx + ty * ty + tz * tz
            if nt2 > ball_thr2:
                nt = math.sqrt(nt2)
                A[m, 0], A[m, 1], A[m, 2] = -tx / nt, -ty / nt, -tz / nt
                B[m] = -ball_r + (tx * bcx + ty * bcy + tz * bcz) / nt
                cuts += 1
                p = m
                m += 1
        if p < 0:
            break
        iterations += 1
        if iterations > max_iter:  # cycling (degenerate rounding): accept only if nearly feasible
            worst_v = 0.0
            for i in range(m):
                s = A[i, 0] * x + A[i, 1] * y + A[i, 2] * z - B[i]
                if s < worst_v:
                    worst_v = s
            if worst_v < -1e-7:
                status = ST_INFEASIBLE
            break
        a0, a1, a2 = A[p, 0], A[p, 1], A[p, 2]
        bp = B[p]
        lam_p = 0.0
        done = False
        while True:
            if q == 0:
                w0, w1, w2 = a0, a1, a2
            elif q == 1:
                c0, c1, c2 = A[active[0], 0], A[active[0], 1], A[active[0], 2]
                r0 = (c0 * a0 + c1 * a1 + c2 * a2) / (c0 * c0 + c1 * c1 + c2 * c2)
                w0, w1, w2 = a0 - r0 * c0, a1 - r0 * c1, a2 - r0 * c2
            elif q == 2:
                c0, c1, c2 = A[active[0], 0], A[active[0], 1], A[active[0], 2]
                d0, d1, d2 = A[active[1], 0], A[active[1], 1], A[active[1], 2]
                g00 = c0 * c0 + c1 * c1 + c2 * c2
                g01 = c0 * d0 + c1 * d1 + c2 * d2
                g11 = d0 * d0 + d1 * d1 + d2 * d2
                h0 = c0 * a0 + c1 * a1 + c2 * a2
                h1 = d0 * a0 + d1 * a1 + d2 * a2
                det = g00 * g11 - g01 * g01
                r0 = (h0 * g11 - g01 * h1) / det
                r1 = (g00 * h1 - g01 * h0) / det
                w0 = a0 - r0 * c0 - r1 * d0
                w1 = a1 - r0 * c1 - r1 * d1
                w2 = a2 - r0 * c2 - r1 * d2
            else:  # 3 independent active normals span R^3: a_p = N r, w = 0
                c0, c1, c2 = A[active[0], 0], A[active[0], 1], A[active[0], 2]
                d0, d1, d2 = A[active[1], 0], A[active[1], 1], A[active[1], 2]
                e0, e1, e2 = A[active[2], 0], A[active[2], 1], A[active[2], 2]
                u0, u1, u2 = d1 * e2 - d2 * e1, d2 * e0 - d0 * e2, d0 * e1 - d1 * e0
                v0, v1, v2 = e1 * c2 - e2 * c1, e2 * c0 - e0 * c2, e0 * c1 - e1 * c0
                t0, t1_, t2_ = c1 * d2 - c2 * d1, c2 * d0 - c0 * d2, c0 * d1 - c1 * d0
                det = c0 * u0 + c1 * u1 + c2 * u2
                if abs(det) < 1e-12:
                    # dependent active normals: report infeasible (the caller's slack stage
                    # solves it)
                    status = ST_INFEASIBLE
                    done = True
                    break
                r0 = (a0 * u0 + a1 * u1 + a2 * u2) / det
                r1 = (a0 * v0 + a1 * v1 + a2 * v2) / det
                r2 = (a0 * t0 + a1 * t1_ + a2 * t2_) / det
                w0 = w1 = w2 = 0.0
            wa = w0 * a0 + w1 * a1 + w2 * a2
            s_p = a0 * x + a1 * y + a2 * z - bp
            t1 = -s_p / wa if wa > 1e-14 else math.inf
            t2 = math.inf
            kdrop = -1
            for idx in range(q):
                ri = r0 if idx == 0 else (r1 if idx == 1 else r2)
                if ri > 1e-14:
                    t = lam[idx] / ri
                    if t < t2:
                        t2 = t
                        kdrop = idx
            if t1 == math.inf and t2 == math.inf:
                status = ST_INFEASIBLE
                done = True
                break
            t = t1 if t1 <= t2 else t2
            if t1 != math.inf:
                x += t * w0
                y += t * w1
                z += t * w2
            for idx in range(q):
                ri = r0 if idx == 0 else (r1 if idx == 1 else r2)
                lam[idx] -= t * ri
            lam_p += t
            if t1 <= t2:
                active[q] = p
                lam[q] = lam_p
                q += 1
                break
            for j in range(kdrop, q - 1):
                active[j] = active[j + 1]
                lam[j] = lam[j + 1]
            q -= 1
        if done:
            break
    if status == ST_DONE and use_ball:
        tx, ty, tz = x + bcx, y + bcy, z + bcz
        nt2 = tx * tx + ty * ty + tz * tz
        rr = ball_r * (1.0 + 1e-12)
        if nt2 > rr * rr:
            status = ST_BALL_OUT
        else:
            for j in range(q):
                if active[j] >= m0:
                    status = ST_CUT_ACTIVE
    out[S_STATUS] = status
    out[S_ITER] = iterations
    out[S_Q] = q
    out[S_M] = m
    out[S_X], out[S_X + 1], out[S_X + 2] = x, y, z


@njit
def _solve_gram_kernel(
    A: np.ndarray, active: np.ndarray, q: int, p: int, n: int, r: np.ndarray, g: np.ndarray
) -> None:
    """r[:q] = (N^T N)^-1 N^T a_p for the active normals N = A[active[:q]] (q <= n, independent):
    the scalar for one row, the 2x2 inverse for two, Gaussian elimination with partial pivoting
    (the first row of the largest pivot) for more; `g` is scratch of at least q x (q + 1)."""
    if q == 1:
        num = 0.0
        den = 0.0
        a = active[0]
        for kk in range(n):
            num += A[a, kk] * A[p, kk]
            den += A[a, kk] * A[a, kk]
        r[0] = num / den
        return
    for i in range(q):
        ai = active[i]
        s = 0.0
        for kk in range(n):
            s += A[ai, kk] * A[p, kk]
        g[i, q] = s  # the right-hand side in column q
        for j in range(i, q):
            aj = active[j]
            s = 0.0
            for kk in range(n):
                s += A[ai, kk] * A[aj, kk]
            g[i, j] = s
            g[j, i] = s
    if q == 2:
        det = g[0, 0] * g[1, 1] - g[0, 1] * g[0, 1]
        r[0] = (g[0, 2] * g[1, 1] - g[0, 1] * g[1, 2]) / det
        r[1] = (g[0, 0] * g[1, 2] - g[0, 1] * g[0, 2]) / det
        return
    # Gaussian elimination with partial pivoting (the first row of the largest pivot, as max())
    for c in range(q):
        piv = c
        best = abs(g[c, c])
        for i in range(c + 1, q):
            if abs(g[i, c]) > best:
                best = abs(g[i, c])
                piv = i
        if piv != c:
            for j in range(q + 1):
                g[c, j], g[piv, j] = g[piv, j], g[c, j]
        d = g[c, c]
        for i in range(c + 1, q):
            f = g[i, c] / d
            if f != 0.0:
                for j in range(c, q):
                    g[i, j] -= f * g[c, j]
                g[i, q] -= f * g[c, q]
    for i in range(q - 1, -1, -1):
        s = g[i, q]
        for j in range(i + 1, q):
            s -= g[i, j] * r[j]
        r[i] = s / g[i, i]


@njit
def _pn_kernel(
    x: np.ndarray, A: np.ndarray, B: np.ndarray, m0: int, use_ball: bool, bcx: float, bcy: float,
    bcz: float, ball_r: float, max_cuts: int, max_iter: int, active: np.ndarray, lam: np.ndarray,
    out: np.ndarray,
) -> None:  # fmt: skip
    """`_project_n`'s dual active-set loop, compiled (any number n of variables, the columns of A;
    rows A[:m0], cuts of the ball on the first three variables appended at A[m0:]): x is the
    start on entry and the iterate on return; the active set, multipliers and status as
    `_p3_kernel`'s."""
    n = x.shape[0]
    q = 0
    iterations = 0
    cuts = 0
    m = m0
    status = ST_DONE
    # the active set holds distinct rows: at most A's (near-dependent normals can take it past n)
    cap = active.shape[0]
    r = np.empty(cap + 1)
    zdir = np.empty(n)
    g = np.empty((cap + 1, cap + 2))
    while True:
        p = -1
        worst = -FEAS_TOL
        for i in range(m):
            s = -B[i]
            for kk in range(n):
                s += A[i, kk] * x[kk]
            if s < worst:
                inact = True
                for j in range(q):
                    if active[j] == i:
                        inact = False
                if inact:
                    worst = s
                    p = i
        if p < 0 and use_ball and cuts < max_cuts:
            tx, ty, tz = x[0] + bcx, x[1] + bcy, x[2] + bcz
            nt = math.sqrt(tx * tx + ty * ty + tz * tz)
            if nt > ball_r * (1.0 + 1e-12) + FEAS_TOL:
                A[m, 0], A[m, 1], A[m, 2] = -tx / nt, -ty / nt, -tz / nt
                for kk in range(3, n):
                    A[m, kk] = 0.0
                B[m] = -ball_r + (tx * bcx + ty * bcy + tz * bcz) / nt
                cuts += 1
                p = m
                m += 1
        if p < 0:
            break
        iterations += 1
        if iterations > max_iter:
            worst_v = 0.0
            for i in range(m):
                s = -B[i]
                for kk in range(n):
                    s += A[i, kk] * x[kk]
                if s < worst_v:
                    worst_v = s
            if worst_v < -1e-7:
                status = ST_INFEASIBLE
            break
        lam_p = 0.0
        done = False
        while True:
            for kk in range(n):
                zdir[kk] = A[p, kk]
            if q > 0:
                _solve_gram_kernel(A, active, q, p, n, r, g)
                for j in range(q):
                    rj = r[j]
                    col = active[j]
                    for kk in range(n):
                        zdir[kk] -= rj * A[col, kk]
            za = 0.0
            for kk in range(n):
                za += zdir[kk] * A[p, kk]
            s_p = -B[p]
            for kk in range(n):
                s_p += A[p, kk] * x[kk]
            t1 = -s_p / za if za > 1e-14 else math.inf
            t2 = math.inf
            kdrop = -1
            for idx in range(q):
                if r[idx] > 1e-14:
                    t = lam[idx] / r[idx]
                    if t < t2:
                        t2 = t
                        kdrop = idx
            if t1 == math.inf and t2 == math.inf:
                status = ST_INFEASIBLE
                done = True
                break
            t = t1 if t1 <= t2 else t2
            if t1 != math.inf:
                for kk in range(n):
                    x[kk] += t * zdir[kk]
            for idx in range(q):
                lam[idx] -= t * r[idx]
            lam_p += t
            if t1 <= t2:
                active[q] = p
                lam[q] = lam_p
                q += 1
                break
            for j in range(kdrop, q - 1):
                active[j] = active[j + 1]
                lam[j] = lam[j + 1]
            q -= 1
        if done:
            break
    if status == ST_DONE and use_ball:
        tx, ty, tz = x[0] + bcx, x[1] + bcy, x[2] + bcz
        nt = math.sqrt(tx * tx + ty * ty + tz * tz)
        if nt > ball_r * (1.0 + 1e-12):
            status = ST_BALL_OUT
    out[S_STATUS] = status
    out[S_ITER] = iterations
    out[S_Q] = q
    out[S_M] = m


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
        tx, ty, tz = xs[0] + bcx, xs[1] + bcy, xs[2] + bcz
        tz = min(tz, ball_r)
        hxy = math.hypot(tx, ty)
        fs = math.sqrt(max(ball_r * ball_r - tz * tz, 0.0)) / hxy if hxy > 0.0 else 0.0
        lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
        return _new_result(
            QPResult, ((tx * fs - bcx, ty * fs - bcy, tz - bcz), active, lam_out, True, iterations, True)
        ), m
    if status == ST_CUT_ACTIVE:  # a tangent cut is active: put the point on the sphere itself
        xs = _polish_on_ball((x0, y0, z0), xs, Aa, Ba, act, q, m0, (bcx, bcy, bcz), float(ball_r), out)
    lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
    return _new_result(QPResult, (xs, active, lam_out, True, iterations, False)), m


@njit
def _polish_kernel(
    x0: float, y0: float, z0: float, x: float, y: float, z: float, A: np.ndarray, B: np.ndarray,
    active: np.ndarray, q: int, m0: int, cx: float, cy: float, cz: float, r: float,
    out: np.ndarray,
) -> None:  # fmt: skip
    """`_polish_on_ball`'s arithmetic, compiled: the polished point in out[0:3] (x itself when the
    polish does not apply); c is the ball's centre offset (the sphere's centre is -c)."""
    out[0], out[1], out[2] = x, y, z
    n_rows = 0
    i1 = i2 = -1
    for j in range(q):
        if active[j] < m0:
            if n_rows == 0:
                i1 = active[j]
            elif n_rows == 1:
                i2 = active[j]
            n_rows += 1
    cx, cy, cz = -cx, -cy, -cz  # sphere centre in x coordinates
    if n_rows == 0:
        dx, dy, dz = x0 - cx, y0 - cy, z0 - cz
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n == 0.0:
            return
        px, py, pz = cx + r * dx / n, cy + r * dy / n, cz + r * dz / n
    elif n_rows == 1:
        a0, a1, a2, b = A[i1, 0], A[i1, 1], A[i1, 2], B[i1]
        aa = a0 * a0 + a1 * a1 + a2 * a2
        s = (b - (a0 * cx + a1 * cy + a2 * cz)) / aa  # circle centre q = centre + s a
        rho2 = r * r - s * s * aa
        if rho2 <= 0.0:
            return
        qx, qy, qz = cx + s * a0, cy + s * a1, cz + s * a2
        t = (a0 * (x0 - qx) + a1 * (y0 - qy) + a2 * (z0 - qz)) / aa
        dx, dy, dz = x0 - qx - t * a0, y0 - qy - t * a1, z0 - qz - t * a2
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n == 0.0:
            return
        rho = math.sqrt(rho2)
        px, py, pz = qx + rho * dx / n, qy + rho * dy / n, qz + rho * dz / n
    elif n_rows == 2:
        p0, p1, p2 = A[i1, 0], A[i1, 1], A[i1, 2]
        e0, e1, e2 = A[i2, 0], A[i2, 1], A[i2, 2]
        b1, b2 = B[i1], B[i2]
        ux = p1 * e2 - p2 * e1  # line direction a1 x a2
        uy = p2 * e0 - p0 * e2
        uz = p0 * e1 - p1 * e0
        uu = ux * ux + uy * uy + uz * uz
        if uu < 1e-18:
            return
        # a point of the line: the current x moved onto both planes (least-norm correction)
        g11 = p0 * p0 + p1 * p1 + p2 * p2
        g12 = p0 * e0 + p1 * e1 + p2 * e2
        g22 = e0 * e0 + e1 * e1 + e2 * e2
        r1 = b1 - (p0 * x + p1 * y + p2 * z)
        r2 = b2 - (e0 * x + e1 * y + e2 * z)
        det = g11 * g22 - g12 * g12
        m1 = (g22 * r1 - g12 * r2) / det
        m2 = (g11 * r2 - g12 * r1) / det
        lx = x + m1 * p0 + m2 * e0
        ly = y + m1 * p1 + m2 * e1
        lz = z + m1 * p2 + m2 * e2
        # |p + t u - centre|^2 = r^2
        wx, wy, wz = lx - cx, ly - cy, lz - cz
        bq = (wx * ux + wy * uy + wz * uz) / uu
        cq = (wx * wx + wy * wy + wz * wz - r * r) / uu
        disc = bq * bq - cq
        if disc < 0.0:
            return
        sq = math.sqrt(disc)
        t1, t2 = -bq - sq, -bq + sq
        t = t1 if abs(t1) <= abs(t2) else t2  # the intersection nearer the current x
        px, py, pz = lx + t * ux, ly + t * uy, lz + t * uz
    else:
        return
    ex, ey, ez = px - x, py - y, pz - z
    if ex * ex + ey * ey + ez * ez > 1e-12:
        return
    for i in range(m0):
        if A[i, 0] * px + A[i, 1] * py + A[i, 2] * pz - B[i] < -FEAS_TOL:
            return
    out[0], out[1], out[2] = px, py, pz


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
        # vertical priority (PX4): keep the third component of x + c, shorten the first two
        tx, ty, tz = x[0] + b[0], x[1] + b[1], x[2] + b[2]
        tz = min(tz, ball_r)
        hxy = math.hypot(tx, ty)
        f = math.sqrt(max(ball_r * ball_r - tz * tz, 0.0)) / hxy if hxy > 0.0 else 0.0
        x[0], x[1], x[2] = tx * f - b[0], ty * f - b[1], tz - b[2]
        lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
        return QPResult(tuple(x), active, lam_out, True, iterations, True)
    lam_out = tuple(v if v > 0.0 else 0.0 for v in lams)
    return QPResult(tuple(x), active, lam_out, True, iterations)


@njit
def _bs_solve(
    mu: float, x0: np.ndarray, A: np.ndarray, B: np.ndarray, m0: int, c: np.ndarray, R: float,
    max_iter: int, A2: np.ndarray, B2: np.ndarray, xs: np.ndarray, act: np.ndarray,
    lam: np.ndarray, out: np.ndarray,
) -> float:  # fmt: skip
    """One point of `_ball_search`: the projection of the scaled problem for the ball multiplier
    mu (rows A[:m0] scaled and normalised into A2, B2), unscaled into xs; the active set and
    multipliers (those of the scaled rows) in act, lam, the status in out; returns
    |xs[:3] + c| - R."""
    n = x0.shape[0]
    s = math.sqrt(1.0 + mu)
    for i in range(m0):
        na2 = 0.0
        for kk in range(n):
            v = A[i, kk] / s if kk < 3 else A[i, kk]
            A2[i, kk] = v
            na2 += v * v
        na = math.sqrt(na2)
        for kk in range(n):
            A2[i, kk] = A2[i, kk] / na
        B2[i] = B[i] / na
    for kk in range(n):
        xs[kk] = (x0[kk] - mu * c[kk]) / (1.0 + mu) * s if kk < 3 else x0[kk]
    if n == 3:
        _p3_kernel(
            xs[0], xs[1], xs[2], A2, B2, m0, m0, 0.0, 0.0, False, 0.0, 0.0, 0.0, math.inf, 0, max_iter,
            act, lam, out,
        )  # fmt: skip
        xs[0], xs[1], xs[2] = out[S_X], out[S_X + 1], out[S_X + 2]
    else:
        _pn_kernel(xs, A2, B2, m0, False, 0.0, 0.0, 0.0, math.inf, 0, max_iter, act, lam, out)
    if out[S_STATUS] != ST_INFEASIBLE:  # a feasible projection reports lambda >= 0
        for j in range(int(out[S_Q])):
            if not lam[j] > 0.0:
                lam[j] = 0.0
    for kk in range(3):
        xs[kk] = xs[kk] / s
    d2 = 0.0
    for kk in range(3):
        d2 += (xs[kk] + c[kk]) ** 2
    return math.sqrt(d2) - R


@njit
def _ball_search_kernel(
    x0: np.ndarray, A: np.ndarray, B: np.ndarray, m0: int, c: np.ndarray, R: float, max_iter: int,
    x_out: np.ndarray, act: np.ndarray, lam: np.ndarray, out: np.ndarray,
) -> None:  # fmt: skip
    """`_ball_search`'s regula falsi, compiled (see there): the result in x_out, act[:q], lam[:q]
    (the active rows' multipliers, the ball's last), out[S_STATUS] ST_DONE or ST_INFEASIBLE and
    out[S_M] 1 when the polyhedron does not meet the ball (then act, lam are the scaled
    problem's, the ball not among them)."""
    n = x0.shape[0]
    cap = act.shape[0]
    A2 = np.empty((m0 + 1, n))
    B2 = np.empty(m0 + 1)
    xs = np.empty(n)
    x_hi = np.empty(n)
    act_hi = np.empty(cap, np.int64)
    lam_hi = np.empty(cap)
    out_hi = np.empty(out.shape[0])
    lo, hi = 0.0, 1.0
    f_lo = _bs_solve(lo, x0, A, B, m0, c, R, max_iter, A2, B2, xs, act, lam, out)
    f_hi = _bs_solve(hi, x0, A, B, m0, c, R, max_iter, A2, B2, x_hi, act_hi, lam_hi, out_hi)
    doublings = 0
    while f_hi > 0.0 and doublings < 40:
        lo, f_lo = hi, f_hi
        hi *= 4.0
        f_hi = _bs_solve(hi, x0, A, B, m0, c, R, max_iter, A2, B2, x_hi, act_hi, lam_hi, out_hi)
        doublings += 1
    if f_hi > 0.0 or out_hi[S_STATUS] == ST_INFEASIBLE:
        # the polyhedron does not meet the ball
        for kk in range(n):
            x_out[kk] = x_hi[kk]
        for j in range(int(out_hi[S_Q])):
            act[j], lam[j] = act_hi[j], lam_hi[j]
        out[S_STATUS] = ST_INFEASIBLE
        out[S_ITER] = out_hi[S_ITER]
        out[S_Q] = out_hi[S_Q]
        out[S_M] = 1.0
        return
    side = 0
    for kk in range(n):
        xs[kk] = x_hi[kk]
    for j in range(int(out_hi[S_Q])):
        act[j], lam[j] = act_hi[j], lam_hi[j]
    for j in range(out.shape[0]):
        out[j] = out_hi[j]
    mu = hi
    for _ in range(60):
        mu = (lo * f_hi - hi * f_lo) / (f_hi - f_lo)
        f = _bs_solve(mu, x0, A, B, m0, c, R, max_iter, A2, B2, xs, act, lam, out)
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
    q = int(out[S_Q])
    for j in range(q):
        a = act[j]
        na2 = 0.0
        for kk in range(n):
            na2 += (A[a, kk] / s if kk < 3 else A[a, kk]) ** 2
        lam[j] = lam[j] / math.sqrt(na2)
    act[q] = m0
    lam[q] = mu * R
    for kk in range(n):
        x_out[kk] = xs[kk]
    out[S_Q] = q + 1
    out[S_M] = 0.0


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
    decreases with mu, and the KKT point has |x(mu*)[:3] + c| = R (Illinois regula falsi),
    compiled (`_ball_search_kernel`)."""
    n = len(x0)
    m0 = len(rows_a)
    xa = np.array([float(v) for v in x0])
    Aa = np.empty((m0 + 1, n))
    Ba = np.empty(m0 + 1)
    if m0:
        Aa[:m0] = rows_a
        Ba[:m0] = rows_b
    ca = np.array([float(c[0]), float(c[1]), float(c[2])])
    x_out = np.empty(n)
    act = np.empty(m0 + 2, np.int64)
    lam = np.empty(m0 + 2)
    out = np.empty(S_X + 3)
    _ball_search_kernel(xa, Aa, Ba, m0, ca, float(R), int(max_iter), x_out, act, lam, out)
    o = out.tolist()
    q, iterations = int(o[S_Q]), int(o[S_ITER])
    feasible = o[S_STATUS] != ST_INFEASIBLE
    return QPResult(
        tuple(x_out.tolist()),
        tuple(act[:q].tolist()),
        tuple(lam[:q].tolist()),
        feasible,
        iterations,
        o[S_M] == 1.0,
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
