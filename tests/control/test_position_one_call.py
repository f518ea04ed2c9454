"""The paper's outer law in one compiled call (`rows.outer_step_kernel`, `PositionLaw.step`'s usual
step) against its separate calls.

Independent evidence: the law's function form, `position_step` (the zones prepared afresh, u* in
Python, then `_constrain`'s kernel call, the setpoint and the projection as separate calls),
compared output for output, bit for bit.
"""

from __future__ import annotations

import math
import random

from offboard.control.params import DEFAULT
from offboard.control.position import PositionLaw, position_step
from offboard.control.rows import FAST, GENERAL, INVALID, ONE_ROW, R_STATUS
from offboard.control.types import Reference, VehicleState
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, min_clearance

ZONES = (
    SphereZone((6.0, 0.0, 10.0), 3.0, "sphere_a"),
    SphereZone((0.0, 6.0, 12.0), 2.5, "sphere_b"),
    CylinderZone((-5.0, -4.0), 2.0, 0.0, 30.0, "cyl"),
    PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "poly"),
)


def _cases(n: int):
    """States near the zones with references pulling into them (shortcuts, one row, the general
    projection), some very fast (the limits), a NaN velocity and an infinite yaw."""
    rng = random.Random(8)
    out = []
    while len(out) < n:
        p = (rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(8.0, 12.0))
        if min_clearance(ZONES, p) < 0.3:
            continue
        s = 3.0 if len(out) % 7 else 12.0
        v = (rng.gauss(0.0, s), rng.gauss(0.0, s), rng.gauss(0.0, 0.5))
        if len(out) == 77:
            v = (math.nan, 0.0, 0.0)
        target = rng.choice(((8.0, 0.0, 10.0), (0.0, 8.0, 12.0), (-6.0, -5.0, 10.0), (4.0, -6.0, 10.0)))
        yaw = math.inf if len(out) == 78 else rng.uniform(-math.pi, math.pi)
        out.append(
            (VehicleState(0.01 * len(out), p, v), Reference(target, (0.5, 0.0, 0.0), (0.0, 0.1, 0.0), yaw))
        )
    return out


def _cell(fn, name: str):
    """The value a closure holds under `name` (the one-call step's result array)."""
    return fn.__closure__[fn.__code__.co_freevars.index(name)].cell_contents


def test_one_call_step_equals_the_separate_calls_output_for_output():
    """2,000 states: `PositionLaw.step`'s one-call step gives the separate-calls step's
    PositionOutput, field for field, through every status (shortcut, one row, the general
    projection with its stages, a non-finite input)."""
    params = DEFAULT.position
    law = PositionLaw(params, ZONES)
    io = _cell(law.step, "io")
    statuses = set()
    n_active = 0
    for state, ref in _cases(2000):
        got = law.step(state, ref)
        statuses.add(io[R_STATUS])
        want = position_step(state, ref, params, ZONES)
        assert got == want, (state, ref, got, want)
        n_active += len(got.active) >= 2
    assert statuses == {FAST, ONE_ROW, GENERAL, INVALID}
    assert n_active > 0  # the general projection found several active constraints


def test_the_law_and_the_controller_pickle_to_objects_that_step_the_same():
    """A PositionLaw (its one-call step a closure) and a PredictiveController of the paper's law
    survive pickle (multiprocessing, Ray) and copy.deepcopy: the copies give the originals'
    outputs."""
    import copy
    import pickle
    from dataclasses import replace

    from offboard.control.interface import PredictiveController
    from offboard.control.params import PAPER

    law = PositionLaw(DEFAULT.position, ZONES)
    ctl = PredictiveController(replace(PAPER, position=replace(PAPER.position, zone_mode="barrier")), ZONES)
    cases = _cases(50)
    for a, b in ((law, pickle.loads(pickle.dumps(law))), (law, copy.deepcopy(law))):
        assert [b.step(s, r) for s, r in cases] == [a.step(s, r) for s, r in cases]
    twin = pickle.loads(pickle.dumps(ctl))
    assert [twin.update(s, r) for s, r in cases] == [ctl.update(s, r) for s, r in cases]
