"""Other aircraft as moving spheres in the position law (offboard.control.traffic).

Evidence: the static sphere row of `offboard.control.zones.zone_row` (itself checked against
the paper's equations and an independent QP), the closed-form solution of the barrier's
critically damped ODE, and point-mass flights of two vehicles whose distance is measured from
their simulated positions (not from the law)."""

from __future__ import annotations

import math

import pytest

from offboard.control.interface import PredictiveController
from offboard.control.params import PAPER
from offboard.control.position import PositionLaw
from offboard.control.traffic import (
    Y_AX,
    Y_JX,
    Y_OX,
    Y_VX,
    TrafficParams,
    TrafficTrack,
    moving_sphere_row,
    new_yield_state,
    predict_rows,
    smooth_yield,
    yield_at_rest,
    yield_offset,
)
from offboard.control.types import Reference, VehicleState
from offboard.control.zones import zone_row
from offboard.errors import ConfigError
from offboard.geometry import SphereZone


def test_a_still_track_gives_the_static_sphere_row():
    """A track that does not move is a sphere zone: the same n and b as zones.zone_row's
    barrier row for a SphereZone of radius D at the same place."""
    p, v = (3.0, -1.0, 2.0), (1.5, 0.5, -0.2)
    row = ("traffic:x", 0.0, 0.0, 2.5, 0.0, 0.0, 0.0, 2.0, 1.0)
    got = moving_sphere_row(row, p, v, omega=1.3)
    ref = zone_row(SphereZone((0.0, 0.0, 2.5), 2.0), p, v, "barrier", 0.35, 1.3, 0.0)
    assert got == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_the_row_uses_the_relative_velocity():
    """A track moving with this vehicle's velocity is a still sphere for it: the row equals the
    still sphere's row for a vehicle at rest (Galilean invariance of the relative row)."""
    p, v = (4.0, 1.0, 0.0), (2.0, -1.0, 0.5)
    moving = moving_sphere_row(("t", 0.0, 0.0, 0.0, *v, 3.0, 1.0), p, v, omega=1.0)
    still = moving_sphere_row(("t", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 3.0, 1.0), p, (0.0, 0.0, 0.0), omega=1.0)
    assert moving == pytest.approx(still, abs=1e-12)


def test_reciprocal_rows_sum_to_the_full_barrier():
    """Two cooperative vehicles (share 1/2 each) seeing each other: opposite normals and equal
    halves of the full bound, so n.(a_i - a_j) >= b_full when both rows hold."""
    pi, vi = (0.0, 0.0, 5.0), (3.0, 0.2, 0.0)
    pj, vj = (6.0, 1.0, 5.0), (-2.0, 0.0, 0.0)
    D = 3.5
    ri = moving_sphere_row(("j", *pj, *vj, D, 0.5), pi, vi, omega=1.0)
    rj = moving_sphere_row(("i", *pi, *vi, D, 0.5), pj, vj, omega=1.0)
    full = moving_sphere_row(("j", *pj, *vj, D, 1.0), pi, vi, omega=1.0)
    assert ri[:3] == pytest.approx(tuple(-x for x in rj[:3]), abs=1e-12)
    assert ri[3] == pytest.approx(rj[3]) and ri[3] + rj[3] == pytest.approx(full[3])


def test_relative_barrier_follows_its_closed_form_head_on():
    """Head-on at 10 m/s closing (non-cooperative track at -5 m/s, the vehicle at +5 m/s):
    with the acceleration held on the row's bound, H = |r|^2 - D^2 obeys H'' + 2w H' + w^2 H = 0,
    H(t) = (H0 + (H0' + w H0) t) e^{-wt}: the simulated H matches it, and the distance never
    goes below D (the barrier's braking, from an independent integration)."""
    w, D = 1.5, 3.0
    p, v = [-30.0, 0.0, 0.0], [5.0, 0.0, 0.0]
    o, vo = [0.0, 0.0, 0.0], (-5.0, 0.0, 0.0)
    dt = 1e-4
    H0 = 30.0**2 - D**2
    dH0 = 2.0 * (-30.0) * 10.0
    t, worst, max_dev = 0.0, math.inf, 0.0
    while t < 6.0:
        n0, n1, n2, b, _ = moving_sphere_row(("t", *o, *vo, D, 1.0), tuple(p), tuple(v), w)
        a = [n0 * b, n1 * b, n2 * b]  # on the bound, along n (unit): n.a = b
        # RK2 on the relative motion with the row's acceleration held over the step
        for k in range(3):
            p[k] += v[k] * dt + 0.5 * a[k] * dt * dt
            v[k] += a[k] * dt
            o[k] += vo[k] * dt
        t += dt
        r2 = sum((p[k] - o[k]) ** 2 for k in range(3))
        H = r2 - D * D
        exact = (H0 + (dH0 + w * H0) * t) * math.exp(-w * t)
        max_dev = max(max_dev, abs(H - exact) / H0)
        worst = min(worst, math.sqrt(r2))
    assert max_dev < 1e-3
    assert worst >= D - 1e-6


def test_predict_rows_moves_the_track_and_grows_its_distance_with_age():
    """A report 0.4 s old at (10, 0, 0) moving -5 m/s in x: predicted at (8, 0, 0), its required
    distance 3 + 0.5 m/s x 0.4 s = 3.2 m; a far, slow aircraft beyond the horizon gets no row."""
    near = TrafficTrack("traffic:a", (10.0, 0.0, 0.0), (-5.0, 0.0, 0.0), 1.0, 3.0, 1.0, 0.5)
    far = TrafficTrack("traffic:b", (500.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.4, 3.0, 1.0, 0.5)
    rows = predict_rows((near, far), 1.4, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), horizon_s=6.0)
    assert len(rows) == 1
    label, ox, oy, oz, *_, D, _share = rows[0]
    assert label == "traffic:a" and (ox, oy, oz) == pytest.approx((8.0, 0.0, 0.0))
    assert pytest.approx(3.2) == D


def test_yield_offset_moves_the_reference_right_of_the_line_of_sight_by_what_lacks():
    """A reference heading east (+x) at 2 m/s at an aircraft ahead on its line flying west at
    2 m/s, D = 3 m, buffer 1 m, closest approach in 2 s (within the lead): the reference moves
    south (right of east) by the whole D + buffer = 4 m; the same geometry opening (the other
    flying away faster) gives nothing; a miss of 2.5 m gives the 1.5 m that lacks."""
    row = ("t", 8.0, 0.0, 0.0, -2.0, 0.0, 0.0, 3.0, 0.5)
    ox, oy = yield_offset((row,), (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 1.0, 4.0)
    assert ox == pytest.approx(0.0, abs=1e-12) and oy == pytest.approx(-4.0)
    away = ("t", 8.0, 0.0, 0.0, 5.0, 0.0, 0.0, 3.0, 0.5)
    assert yield_offset((away,), (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 1.0, 4.0) == (0.0, 0.0)
    beside = ("t", 8.0, -2.5, 0.0, -2.0, 0.0, 0.0, 3.0, 0.5)
    ox, oy = yield_offset((beside,), (0.0, 0.0, 0.0), (2.0, 0.0, 0.0), 1.0, 4.0)
    assert math.hypot(ox, oy) == pytest.approx(1.5, rel=0.05)


def test_smooth_yield_follows_the_critically_damped_step_response_at_any_step():
    """From rest, a held target T is followed as the closed form of the critically damped filter
    of time constant tau: y = T (1 - (1 + t/tau) e^(-t/tau)), its velocity T t/tau^2 e^(-t/tau),
    acceleration T/tau^2 (1 - t/tau) e^(-t/tau) and jerk T/tau^3 (t/tau - 2) e^(-t/tau), whether
    the filter is stepped at 100 Hz or at 4 Hz (its solution is exact for a held target)."""
    tau, T = 0.8, (3.0, -2.0)
    for dt in (0.01, 0.25):
        s = new_yield_state()
        smooth_yield(s, 0.0, T[0], T[1], tau, 10.0)  # first call: the clock starts, nothing moves
        t = 0.0
        while t < 4.0 - 1e-9:
            t += dt
            assert smooth_yield(s, t, T[0], T[1], tau, 10.0)
            f = math.exp(-t / tau)
            for i in (0, 1):
                assert s[Y_OX + i] == pytest.approx(T[i] * (1.0 - (1.0 + t / tau) * f), abs=1e-12)
                assert s[Y_VX + i] == pytest.approx(T[i] * t / tau**2 * f, abs=1e-12)
                assert s[Y_AX + i] == pytest.approx(T[i] / tau**2 * (1.0 - t / tau) * f, abs=1e-12)
                assert s[Y_JX + i] == pytest.approx(T[i] / tau**3 * (t / tau - 2.0) * f, abs=1e-12)


def test_smooth_yield_caps_the_target_and_settles_back_to_no_offset():
    """A 10 m target with a 6 m cap ends at 6 m along the same direction; a zero target then
    brings the offset back to exactly zero (at rest: the reference is the mission's again);
    tau = 0 applies the target at once."""
    s = new_yield_state()
    for k in range(2001):
        smooth_yield(s, 0.01 * k, 6.0, 8.0, 0.5, 6.0)
    assert (s[Y_OX], s[Y_OX + 1]) == pytest.approx((3.6, 4.8), abs=1e-9)
    active = True
    for k in range(2001, 6001):
        active = smooth_yield(s, 0.01 * k, 0.0, 0.0, 0.5, 6.0)
    assert not active and yield_at_rest(s)
    s0 = new_yield_state()
    assert smooth_yield(s0, 0.0, 1.0, -1.0, 0.0, 6.0) and (s0[Y_OX], s0[Y_OX + 1]) == (1.0, -1.0)


def _demand_jumps(yield_smooth_s: float) -> float:
    """The largest change of the law's command between two 100 Hz steps while an aircraft's
    reports (10 Hz) jump sideways by 1 m each, over the 2 s before its row could bind (the
    default, offset-free law, as in a fleet): a point
    mass (its acceleration is the command) holding the origin, the other (D = 1 m) 10 m east
    closing at 2 m/s, reported 0.5 m and 1.5 m north of the line in turn (the reference moves
    1.5 m or 0.5 m south: what lacks to D + the 1 m buffer)."""
    from offboard.control.params import DEFAULT

    tp = TrafficParams(yield_smooth_s=yield_smooth_s)
    ctl = PredictiveController(DEFAULT)
    ref = Reference((0.0, 0.0, 5.0))
    p, v = [0.0, 0.0, 5.0], [0.0, 0.0, 0.0]
    worst, last, dt = 0.0, None, 0.01
    for k in range(200):
        t = dt * k
        tr = 0.1 * (k // 10)
        side = 1.5 if (k // 10) % 2 else 0.5
        track = TrafficTrack("traffic:x", (10.0 - 2.0 * tr, side, 5.0), (-2.0, 0.0, 0.0), tr, 1.0, 1.0)
        ctl.set_traffic([track], tp)
        out = ctl.update(VehicleState(t, tuple(p), tuple(v)), ref)
        assert "traffic:x" not in out.diagnostics.active_constraints
        a = out.accel_enu_m_s2
        for i in range(3):
            p[i] += v[i] * dt + 0.5 * a[i] * dt * dt
            v[i] += a[i] * dt
        if last is not None and k > 20:
            worst = max(worst, math.dist(a, last))
        last = a
    return worst


def test_the_smoothed_offset_keeps_the_command_continuous_when_reports_jump():
    """With the smoother the command changes by < 3 m/s^2 per step while the reports jump (the
    feed-forward acceleration steps by the target's step over tau^2); applying the offset as
    computed (yield_smooth_s = 0) makes it jump by > 10 m/s^2: the stiff tracking law's answer
    to a reference step, what set a four-vehicle crowd oscillating at the tilt limit."""
    assert _demand_jumps(1.0) < 3.0
    assert _demand_jumps(0.0) > 10.0


def test_bad_traffic_params_name_the_key():
    """A negative separation is a ConfigError naming traffic.separation_m."""
    with pytest.raises(ConfigError, match=r"traffic\.separation_m"):
        TrafficParams(separation_m=-1.0)


def _fly_pair(right_of_way: bool, duration_s: float = 14.0):
    """Two point masses (their acceleration is the law's command, at 50 Hz) swapping ends of a
    20 m line at 2 m/s, each running the paper's law with the other as a cooperative track
    (share 1/2, reports of the current sample). Returns (min distance, end positions, the y
    of vehicle 0 when the two were closest)."""
    tp = TrafficParams(separation_m=3.0, margin_m=0.0, growth_m_s=0.0, right_of_way=right_of_way)
    ctl = [PredictiveController(PAPER), PredictiveController(PAPER)]
    start = [(-10.0, 0.0, 5.0), (10.0, 0.0, 5.0)]
    goal = [(10.0, 0.0, 5.0), (-10.0, 0.0, 5.0)]
    p = [list(s) for s in start]
    v = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]]
    dt, t = 0.02, 0.0
    best, y_at_best = math.inf, 0.0
    while t < duration_s:
        acc = []
        for i in range(2):
            j = 1 - i
            ctl[i].set_traffic([TrafficTrack(f"traffic:{j}", tuple(p[j]), tuple(v[j]), t, 3.0, 0.5)], tp)
            s = min(2.0 * t, 20.0)
            d = [goal[i][k] - start[i][k] for k in range(3)]
            L = math.sqrt(sum(x * x for x in d))
            moving = s < 20.0
            ref = Reference(
                tuple(start[i][k] + d[k] * s / L for k in range(3)),
                tuple(d[k] / L * 2.0 if moving else 0.0 for k in range(3)),
            )
            out = ctl[i].update(VehicleState(t, tuple(p[i]), tuple(v[i])), ref)
            acc.append(out.accel_enu_m_s2)
        for i in range(2):
            for k in range(3):
                p[i][k] += v[i][k] * dt + 0.5 * acc[i][k] * dt * dt
                v[i][k] += acc[i][k] * dt
        t += dt
        dist = math.dist(p[0], p[1])
        if dist < best:
            best, y_at_best = dist, p[0][1]
    return best, p, y_at_best


def test_head_on_pair_keeps_separation_and_passes_left_to_left():
    """The symmetric swap of two cooperative vehicles: never closer than 3 m (measured on the
    simulated positions), both reach their goals within 0.2 m (no deadlock), and vehicle 0
    (flying east) passed on the south side (it yielded to its right, as did vehicle 1)."""
    best, p, y0 = _fly_pair(right_of_way=True, duration_s=20.0)
    assert best >= 3.0 - 1e-3
    assert math.dist(p[0], (10.0, 0.0, 5.0)) < 0.2 and math.dist(p[1], (-10.0, 0.0, 5.0)) < 0.2
    assert y0 < -0.5


def test_without_the_right_of_way_rule_the_symmetric_swap_deadlocks():
    """The same swap with right_of_way off: the rows alone keep the distance but the vehicles stop
    facing each other on the line (neither reaches its goal): the rule is what resolves it."""
    best, p, _ = _fly_pair(right_of_way=False, duration_s=20.0)
    assert best >= 3.0 - 1e-3
    assert math.dist(p[0], (10.0, 0.0, 5.0)) > 5.0


def test_position_law_without_traffic_is_unchanged():
    """PositionLaw.step with no traffic and with an empty traffic tuple give the same output."""
    law = PositionLaw(PAPER.position)
    s = VehicleState(0.0, (1.0, 2.0, 3.0), (0.5, 0.0, 0.0))
    r = Reference((0.0, 0.0, 3.0))
    assert law.step(s, r) == law.step(s, r, ())


@pytest.mark.parametrize("law", ["offset_free", "paper"])
def test_a_new_report_replaces_the_packed_tracks_and_the_same_records_reuse_them(law):
    """The law packs the tracks for its compiled rows once per set of records: handing over the
    same records again reuses the pack, and a new record (a new report, the same label) is
    flown from at once. Evidence: a controller that first saw the old report and then the new
    one gives, step for step, the output of a controller that only ever saw the new one (a
    stale pack would fly the old track, 3 m off), and the pack object is kept only while the
    records are the same. (Both controllers fly the same steps: the laws keep state.)"""
    from offboard.control.params import DEFAULT

    params = DEFAULT if law == "offset_free" else PAPER
    tp = TrafficParams()
    old = TrafficTrack("traffic:x", (6.0, 0.5, 5.0), (-2.0, 0.0, 0.0), 0.0, 4.0, 1.0)
    new = TrafficTrack("traffic:x", (6.0, 3.5, 5.0), (-2.0, 0.0, 0.0), 0.0, 4.0, 1.0)
    seen_both, seen_new = PredictiveController(params), PredictiveController(params)
    ref = Reference((2.0, 0.0, 5.0), (1.0, 0.0, 0.0))

    def packed(ctl):
        return ctl._of._packed if ctl._of is not None else ctl._packed

    seen_both.set_traffic([old], tp)
    before = packed(seen_both)
    seen_both.set_traffic([old], tp)
    assert packed(seen_both) is before  # the same record: the pack is reused
    seen_both.set_traffic([new], tp)
    assert packed(seen_both) is not before
    for k in range(20):
        s = VehicleState(0.01 * k, (0.01 * k, 0.0, 5.0), (1.0, 0.0, 0.0))
        seen_both.set_traffic([new], tp)
        seen_new.set_traffic([new], tp)
        a, b = seen_both.update(s, ref), seen_new.update(s, ref)
        assert a.accel_enu_m_s2 == b.accel_enu_m_s2
        assert a.diagnostics.active_constraints == b.diagnostics.active_constraints
