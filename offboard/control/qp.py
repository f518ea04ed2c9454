"""Exact Euclidean projection onto a polyhedron (plus an optional ball), by the dual active-set
method of Goldfarb and Idnani (1983), in plain-float Python for a handful of variables.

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

from offboard.frames import Vec3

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


def _solve_gram(cols: list[Sequence[float]], v: Sequence[float], n: int) -> list[float]:
    """r = (N^T N)^-1 N^T v for the active normals N = cols (q <= n, independent)."""
    q = len(cols)
    if q == 1:
        a = cols[0]
        num = 0.0
        den = 0.0
        for k in range(n):
            num += a[k] * v[k]
            den += a[k] * a[k]
        return [num / den]
    # Gram matrix and right-hand side
    g = [[0.0] * q for _ in range(q)]
    rhs = [0.0] * q
    for i in range(q):
        ai = cols[i]
        s = 0.0
        for k in range(n):
            s += ai[k] * v[k]
        rhs[i] = s
        for j in range(i, q):
            aj = cols[j]
            s = 0.0
            for k in range(n):
                s += ai[k] * aj[k]
            g[i][j] = s
            g[j][i] = s
    if q == 2:
        det = g[0][0] * g[1][1] - g[0][1] * g[0][1]
        return [(rhs[0] * g[1][1] - g[0][1] * rhs[1]) / det, (g[0][0] * rhs[1] - g[0][1] * rhs[0]) / det]
    # Gaussian elimination with partial pivoting (q <= 5)
    for c in range(q):
        piv = max(range(c, q), key=lambda i: abs(g[i][c]))
        if piv != c:
            g[c], g[piv] = g[piv], g[c]
            rhs[c], rhs[piv] = rhs[piv], rhs[c]
        d = g[c][c]
        for i in range(c + 1, q):
            f = g[i][c] / d
            if f != 0.0:
                gi, gc = g[i], g[c]
                for j in range(c, q):
                    gi[j] -= f * gc[j]
                rhs[i] -= f * rhs[c]
    out = [0.0] * q
    for i in range(q - 1, -1, -1):
        s = rhs[i]
        gi = g[i]
        for j in range(i + 1, q):
            s -= gi[j] * out[j]
        out[i] = s / gi[i]
    return out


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
    """`project` for 3 variables, unrolled (the outer loop's hot path): the same Goldfarb-Idnani
    dual active-set method, with the active set of at most 3 rows solved in closed form (1 row:
    scalar; 2 rows: 2x2 normal equations; 3 rows: the inverse by cross products, primal
    direction 0). `A`, `B` are lists owned by the caller that the ball's tangent cuts are
    appended to (rows len(A) on entry and after); rows k..len(A)-1 on entry are lazy cone facets
    (see `project`; k = len(A) for none).

    Why unrolled: on the outer loop's problems (thrust-min row, 8 tilt facets, a zone row, the
    thrust ball) it takes 8-14 us against 13-25 us for the general loop `_project_n` on the same
    input, 1.5-1.8x (timeit, best of 5 x 20000, on the shared 2-core dev machine, 2026-12-17);
    `_constrain` calls it at every control step. Keep it flat: no helper calls, no loops over
    the 3 components."""
    m0 = len(A)
    x0, y0, z0 = x, y, z
    tol = FEAS_TOL
    active: list[int] = []
    lam: list[float] = []
    iterations = 0
    cuts = 0
    use_ball = ball_c is not None and ball_r < math.inf
    if use_ball:
        # use_ball implies ball_c is not None; a narrowing `assert` would cost time on the hot path
        bcx, bcy, bcz = ball_c[0], ball_c[1], ball_c[2]  # type: ignore[index]
        ball_thr = ball_r * (1.0 + 1e-12) + tol
        ball_thr2 = ball_thr * ball_thr
    lazy = k < m0
    while True:
        # most violated inactive row: ordinary rows, then (lazily) the cone facets, then cuts
        p = -1
        worst = -tol
        for i in range(k):
            a = A[i]
            s = a[0] * x + a[1] * y + a[2] * z - B[i]
            if s < worst and i not in active:
                worst = s
                p = i
        if p < 0:
            if lazy:
                rhs = lazy_c * (z + lazy_g) - tol
                if rhs < 0.0 or x * x + y * y > rhs * rhs:
                    for i in range(k, m0):
                        a = A[i]
                        s = a[0] * x + a[1] * y + a[2] * z - B[i]
                        if s < worst and i not in active:
                            worst = s
                            p = i
            if p < 0:
                for i in range(m0, len(A)):  # ball cuts
                    a = A[i]
                    s = a[0] * x + a[1] * y + a[2] * z - B[i]
                    if s < worst and i not in active:
                        worst = s
                        p = i
        if p < 0 and use_ball and cuts < max_cuts:
            tx, ty, tz = x + bcx, y + bcy, z + bcz
            nt2 = tx * tx + ty * ty + tz * tz
            if nt2 > ball_thr2:
                nt = math.sqrt(nt2)
                # tangent cut: -(t/|t|)^T (x + c) >= -R
                A.append((-tx / nt, -ty / nt, -tz / nt))
                B.append(-ball_r + (tx * bcx + ty * bcy + tz * bcz) / nt)
                cuts += 1
                p = len(A) - 1
        if p < 0:
            break
        iterations += 1
        if iterations > max_iter:  # cycling (degenerate rounding): accept only if nearly feasible
            worst_v = 0.0
            for i in range(len(A)):
                a = A[i]
                s = a[0] * x + a[1] * y + a[2] * z - B[i]
                if s < worst_v:
                    worst_v = s
            if worst_v < -1e-7:
                return _new_result(QPResult, ((x, y, z), tuple(active), tuple(lam), False, iterations, False))
            break
        a0, a1, a2 = A[p]
        bp = B[p]
        lam_p = 0.0
        while True:
            # primal direction w = a_p - N r and dual direction r (N = active normals)
            q = len(active)
            if q == 0:
                r: tuple[float, ...] = ()
                w0, w1, w2 = a0, a1, a2
            elif q == 1:
                c0, c1, c2 = A[active[0]]
                rr = (c0 * a0 + c1 * a1 + c2 * a2) / (c0 * c0 + c1 * c1 + c2 * c2)
                r = (rr,)
                w0, w1, w2 = a0 - rr * c0, a1 - rr * c1, a2 - rr * c2
            elif q == 2:
                c0, c1, c2 = A[active[0]]
                d0, d1, d2 = A[active[1]]
                g00 = c0 * c0 + c1 * c1 + c2 * c2
                g01 = c0 * d0 + c1 * d1 + c2 * d2
                g11 = d0 * d0 + d1 * d1 + d2 * d2
                h0 = c0 * a0 + c1 * a1 + c2 * a2
                h1 = d0 * a0 + d1 * a1 + d2 * a2
                det = g00 * g11 - g01 * g01
                r0 = (h0 * g11 - g01 * h1) / det
                r1 = (g00 * h1 - g01 * h0) / det
                r = (r0, r1)
                w0 = a0 - r0 * c0 - r1 * d0
                w1 = a1 - r0 * c1 - r1 * d1
                w2 = a2 - r0 * c2 - r1 * d2
            else:  # 3 independent active normals span R^3: a_p = N r, w = 0
                c0, c1, c2 = A[active[0]]
                d0, d1, d2 = A[active[1]]
                e0, e1, e2 = A[active[2]]
                # rows of N^-1 (N = [c d e]) are (d x e, e x c, c x d) / det
                u0, u1, u2 = d1 * e2 - d2 * e1, d2 * e0 - d0 * e2, d0 * e1 - d1 * e0
                v0, v1, v2 = e1 * c2 - e2 * c1, e2 * c0 - e0 * c2, e0 * c1 - e1 * c0
                t0, t1_, t2_ = c1 * d2 - c2 * d1, c2 * d0 - c0 * d2, c0 * d1 - c1 * d0
                det = c0 * u0 + c1 * u1 + c2 * u2
                if abs(det) < 1e-12:
                    # dependent active normals (they span a plane only): the 3-variable dual
                    # step is undefined; report infeasible so the caller's slack stage (an
                    # extra variable, always well posed) solves it
                    return _new_result(
                        QPResult, ((x, y, z), tuple(active), tuple(lam), False, iterations, False)
                    )
                r = (
                    (a0 * u0 + a1 * u1 + a2 * u2) / det,
                    (a0 * v0 + a1 * v1 + a2 * v2) / det,
                    (a0 * t0 + a1 * t1_ + a2 * t2_) / det,
                )
                w0 = w1 = w2 = 0.0
            wa = w0 * a0 + w1 * a1 + w2 * a2
            s_p = a0 * x + a1 * y + a2 * z - bp
            t1 = -s_p / wa if wa > 1e-14 else math.inf
            t2 = math.inf
            kdrop = -1
            for idx in range(q):
                ri = r[idx]
                if ri > 1e-14:
                    t = lam[idx] / ri
                    if t < t2:
                        t2 = t
                        kdrop = idx
            if t1 == math.inf and t2 == math.inf:
                return _new_result(QPResult, ((x, y, z), tuple(active), tuple(lam), False, iterations, False))
            t = t1 if t1 <= t2 else t2
            if t1 != math.inf:
                x += t * w0
                y += t * w1
                z += t * w2
            for idx in range(q):
                lam[idx] -= t * r[idx]
            lam_p += t
            if t1 <= t2:
                active.append(p)
                lam.append(lam_p)
                break
            del active[kdrop]
            del lam[kdrop]
    if use_ball:
        tx, ty, tz = x + bcx, y + bcy, z + bcz
        nt2 = tx * tx + ty * ty + tz * tz
        rr = ball_r * (1.0 + 1e-12)
        if nt2 > rr * rr:
            if exact_ball:
                # ball_c is not None here (use_ball)
                return _ball_search((x0, y0, z0), A[:m0], B[:m0], ball_c, ball_r, max_iter)  # type: ignore[arg-type]
            tz = min(tz, ball_r)
            hxy = math.hypot(tx, ty)
            f = math.sqrt(max(ball_r * ball_r - tz * tz, 0.0)) / hxy if hxy > 0.0 else 0.0
            lam_out = tuple(v if v > 0.0 else 0.0 for v in lam)
            return _new_result(
                QPResult,
                ((tx * f - bcx, ty * f - bcy, tz - bcz), tuple(active), lam_out, True, iterations, True),
            )
        for i in active:
            if i >= m0:  # a tangent cut is active: put the point on the sphere itself
                x, y, z = _polish_on_ball((x0, y0, z0), (x, y, z), A, B, active, m0, (bcx, bcy, bcz), ball_r)
                break
    lam_out = tuple(v if v > 0.0 else 0.0 for v in lam)
    return _new_result(QPResult, ((x, y, z), tuple(active), lam_out, True, iterations, False))


def _polish_on_ball(
    x0: Vec3,
    x: Vec3,
    A: Sequence[Sequence[float]],
    B: Sequence[float],
    active: Sequence[int],
    m0: int,
    c: Vec3,
    r: float,
) -> Vec3:
    """The exact projection for the final active set when a ball cut is in it.

    Tangent cuts are an outer approximation: the dual loop stops once x is within
    r*(1 + 1e-12) of the sphere, but near tangency that violation (~1e-12) leaves x up to
    ~sqrt(violation * r) (1e-7) away along the sphere. With the active linear rows L as
    equalities, the exact point is the projection of x0 onto {L} ∩ sphere: the sphere point along
    x0 + c (no row), the nearest point of the circle plane ∩ sphere (one row), or the nearer of
    the two points line ∩ sphere (two rows). It replaces x only when it satisfies every original
    row and lies within 1e-6 of x (the same active set, refined); otherwise x is kept."""
    rows = [i for i in active if i < m0]
    cx, cy, cz = -c[0], -c[1], -c[2]  # sphere centre in x coordinates
    if len(rows) == 0:
        dx, dy, dz = x0[0] - cx, x0[1] - cy, x0[2] - cz
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n == 0.0:
            return x
        cand = (cx + r * dx / n, cy + r * dy / n, cz + r * dz / n)
    elif len(rows) == 1:
        a, b = A[rows[0]], B[rows[0]]
        aa = a[0] * a[0] + a[1] * a[1] + a[2] * a[2]
        s = (b - (a[0] * cx + a[1] * cy + a[2] * cz)) / aa  # circle centre q = centre + s a
        rho2 = r * r - s * s * aa
        if rho2 <= 0.0:
            return x
        qx, qy, qz = cx + s * a[0], cy + s * a[1], cz + s * a[2]
        t = (a[0] * (x0[0] - qx) + a[1] * (x0[1] - qy) + a[2] * (x0[2] - qz)) / aa
        dx, dy, dz = x0[0] - qx - t * a[0], x0[1] - qy - t * a[1], x0[2] - qz - t * a[2]
        n = math.sqrt(dx * dx + dy * dy + dz * dz)
        if n == 0.0:
            return x
        rho = math.sqrt(rho2)
        cand = (qx + rho * dx / n, qy + rho * dy / n, qz + rho * dz / n)
    elif len(rows) == 2:
        a1, a2 = A[rows[0]], A[rows[1]]
        b1, b2 = B[rows[0]], B[rows[1]]
        ux = a1[1] * a2[2] - a1[2] * a2[1]  # line direction a1 x a2
        uy = a1[2] * a2[0] - a1[0] * a2[2]
        uz = a1[0] * a2[1] - a1[1] * a2[0]
        uu = ux * ux + uy * uy + uz * uz
        if uu < 1e-18:
            return x
        # a point of the line: the current x moved onto both planes (least-norm correction)
        g11 = a1[0] * a1[0] + a1[1] * a1[1] + a1[2] * a1[2]
        g12 = a1[0] * a2[0] + a1[1] * a2[1] + a1[2] * a2[2]
        g22 = a2[0] * a2[0] + a2[1] * a2[1] + a2[2] * a2[2]
        r1 = b1 - (a1[0] * x[0] + a1[1] * x[1] + a1[2] * x[2])
        r2 = b2 - (a2[0] * x[0] + a2[1] * x[1] + a2[2] * x[2])
        det = g11 * g22 - g12 * g12
        m1 = (g22 * r1 - g12 * r2) / det
        m2 = (g11 * r2 - g12 * r1) / det
        px = x[0] + m1 * a1[0] + m2 * a2[0]
        py = x[1] + m1 * a1[1] + m2 * a2[1]
        pz = x[2] + m1 * a1[2] + m2 * a2[2]
        # |p + t u - centre|^2 = r^2
        wx, wy, wz = px - cx, py - cy, pz - cz
        bq = (wx * ux + wy * uy + wz * uz) / uu
        cq = (wx * wx + wy * wy + wz * wz - r * r) / uu
        disc = bq * bq - cq
        if disc < 0.0:
            return x
        sq = math.sqrt(disc)
        t1, t2 = -bq - sq, -bq + sq
        t = t1 if abs(t1) <= abs(t2) else t2  # the intersection nearer the current x
        cand = (px + t * ux, py + t * uy, pz + t * uz)
    else:
        return x
    ex, ey, ez = cand[0] - x[0], cand[1] - x[1], cand[2] - x[2]
    if ex * ex + ey * ey + ez * ez > 1e-12:
        return x
    for i in range(m0):
        a = A[i]
        if a[0] * cand[0] + a[1] * cand[1] + a[2] * cand[2] - B[i] < -FEAS_TOL:
            return x
    return cand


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
    x = [float(v) for v in x0]
    A = list(rows_a)
    B = list(rows_b)
    active: list[int] = []
    lam: list[float] = []
    iterations = 0
    cuts = 0
    use_ball = ball_c is not None and math.isfinite(ball_r)
    bc: Sequence[float] = ball_c if ball_c is not None else (0.0, 0.0, 0.0)  # read only when use_ball
    while True:
        # most violated inactive row
        p = -1
        worst = -FEAS_TOL
        for i in range(len(A)):
            a = A[i]
            s = -B[i]
            for k in range(n):
                s += a[k] * x[k]
            if s < worst and i not in active:
                worst = s
                p = i
        if p < 0 and use_ball and cuts < max_cuts:
            tx, ty, tz = x[0] + bc[0], x[1] + bc[1], x[2] + bc[2]
            nt = math.sqrt(tx * tx + ty * ty + tz * tz)
            if nt > ball_r * (1.0 + 1e-12) + FEAS_TOL:
                # tangent cut: -(t/|t|)^T (x + c) >= -R
                cut = [-tx / nt, -ty / nt, -tz / nt] + [0.0] * (n - 3)
                A.append(cut)
                B.append(-ball_r + (tx * bc[0] + ty * bc[1] + tz * bc[2]) / nt)
                cuts += 1
                p = len(A) - 1
        if p < 0:
            break
        iterations += 1
        if iterations > max_iter:  # cycling (degenerate rounding): accept only if nearly feasible
            worst_v = 0.0
            for i in range(len(A)):
                s = -B[i]
                for k in range(n):
                    s += A[i][k] * x[k]
                if s < worst_v:
                    worst_v = s
            if worst_v < -1e-7:
                return QPResult(tuple(x), tuple(active), tuple(lam), False, iterations)
            break
        ap = A[p]
        lam_p = 0.0
        while True:
            # primal direction z = a_p - N r, dual direction r
            if active:
                cols = [A[j] for j in active]
                r = _solve_gram(cols, ap, n)
                z = list(ap)
                for j, col in zip(r, cols):
                    for k in range(n):
                        z[k] -= j * col[k]
            else:
                r = []
                z = list(ap)
            za = 0.0
            for k in range(n):
                za += z[k] * ap[k]
            s_p = -B[p]
            for k in range(n):
                s_p += ap[k] * x[k]
            t1 = -s_p / za if za > 1e-14 else math.inf
            t2 = math.inf
            kdrop = -1
            for idx in range(len(r)):
                if r[idx] > 1e-14:
                    t = lam[idx] / r[idx]
                    if t < t2:
                        t2 = t
                        kdrop = idx
            if t1 == math.inf and t2 == math.inf:
                return QPResult(tuple(x), tuple(active), tuple(lam), False, iterations)
            t = t1 if t1 <= t2 else t2
            if t1 != math.inf:
                for k in range(n):
                    x[k] += t * z[k]
            for idx in range(len(r)):
                lam[idx] -= t * r[idx]
            lam_p += t
            if t1 <= t2:
                active.append(p)
                lam.append(lam_p)
                break
            del active[kdrop]
            del lam[kdrop]
    if use_ball:
        tx, ty, tz = x[0] + bc[0], x[1] + bc[1], x[2] + bc[2]
        nt = math.sqrt(tx * tx + ty * ty + tz * tz)
        if nt > ball_r * (1.0 + 1e-12):
            if exact_ball:
                return _ball_search(x0, rows_a, rows_b, bc, ball_r, max_iter)
            # vertical priority (PX4): keep the third component of x + c, shorten the first two
            tz = min(tz, ball_r)
            hxy = math.hypot(tx, ty)
            f = math.sqrt(max(ball_r * ball_r - tz * tz, 0.0)) / hxy if hxy > 0.0 else 0.0
            x[0], x[1], x[2] = tx * f - bc[0], ty * f - bc[1], tz - bc[2]
            lam_out = tuple(v if v > 0.0 else 0.0 for v in lam)
            return QPResult(tuple(x), tuple(active), lam_out, True, iterations, True)
    lam_out = tuple(v if v > 0.0 else 0.0 for v in lam)
    return QPResult(tuple(x), tuple(active), lam_out, True, iterations)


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
    decreases with mu, and the KKT point has |x(mu*)[:3] + c| = R (Illinois regula falsi)."""
    n = len(x0)
    m0 = len(rows_a)

    def solve(mu: float) -> tuple[list[float], QPResult, float]:
        s = math.sqrt(1.0 + mu)
        y0 = [(x0[k] - mu * c[k]) / (1.0 + mu) * s if k < 3 else x0[k] for k in range(n)]
        A2: list[list[float]] = []
        B2: list[float] = []
        for a, b in zip(rows_a, rows_b):
            a2 = [a[k] / s if k < 3 else a[k] for k in range(n)]
            na = math.sqrt(sum(v * v for v in a2))
            A2.append([v / na for v in a2])
            B2.append(b / na)
        r = project(y0, A2, B2, None, math.inf, 0, max_iter)
        x = [r.x[k] / s if k < 3 else r.x[k] for k in range(n)]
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
    lams: list[float] = []
    for j, lam_y in zip(r.active, r.multipliers):
        a = rows_a[j]
        na = math.sqrt(sum((a[k] / s if k < 3 else a[k]) ** 2 for k in range(n)))
        lams.append(lam_y / na)
    return QPResult(
        tuple(x), tuple(r.active) + (m0,), tuple(lams) + (mu * R,), r.feasible, r.iterations, False
    )
