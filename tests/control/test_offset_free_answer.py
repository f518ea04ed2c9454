"""The offset-free law's one-call answer (`OffsetFreeLaw.control`, what `PredictiveController.update`
runs) against its separate-calls step.

Independent evidence: a second law fed the same samples through `step`'s general branch (the
prediction, the demand, the rows and the projection as separate calls; it takes that branch because
a far-away aircraft is in its traffic picture, 1 km out, which adds no row), its answer built here
field by field as the controller interface built it before `control` existed.
"""

from __future__ import annotations

import math
import random

import numpy as np
import pytest

from offboard.control.lag_kernel import update_kernel
from offboard.control.offset_free import OffsetFreeLaw
from offboard.control.params import DEFAULT
from offboard.control.rows import FAST, GENERAL, INVALID, ONE_ROW, R_STATUS
from offboard.control.traffic import TrafficParams, TrafficTrack
from offboard.control.types import (
    AttitudeTarget,
    ControlOutput,
    Diagnostics,
    Reference,
    VehicleState,
    new_attitude_target,
)
from offboard.geometry import CylinderZone, PolygonZone, SphereZone

ZONES = (
    SphereZone((6.0, 0.0, 10.0), 3.0, "sphere_a"),
    SphereZone((0.0, 6.0, 12.0), 2.5, "sphere_b"),
    CylinderZone((-5.0, -4.0), 2.0, 0.0, 30.0, "cyl"),
    PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "poly"),
)


def _samples(n: int):
    """A circle of radius 4 m between the zones, measured with noise, every 10 ms; every 50th
    reference asks 4x the speed (the tilt limit binds), one sample carries a NaN position."""
    rng = random.Random(3)
    out = []
    for k in range(n):
        t = 0.01 * k
        w = 0.5 * (4.0 if k % 50 == 7 else 1.0)
        c, s = math.cos(0.5 * t), math.sin(0.5 * t)
        p = (4.0 * c + rng.gauss(0.0, 0.1), 4.0 * s + rng.gauss(0.0, 0.1), 10.0 + rng.gauss(0.0, 0.05))
        v = (-2.0 * s + rng.gauss(0.0, 0.1), 2.0 * c + rng.gauss(0.0, 0.1), rng.gauss(0.0, 0.05))
        if k == 333:
            p = (math.nan, p[1], p[2])
        ref = Reference(
            (4.0 * c, 4.0 * s, 10.0), (-8.0 * w * s, 8.0 * w * c, 0.0), (-c * w, -s * w, 0.0), 1.0 + 0.001 * k
        )
        out.append((VehicleState(t, p, v), ref))
    return out


def _answer_by_hand(law: OffsetFreeLaw, state: VehicleState, ref: Reference) -> ControlOutput:
    out, dist = law.step(state, ref)
    diag = Diagnostics(
        out.active,
        out.multipliers,
        out.thrust_limited,
        out.tilt_limited,
        out.tilt_relaxed,
        out.infeasible,
        out.zone_slack_m_s2,
        out.clearance_m,
        out.accel_demand_enu_m_s2,
        out.valid,
        dist,
        law.drag_estimate_per_s,
    )
    return ControlOutput(AttitudeTarget(out.q_enu_flu, out.thrust_norm), out.accel_enu_m_s2, diag)


def test_one_call_answer_equals_the_separate_calls_step_field_for_field():
    """3,000 samples: every ControlOutput of `control` equals, field for field and bit for bit,
    the separate-calls step's answer built by hand, through every status of the one-call step
    (the shortcut, one active row, the general projection, a non-finite input), and both laws'
    memories (estimates, setpoint history) end equal."""
    fast = OffsetFreeLaw(DEFAULT.position, ZONES)
    ref_law = OffsetFreeLaw(DEFAULT.position, ZONES)
    statuses: set[float] = set()
    n_valid = 0
    for state, ref in _samples(3000):
        far = TrafficTrack("traffic:far:9", (1000.0, 1000.0, 10.0), (0.0, 0.0, 0.0), state.t_s, 2.0)
        ref_law.set_traffic((far,), TrafficParams())
        got = fast.control(state, ref)
        statuses.add(fast._io[R_STATUS])
        want = _answer_by_hand(ref_law, state, ref)
        assert got == want, (state, got, want)
        assert type(got.target) is AttitudeTarget and type(got.diagnostics) is Diagnostics
        n_valid += got.diagnostics.valid
    assert statuses == {FAST, ONE_ROW, GENERAL, INVALID}
    assert n_valid == 2999
    assert np.array_equal(fast._m, ref_law._m, equal_nan=True)


def test_update_kernel_leaves_the_memory_untouched_on_a_non_finite_input():
    """A non-finite input sets the INVALID status and changes nothing of the law's memory (the
    observer is not corrupted)."""
    law = OffsetFreeLaw(DEFAULT.position, ZONES)
    for state, ref in _samples(20):
        law.control(state, ref)
    before = law._m.copy()
    w = law._work
    args = [0.3, 1.0, 2.0, 10.0, 0.0, 0.0, 0.0, 1.0, 2.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5]
    for i in range(len(args)):
        bad = list(args)
        bad[i] = math.inf if i % 2 else math.nan
        law._io[R_STATUS] = FAST
        update_kernel(law._m, w.ws, w.rows, law._io, law._ys, *bad, law._hover)
        assert law._io[R_STATUS] == INVALID, i
        assert np.array_equal(law._m, before, equal_nan=True), i


def test_new_attitude_target_is_the_constructors_object():
    """`new_attitude_target` builds an AttitudeTarget equal to the constructor's, as frozen."""
    q = (0.9, 0.1, -0.2, 0.3)
    a = new_attitude_target(q, 0.47)
    assert a == AttitudeTarget(q, 0.47) and type(a) is AttitudeTarget
    assert a.q_enu_flu is q and a.thrust_norm == 0.47
    with pytest.raises(AttributeError):
        a.thrust_norm = 0.5  # type: ignore[misc]
