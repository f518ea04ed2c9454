"""Fuzzing the loader: any mutation of a valid mission either loads or raises MissionError, never
another exception (a user mistake must never become a traceback)."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from offboard.errors import MissionError
from offboard.mission import VehicleLimits
from offboard.mission.loader import assemble, parse_document

ROOT = Path(__file__).resolve().parents[2]
BASES = [
    tomllib.loads((ROOT / "examples" / "missions" / f"{n}.toml").read_text())
    for n in ("default", "helix", "lemniscate", "hover_step", "paper")
]

scalars = st.one_of(
    st.booleans(),
    st.integers(-1000, 1000),
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from(["enu", "ned", "sphere", "cylinder", "polygon", "helix", "line", "hold", "land", ""]),
)
values = st.recursive(
    scalars,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5),
        st.dictionaries(
            st.sampled_from(["position_m", "kind", "center_m", "radius_m", "x"]), inner, max_size=3
        ),
    ),
    max_leaves=8,
)


def _paths(node, prefix=()):
    yield prefix
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, prefix + (k,))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, prefix + (i,))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    base=st.sampled_from(range(len(BASES))), pick=st.integers(0, 10_000), value=values, delete=st.booleans()
)
def test_mutated_missions_load_or_raise_mission_error(base, pick, value, delete):
    """Replace (or delete) one randomly chosen key or element of a bundled mission with a random
    value: the loader returns a Mission or raises MissionError, nothing else."""
    doc = copy.deepcopy(BASES[base])
    paths = [p for p in _paths(doc) if p]
    path = paths[pick % len(paths)]
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    try:
        mission = assemble(parse_document(doc, "fuzz.toml"), "fuzz.toml", VehicleLimits())
    except MissionError as exc:
        assert exc.source == "fuzz.toml" and exc.problem
        return
    assert math.isfinite(mission.duration_s)


PLAN_DOC = __import__("json").loads((Path(__file__).parent / "data" / "survey_site.plan").read_text())


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pick=st.integers(0, 10_000), value=values, delete=st.booleans())
def test_mutated_plans_load_or_raise_mission_error(pick, value, delete):
    """The same for the QGroundControl importer: one random change to the hand-written plan
    gives a Mission or a MissionError, nothing else."""
    import json

    from offboard.mission.qgc import parse_plan

    doc = copy.deepcopy(PLAN_DOC)
    paths = [p for p in _paths(doc) if p]
    path = paths[pick % len(paths)]
    parent = doc
    for key in path[:-1]:
        parent = parent[key]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value
    try:
        mission = assemble(parse_plan(json.dumps(doc), "fuzz.plan"), "fuzz.plan", VehicleLimits())
    except MissionError as exc:
        assert exc.source == "fuzz.plan" and exc.problem
        return
    assert math.isfinite(mission.duration_s)


# The long mission-loader fuzz (`pytest -m fuzz_full`, excluded by default): the same two
# properties over 10,000 mutations each (the default suite runs 300); ~1 min of CPU each, several
# minutes of wall on a loaded 2-core machine, hence their own timeout.
@pytest.mark.fuzz_full
@pytest.mark.timeout(1800)
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    base=st.sampled_from(range(len(BASES))), pick=st.integers(0, 10_000), value=values, delete=st.booleans()
)
def test_mutated_missions_load_or_raise_mission_error_full(base, pick, value, delete):
    """10,000 random changes to the bundled missions: a Mission or a MissionError, nothing else."""
    test_mutated_missions_load_or_raise_mission_error.hypothesis.inner_test(base, pick, value, delete)


@pytest.mark.fuzz_full
@pytest.mark.timeout(1800)
@settings(max_examples=10_000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pick=st.integers(0, 10_000), value=values, delete=st.booleans())
def test_mutated_plans_load_or_raise_mission_error_full(pick, value, delete):
    """10,000 random changes to the hand-written .plan: a Mission or a MissionError, nothing else."""
    test_mutated_plans_load_or_raise_mission_error.hypothesis.inner_test(pick, value, delete)
