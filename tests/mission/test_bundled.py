"""Bundled missions: the package copies equal examples/missions, the paper's scenario, the
default mission's shape."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from offboard.errors import MissionError
from offboard.geometry import SphereZone
from offboard.mission import bundled_mission_names, bundled_mission_path, load_mission

ROOT = Path(__file__).resolve().parents[2]


def test_package_copies_equal_the_examples():
    """offboard/mission/bundled holds byte-identical copies of examples/missions/*.toml."""
    examples = {p.name: p.read_bytes() for p in (ROOT / "examples" / "missions").glob("*.toml")}
    assert set(examples) == {f"{n}.toml" for n in bundled_mission_names()}
    for name in bundled_mission_names():
        assert bundled_mission_path(name).read_bytes() == examples[f"{name}.toml"]


def test_bundled_names():
    """The five missions issue 4 asks for are bundled, and the two circles flown on the real PX4
    and the head-on approach (issue 10)."""
    assert bundled_mission_names() == (
        "circle",
        "circle_fast",
        "default",
        "head_on",
        "helix",
        "hover_step",
        "lemniscate",
        "paper",
    )


def test_unknown_bundled_name():
    """An unknown bundled name lists the available ones."""
    with pytest.raises(MissionError) as info:
        bundled_mission_path("nope")
    assert str(info.value) == (
        "nope: no bundled mission of that name (bundled: circle, "
        "circle_fast, default, head_on, helix, hover_step, lemniscate, "
        "paper)"
    )


def test_paper_scenario():
    """paper.toml is section 5: spheres D = 5 m at (0.9, 253, 75) and (-1, 75, 23), routing off,
    and a climbing straight line whose reference passes within D of both centres."""
    m = load_mission("paper")
    assert m.zones == (
        SphereZone((0.9, 253.0, 75.0), 5.0, "obs1"),
        SphereZone((-1.0, 75.0, 23.0), 5.0, "obs2"),
    )
    assert m.route is False and m.kind == "line"
    v = m.sample(10.0).v_enu_m_s
    assert v[2] > 0.0 and v[0] == 0.0
    for zone in m.zones:
        closest = min(math.dist(zone.center_enu_m, m.sample(t / 10).p_enu_m) for t in range(0, 701))
        assert closest < 5.0


def test_default_mission_shape():
    """default.toml: starts above (0, 0) at 5-10 m, 30-60 s, 2-3 zones, at least one detour."""
    m = load_mission("default")
    x, y, z = m.start_enu_m
    assert (x, y) == (0.0, 0.0) and 5.0 <= z <= 10.0
    assert 30.0 <= m.duration_s <= 60.0
    assert 2 <= len(m.zones) <= 3
    assert len(m.detours) >= 1
    assert all(5.0 <= w.position_enu_m[2] <= 10.0 for w in m.waypoints)
