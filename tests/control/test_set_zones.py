"""`PredictiveController.set_zones`: zones replaced in flight (a fence uploaded to the autopilot)
take effect at the next step, and the offset-free observer's state is kept.

Independent evidence: a controller built with the zone from the start and flown through the same
samples (the zone far enough away to be inactive until the switch) gives identical outputs after
the switch; the observer before and after the call is compared field by field."""

from __future__ import annotations

import math

from offboard.control.interface import PredictiveController
from offboard.control.params import DEFAULT, PAPER
from offboard.control.types import Reference, VehicleState
from offboard.geometry import CylinderZone

ZONE = CylinderZone((6.0, 0.0), 1.5, -100.0, 100.0, "new")


def _samples(n: int):
    """First 1 s hovering at the origin with the reference 0.3 m ahead (a steady error the
    observer learns from: its estimate moves away from zero), then moving +x at 1.5 m/s from
    x = 2 m towards the reference at 8 m, across the zone's edge at 4.5 m."""
    for k in range(n):
        t = 0.01 * k
        if k < 100:
            yield VehicleState(t, (0.0, 0.0, 2.0), (0.0, 0.0, 0.0)), Reference((0.3, 0.0, 2.0))
        else:
            x = 2.0 + 1.5 * (t - 1.0)
            yield VehicleState(t, (x, 0.0, 2.0), (1.5, 0.0, 0.0)), Reference((8.0, 0.0, 2.0))


def _pair(params):
    with_zone = PredictiveController(params, (ZONE,))
    late = PredictiveController(params, ())
    for ctl in (with_zone, late):
        ctl.reset()
    return with_zone, late


def test_set_zones_keeps_the_observer_and_matches_a_controller_built_with_the_zone():
    with_zone, late = _pair(DEFAULT)
    samples = list(_samples(400))
    for state, ref in samples[:100]:  # at the origin: the zone (edge at 4.5 m) is inactive
        a = with_zone.update(state, ref)
        b = late.update(state, ref)
        assert a.accel_enu_m_s2 == b.accel_enu_m_s2
        assert not any(c.startswith("zone:") for c in a.diagnostics.active_constraints)
    before = late.observer
    assert before is not None and any(abs(d) > 1e-3 for d in before.d_hat)  # it learnt something
    late.set_zones((ZONE,))
    after = late.observer
    assert (after.d_hat, after.drag, after.v_hat, after.a_hat) == (
        before.d_hat,
        before.drag,
        before.v_hat,
        before.a_hat,
    )
    assert late.zones == (ZONE,)
    active = False
    for state, ref in samples[100:]:
        a = with_zone.update(state, ref)
        b = late.update(state, ref)
        assert a.accel_enu_m_s2 == b.accel_enu_m_s2
        assert a.diagnostics.clearance_m == b.diagnostics.clearance_m
        active |= "zone:new" in b.diagnostics.active_constraints
    assert active  # the new zone's row did bind


def test_set_zones_on_the_paper_law_and_removing_zones():
    with_zone, late = _pair(PAPER)
    state = VehicleState(0.0, (3.0, 0.0, 2.0), (2.0, 0.0, 0.0))
    ref = Reference((8.0, 0.0, 2.0))
    free = late.update(state, ref)
    assert math.isinf(free.diagnostics.clearance_m)
    late.set_zones([ZONE])
    assert late.update(state, ref).accel_enu_m_s2 == with_zone.update(state, ref).accel_enu_m_s2
    assert late.update(state, ref).diagnostics.clearance_m == 1.5
    late.set_zones(())
    assert late.update(state, ref).accel_enu_m_s2 == free.accel_enu_m_s2
