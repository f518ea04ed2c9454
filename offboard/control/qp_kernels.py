"""The exact projection's loops, compiled (`offboard.jit`): the dual active-set method of
`offboard.control.qp` for 3 variables (`_p3_kernel`: the closed forms of an active set of at most
3 rows, the lazy tilt cone, the thrust ball's tangent cuts) and for any number (`_pn_kernel`, its
Gram solve `_solve_gram_kernel`), the exact search on the ball's multiplier
(the scaling of its problem, `_bs_scale`) and the polish of a final cut onto the sphere (`_polish_kernel`). The
problem, the method and the adapters that call these: `offboard.control.qp`.
"""

from __future__ import annotations

import math

import numpy as np

from offboard.jit import njit

#: feasibility tolerance on a_i^T x - b_i (units of x)
FEAS_TOL = 1e-9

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
        if p < 0 and use_ball and cuts < max_cuts and m < A.shape[0]:  # (room: the caller's)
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
        if p < 0 and use_ball and cuts < max_cuts and m < A.shape[0]:  # (room: the caller's)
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


@njit
def _bs_scale(
    mu: float, x0: np.ndarray, A: np.ndarray, B: np.ndarray, m0: int, c: np.ndarray,
    A2: np.ndarray, B2: np.ndarray, y0: np.ndarray,
) -> None:  # fmt: skip
    """The scaled problem of `qp._ball_search` for the ball multiplier mu: rows A[:m0] with their
    first three columns divided by sqrt(1 + mu), normalised, into A2, B2; the start
    (x0[:3] - mu c) / (1 + mu) * sqrt(1 + mu) (the other components kept) into y0."""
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
        y0[kk] = (x0[kk] - mu * c[kk]) / (1.0 + mu) * s if kk < 3 else x0[kk]
