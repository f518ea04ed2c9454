"""Tests of the exact projection (offboard.control.qp) and of the outer step's constrained
problem.

Independent evidence: scipy.optimize.minimize(method="SLSQP") on the same problem, polished by
solving the KKT system on the active set SLSQP found (x = x0 + N^T lambda, N x = b, checked for
lambda >= 0 and feasibility; at a degenerate vertex, where a further row passes within ~1e-12
of it, the cheapest KKT-valid subset of at most 3 near-active rows), so that the reference is
converged to ~1e-13; the barrier rows of
the position problem are rebuilt in the test from H'' + k1 H' + k0 H >= 0 directly.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

from offboard.control.limits import presaturate
from offboard.control.position import PositionLaw, PositionParams, position_step
from offboard.control.qp import project
from offboard.control.types import Reference, VehicleState
from offboard.frames import GRAVITY_M_S2
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, signed_distance

#: SLSQP only has to find the active set; the KKT polish below makes the reference exact
FTOL = 1e-10


def reference_projection(x0, A, b, ball=None):
    """SLSQP + KKT polish. `ball` = (c, R) for |x[:3] + c| <= R."""
    x0 = np.asarray(x0, float)
    A = np.asarray(A, float).reshape(-1, len(x0))
    b = np.asarray(b, float)
    cons = [{"type": "ineq", "fun": lambda x: A @ x - b, "jac": lambda x: A}]
    if ball is not None:
        c, R = np.asarray(ball[0], float), ball[1]
        cons.append(
            {
                "type": "ineq",
                "fun": lambda x: np.array([R * R - np.sum((x[:3] + c) ** 2)]),
                "jac": lambda x: np.concatenate([-2 * (x[:3] + c), np.zeros(len(x0) - 3)])[None, :],
            }
        )
    start = x0.copy()
    res = minimize(
        lambda x: 0.5 * np.sum((x - x0) ** 2),
        start,
        jac=lambda x: x - x0,
        constraints=cons,
        method="SLSQP",
        options={"ftol": FTOL, "maxiter": 500},
    )
    x = res.x
    if ball is not None:
        return _polish_ball(x, x0, A, b, np.asarray(ball[0], float), ball[1])
    if ball is None:
        # polish: try the active sets within a few thresholds
        for thr in (1e-9, 1e-7, 1e-5, 1e-4):
            act = np.where(A @ x - b < thr)[0]
            if len(act) == 0:
                cand = x0
            else:
                N = A[act]
                lam, cand = _kkt(N, b[act], x0)
                # a KKT point: on its rows (a dependent set can give a least-squares miss)
                if np.any(lam < -1e-12) or np.max(np.abs(N @ cand - b[act])) > 1e-12:
                    continue
            if np.all(A @ cand - b >= -1e-12):
                return cand
        # degenerate vertex (a further row passes within ~1e-12 of it, so the near-active set
        # is dependent): the KKT point of some subset of at most 3 near-active rows, checked
        # for lambda >= 0 and feasibility, the cheapest one
        best = None
        act = np.where(A @ x - b < 1e-5)[0]
        for k in range(1, min(3, len(act)) + 1):
            for sub in itertools.combinations(act, k):
                N = A[list(sub)]
                lam, cand = _kkt(N, b[list(sub)], x0)
                if (
                    np.all(lam >= -1e-12)
                    and np.max(np.abs(N @ cand - b[list(sub)])) <= 1e-12
                    and np.all(A @ cand - b >= -1e-12)
                ):
                    cost = float(np.sum((cand - x0) ** 2))
                    if best is None or cost < best[0]:
                        best = (cost, cand)
        if best is not None:
            return best[1]
    return x


def _kkt(N, b, x0):
    """Projection of x0 onto {N x = b}: lambda from (N N^T) lambda = b - N x0 (least squares),
    x = x0 + N^T lambda, with two steps of iterative refinement (ill-conditioned vertices)."""
    G = N @ N.T
    lam, *_ = np.linalg.lstsq(G, b - N @ x0, rcond=None)
    for _ in range(2):
        d, *_ = np.linalg.lstsq(G, b - N @ (x0 + N.T @ lam), rcond=None)
        lam = lam + d
    return lam, x0 + N.T @ lam


def _polish_ball(x, x0, A, b, c, R):
    """Newton on the KKT system of the active set SLSQP found (linear rows within 1e-5, ball
    within 1e-5): x - x0 - N^T lam + 2 mu (x + c) = 0, N x = b, |x + c|^2 = R^2."""
    act = np.where(A @ x - b < 1e-5)[0]
    ball_on = abs(np.linalg.norm(x + c) - R) < 1e-5
    N = A[act]
    k = len(act)
    z = np.concatenate([x, np.zeros(k), [0.0] if ball_on else []])
    for _ in range(30):
        xx, lam = z[:3], z[3 : 3 + k]
        mu = z[3 + k] if ball_on else 0.0
        F = [xx - x0 - N.T @ lam + 2 * mu * (xx + c), N @ xx - b[act]]
        Jrows = [np.hstack([np.eye(3) * (1 + 2 * mu), -N.T] + ([(2 * (xx + c))[:, None]] if ball_on else []))]
        Jrows.append(np.hstack([N, np.zeros((k, k))] + ([np.zeros((k, 1))] if ball_on else [])))
        if ball_on:
            F.append([np.sum((xx + c) ** 2) - R * R])
            Jrows.append(np.hstack([2 * (xx + c)[None, :], np.zeros((1, k)), np.zeros((1, 1))]))
        Fv = np.concatenate(F)
        # least squares: duplicated or dependent active rows make the KKT matrix singular
        dz = np.linalg.lstsq(np.vstack(Jrows), -Fv, rcond=None)[0]
        z = z + dz
        if np.max(np.abs(dz)) < 1e-15:
            break
    xx = z[:3]
    ok = (
        np.all(A @ xx - b >= -1e-10) and np.linalg.norm(xx + c) <= R * (1 + 1e-12) and np.all(z[3:] >= -1e-10)
    )
    return xx if ok else x


coord = st.floats(-5, 5)


def direction(az_step: int, el_step: int) -> np.ndarray:
    az, el = math.radians(5 * az_step), math.radians(5 * el_step)
    return np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


#: Unit normals on a 5-degree grid of azimuth/elevation. A finite set of directions keeps every
#: active set either exactly dependent or well conditioned (|det| bounded away from 0): nearly
#: coplanar normals (det ~ 1e-11) make the projection itself ill-conditioned (a 1e-12 change of
#: a row moves the answer by metres), where a 1e-8 comparison is meaningless.
normal = st.builds(direction, st.integers(0, 71), st.integers(-18, 18))


def _build_case(m, seed, tight_mask):
    """m rows around a random point xf (numpy generator seeded by hypothesis' `seed`); rows whose
    bit is set in `tight_mask` pass exactly through xf (degenerate vertices, zero slack)."""
    rng = np.random.default_rng(seed)
    xf = rng.uniform(-5.0, 5.0, 3)
    A = np.array([direction(int(rng.integers(0, 72)), int(rng.integers(-18, 19))) for _ in range(m)])
    slack = np.where([(tight_mask >> i) & 1 for i in range(m)], 0.0, rng.uniform(0.0, 3.0, m))
    b = A @ xf - slack
    return rng.uniform(-10.0, 10.0, 3), A, b


#: a feasible polyhedron (1-8 rows through or around a point xf) and a point x0 to project. The
#: structure (row count, which rows are tight) is drawn by hypothesis, the numbers by a numpy
#: generator seeded from a hypothesis-drawn seed: cheap enough for 10,000 cases in the suite.
polyhedron_case = st.builds(_build_case, st.integers(1, 8), st.integers(0, 2**32 - 1), st.integers(0, 255))


@settings(max_examples=2_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(polyhedron_case, min_size=5, max_size=5))
def test_projection_matches_slsqp(cases):
    """10,000 random feasible polyhedra (2,000 examples of 5 cases; 1-8 unit rows): the dual
    active-set projection equals the polished SLSQP projection to 1e-8 and its multipliers
    satisfy KKT."""
    for case in cases:
        _check_projection(*case)


def _check_projection(x0, A, b):
    res = project(tuple(x0), [tuple(a) for a in A], list(b))
    ref = reference_projection(x0, A, b)
    assert res.feasible
    assert np.max(np.abs(np.array(res.x) - ref)) <= 1e-8
    # stationarity: x - x0 = sum lambda_i a_i over the active rows, lambda >= 0
    g = np.array(res.x) - x0
    s = sum((mu * A[i] for i, mu in zip(res.active, res.multipliers)), np.zeros(3))
    assert np.max(np.abs(g - s)) <= 1e-9
    assert all(mu >= 0.0 for mu in res.multipliers)


@settings(max_examples=1000, deadline=None)
@given(polyhedron_case, st.floats(0.5, 6.0))
def test_projection_with_ball_matches_slsqp(case, radius):
    """Polyhedron plus the thrust ball |x + (0, 0, g)| <= R (lazy tangent cuts) against SLSQP
    with the exact nonlinear ball constraint, to 1e-8, when the intersection is non-empty."""
    x0, A, b = case
    c = np.array([0.0, 0.0, 1.0])
    # make the feasible point lie inside the ball: shift b so that x_c = -c is feasible
    b = np.minimum(b, A @ (-c) - 0.1)
    res = project(tuple(x0), [tuple(a) for a in A], list(b), (0.0, 0.0, 1.0), radius)
    ref = reference_projection(x0, A, b, (c, radius))
    assert res.feasible
    assert np.max(np.abs(np.array(res.x) - ref)) <= 1e-8


def test_contradicting_rows_are_reported_infeasible():
    """x >= 1 and -x >= 1 (x <= -1) cannot both hold: feasible is False, no exception."""
    res = project((0.0, 0.0, 0.0), [(1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)], [1.0, 1.0])
    assert res.feasible is False


def test_projection_onto_two_planes_by_hand():
    """x0 = 0 onto {x >= 1} and {y >= 2}: (1, 2, 0) with multipliers 1 and 2."""
    res = project((0.0, 0.0, 0.0), [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0)], [1.0, 2.0])
    assert res.x == pytest.approx((1.0, 2.0, 0.0), abs=1e-15)
    assert dict(zip(res.active, res.multipliers)) == pytest.approx({0: 1.0, 1: 2.0})


def test_presaturate_vertical_priority_by_hand():
    """PX4 priority: demand T = (30, 0, 30) with T_max = 20, tilt 45 deg (8 facets, direction on
    a facet normal): T_z clamps to 20, no horizontal thrust is left: T = (0, 0, 20)."""
    g = GRAVITY_M_S2
    ux, uy, uz, thr, tilt = presaturate(30.0, 0.0, 30.0 - g, 1.0, 20.0, 1.0, 8)
    assert (ux, uy, uz + g) == pytest.approx((0.0, 0.0, 20.0), abs=1e-12)
    assert thr and not tilt


def test_presaturate_tilt_limit_by_hand():
    """Demand T = (10, 0, g) within thrust: the horizontal part is cut to tan(45) cos(22.5)
    g / cos(0) along a facet normal (the inscribed polygon's apothem)."""
    g = GRAVITY_M_S2
    ux, _uy, _uz, thr, tilt = presaturate(10.0, 0.0, 0.0, 1.0, 30.0, 1.0, 8)
    assert ux == pytest.approx(g * math.cos(math.pi / 8), abs=1e-12)
    assert tilt and not thr


# ---------------------------------------------------------------------------------------------
# the outer step's full problem against SLSQP
# ---------------------------------------------------------------------------------------------


def barrier_rows_sphere(p, v, centre, D, w):
    """H = |p-o|^2 - D^2: 2 r^T u >= -2|v|^2 - 2 k1 r^T v - k0 H (unnormalised)."""
    r = np.asarray(p) - np.asarray(centre)
    v = np.asarray(v)
    k1, k0 = 2 * w, w * w
    return 2 * r, -2 * v @ v - 2 * k1 * (r @ v) - k0 * (r @ r - D * D)


def tilt_rows_test(tilt_deg, n):
    c = math.tan(math.radians(tilt_deg)) * math.cos(math.pi / n)
    rows = []
    for k in range(n):
        a = 2 * math.pi * k / n
        rows.append((np.array([-math.cos(a), -math.sin(a), c]), -c * GRAVITY_M_S2))
    return rows


@settings(max_examples=500, deadline=None)
@given(
    st.tuples(coord, coord, coord),
    st.tuples(*[st.floats(-6, 6)] * 3),
    st.lists(st.tuples(st.tuples(coord, coord, coord), st.floats(0.5, 3)), min_size=1, max_size=4),
)
def test_position_step_solves_the_stated_problem(p_offset, v, spheres):
    """position_step's u is the exact projection of the PX4-presaturated demand onto the
    barrier rows of up to 4 spheres, the tilt facets, the minimum thrust and the thrust ball,
    rebuilt independently here and solved by SLSQP (polished), whenever its stage 1 was
    feasible: feasible, no costlier than the reference, and the same point to 1e-6."""
    params = PositionParams(h_s=0.8)
    g = GRAVITY_M_S2
    p = (10.0 + p_offset[0], p_offset[1], 10.0 + p_offset[2])
    zones = [SphereZone((10.0 + c[0] * 1.5, c[1] * 1.5, 10.0 + c[2] * 1.5), r) for c, r in spheres]
    # keep p outside every zone (the geometry of a real flight)
    if any(math.dist(p, z.center_enu_m) <= z.radius_m + 0.05 for z in zones):
        return
    ref = Reference((12.0, 1.0, 10.0))
    out = position_step(VehicleState(0.0, p, v), ref, params, zones)
    if out.tilt_relaxed or out.infeasible:
        return
    t_min = g * params.thrust_min_norm / params.hover_thrust_norm
    t_max = g * params.thrust_max_norm / params.hover_thrust_norm
    d = out.accel_demand_enu_m_s2
    sat = presaturate(*d, t_min, t_max, math.tan(math.radians(params.tilt_max_deg)), params.tilt_facets)[:3]
    A, b = [], []
    for z in zones:
        a, bb = barrier_rows_sphere(p, v, z.center_enu_m, z.radius_m, params.barrier_omega_rad_s)
        n = np.linalg.norm(a)
        A.append(a / n)
        b.append(bb / n)
    for a, bb in tilt_rows_test(params.tilt_max_deg, params.tilt_facets):
        n = np.linalg.norm(a)
        A.append(a / n)
        b.append(bb / n)
    A.append(np.array([0.0, 0.0, 1.0]))
    b.append(t_min - g)
    ref_u = reference_projection(sat, A, b, (np.array([0.0, 0.0, g]), t_max))
    u = np.array(out.accel_enu_m_s2)

    # optimality: feasible (1e-9) and no costlier than the reference (1e-9); the argmin itself to
    # 1e-6, because where a zone plane is nearly tangent to the thrust ball a 1e-11 ball
    # tolerance moves the point along the small intersection circle by O(sqrt(1e-11 R))
    def cost(x: np.ndarray) -> float:
        return 0.5 * float(np.sum((x - np.array(sat)) ** 2))

    assert np.min(np.array(A) @ u - np.array(b)) >= -1e-9
    assert np.linalg.norm(u + np.array([0.0, 0.0, g])) <= t_max + 1e-9
    assert cost(u) <= cost(ref_u) + 1e-9
    assert np.max(np.abs(u - ref_u)) <= 1e-6


def test_tilt_is_relaxed_for_a_zone():
    """Hovering 1.5 m inside a 2 m sphere (0.5 m from its centre): the barrier row (w = 2) asks for
    15 m/s^2 outward, more than 45 deg of tilt gives; the step softens the tilt (tilt_relaxed,
    not infeasible), meets the zone row exactly as stated, and stays within |T| <= 2 g."""
    params = PositionParams(h_s=0.8, barrier_omega_rad_s=2.0)
    g = GRAVITY_M_S2
    zone = SphereZone((0.5, 0.0, 10.0), 2.0)
    out = position_step(
        VehicleState(0.0, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0)), Reference((0.0, 0.0, 10.0)), params, [zone]
    )
    a, bb = barrier_rows_sphere((0.0, 0.0, 10.0), (0.0, 0.0, 0.0), zone.center_enu_m, 2.0, 2.0)
    assert bb / np.linalg.norm(a) == pytest.approx(15.0)
    assert out.tilt_relaxed and not out.infeasible
    assert a @ np.array(out.accel_enu_m_s2) >= bb - 1e-9
    assert np.linalg.norm(out.thrust_enu_m_s2) <= 2 * g * (1 + 1e-9)


def test_infeasible_zone_uses_slack_and_keeps_thrust_limits():
    """0.1 m from the centre of a 2 m sphere the barrier (w = 2) asks for 79.8 m/s^2 outward, beyond any
    admissible thrust: infeasible is True, the zone slack is positive, |T| <= 2 g and
    T_z >= g t_min / t_h hold, and the command pushes outward (-x)."""
    params = PositionParams(h_s=0.8, barrier_omega_rad_s=2.0)
    g = GRAVITY_M_S2
    out = position_step(
        VehicleState(0.0, (0.0, 0.0, 10.0), (0.0, 0.0, 0.0)),
        Reference((0.0, 0.0, 10.0)),
        params,
        [SphereZone((0.1, 0.0, 10.0), 2.0, "mast")],
    )
    assert out.infeasible and out.tilt_relaxed
    assert out.zone_slack_m_s2 > 0.0
    assert "zone:mast" in out.active
    assert np.linalg.norm(out.thrust_enu_m_s2) <= 2 * g * (1 + 1e-9)
    assert out.thrust_enu_m_s2[2] >= g * 0.12 / 0.5 - 1e-9
    assert out.accel_enu_m_s2[0] < -10.0


# ---------------------------------------------------------------------------------------------
# the fast paths of the outer step (PositionLaw) against the rebuilt problem
# ---------------------------------------------------------------------------------------------


BENCH_ZONES = (
    SphereZone((6.0, 0.0, 10.0), 3.0, "sphere_a"),
    SphereZone((0.0, 6.0, 12.0), 2.5, "sphere_b"),
    CylinderZone((-5.0, -4.0), 2.0, 0.0, 30.0, "cyl"),
    PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "poly"),
)


def stage1_rows(p, v, params, zones):
    """The stage-1 rows rebuilt here: sphere barrier from H = |p-o|^2 - D^2, cylinder/prism
    barrier n^T u >= -2 w n^T v - w^2 d from the signed distance, tilt facets, minimum thrust."""
    g = GRAVITY_M_S2
    w = params.barrier_omega_rad_s
    A, b = [], []
    for z in zones:
        if isinstance(z, SphereZone):
            a, bb = barrier_rows_sphere(p, v, z.center_enu_m, z.radius_m, w)
        else:
            d, n = signed_distance(z, p)
            a, bb = np.array(n), -2 * w * float(np.dot(n, v)) - w * w * d
        nrm = np.linalg.norm(a)
        A.append(a / nrm)
        b.append(bb / nrm)
    for a, bb in tilt_rows_test(params.tilt_max_deg, params.tilt_facets):
        n = np.linalg.norm(a)
        A.append(a / n)
        b.append(bb / n)
    A.append(np.array([0.0, 0.0, 1.0]))
    b.append(g * params.thrust_min_norm / params.hover_thrust_norm - g)
    return np.array(A), np.array(b)


@settings(max_examples=400, deadline=None)
@given(
    st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(5, 14)),
    st.tuples(st.floats(-12, 12), st.floats(-12, 12), st.floats(-3, 3)),
    st.tuples(st.floats(-8, 8), st.floats(-8, 8), st.floats(5, 14)),
)
@example(
    (-2.974092951414825, -6.258543158167962, 10.155365739223598),
    (-11.352956231031735, 4.844962563334871, -0.2648661629378418),
    (-4.693898628079177, -0.5603156034788537, 13.604035860472361),
)
def test_stage1_answer_is_feasible_and_stationary(p, v, pd):
    """Whenever the step reports no relaxation, its u meets every rebuilt row (1e-9) and the
    thrust ball, and u - u_sat is a non-negative combination of the rows it reports active
    (KKT stationarity, least squares on those rows; multipliers >= -1e-9). The @example is a
    near-dependent 3-row case where the solver before the closed-form 3-row step returned a
    point 6.9 m/s^2 outside a zone row as feasible (multipliers ~1e17); it is infeasible, and
    reported so. PositionLaw.step and position_step agree exactly."""
    params = PositionParams(h_s=0.8)
    g = GRAVITY_M_S2
    st_ = VehicleState(0.0, p, v)
    ref = Reference(pd)
    out = PositionLaw(params, BENCH_ZONES).step(st_, ref)
    assert out == position_step(st_, ref, params, BENCH_ZONES)
    if out.tilt_relaxed or out.infeasible:
        return
    A, b = stage1_rows(p, v, params, BENCH_ZONES)
    u = np.array(out.accel_enu_m_s2)
    t_max = g * params.thrust_max_norm / params.hover_thrust_norm
    assert np.min(A @ u - b) >= -1e-9
    assert np.linalg.norm(u + np.array([0.0, 0.0, g])) <= t_max * (1 + 1e-9)
    sat = np.array(
        presaturate(
            *out.accel_demand_enu_m_s2,
            g * params.thrust_min_norm / params.hover_thrust_norm,
            t_max,
            math.tan(math.radians(params.tilt_max_deg)),
            params.tilt_facets,
        )[:3]
    )
    cols = []
    names = [f"zone:{z.name}" for z in BENCH_ZONES]
    for lab in out.active:
        if lab in names:
            cols.append(A[names.index(lab)])
        elif lab == "thrust_min":
            cols.append(A[-1])
        elif lab == "tilt":
            cols.extend(
                A[len(BENCH_ZONES) + k]
                for k in range(params.tilt_facets)
                if abs(A[len(BENCH_ZONES) + k] @ u - b[len(BENCH_ZONES) + k]) < 1e-7
            )
        else:  # thrust_max: the ball's inward normal at u
            t = u + np.array([0.0, 0.0, g])
            cols.append(-t / np.linalg.norm(t))
    if not cols:
        assert np.max(np.abs(u - sat)) <= 1e-12
        return
    N = np.array(cols).T
    lam, *_ = np.linalg.lstsq(N, u - sat, rcond=None)
    # the thrust ball is met through tangent cuts accepted within 1e-12 R of the ball, which
    # tilts the active normal by O(sqrt(1e-12)) against the ball's normal at u (as in
    # test_position_step_solves_the_stated_problem); linear rows alone are exact
    tol = 1e-5 if "thrust_max" in out.active else 1e-7
    scale = max(1.0, float(np.max(np.abs(lam))))
    assert np.max(np.abs(N @ lam - (u - sat))) <= tol * scale
    assert np.min(lam) >= -tol * scale


def test_ball_near_tangency_is_exact_not_cut_accurate():
    """A case hypothesis found (_build_case(6, 90, 0), R = 4.75): the tangent cuts stop within
    1e-12 of the sphere but, near tangency, 6.6e-8 from the true projection along it; the final
    polish on the exact sphere brings it to the polished SLSQP reference within 1e-8."""
    x0, A, b = _build_case(6, 90, 0)
    c = np.array([0.0, 0.0, 1.0])
    b = np.minimum(b, A @ (-c) - 0.1)
    res = project(tuple(x0), [tuple(a) for a in A], list(b), (0.0, 0.0, 1.0), 4.75)
    ref = reference_projection(x0, A, b, (c, 4.75))
    assert res.feasible
    assert np.max(np.abs(np.array(res.x) - ref)) <= 1e-8
