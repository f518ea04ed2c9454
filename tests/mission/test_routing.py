"""Routing around no-fly zones: clearance on 1,000+ random layouts, head-on legs, climbs over
zones, and the segment clearance bound."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
import pytest

from offboard.errors import ConfigError
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, min_clearance
from offboard.mission import VehicleLimits
from offboard.mission.loader import MissionSpec, assemble
from offboard.mission.model import Waypoint
from offboard.mission.routing import route_leg, segment_clearance

LAYOUTS = 1000


def random_zone(rng: random.Random, cx: float, cy: float):
    kind = rng.choice(("sphere", "cylinder", "polygon"))
    if kind == "sphere":
        return SphereZone((cx, cy, rng.uniform(2.0, 14.0)), rng.uniform(1.0, 6.0), "s")
    if kind == "cylinder":
        return CylinderZone((cx, cy), rng.uniform(1.0, 6.0), 0.0, rng.uniform(6.0, 30.0), "c")
    while True:  # a random star-shaped (often non-convex) polygon
        m = rng.randint(3, 8)
        r = rng.uniform(2.0, 8.0)
        angles = sorted(rng.uniform(0.0, 2.0 * math.pi) for _ in range(m))
        verts = [
            (cx + r * rng.uniform(0.35, 1.0) * math.cos(a), cy + r * rng.uniform(0.35, 1.0) * math.sin(a))
            for a in angles
        ]
        try:
            return PolygonZone(tuple(verts), 0.0, rng.uniform(6.0, 30.0), "p")
        except ConfigError:
            continue


def random_layout(rng: random.Random):
    """1-4 zones; a leg aimed (nearly) through the first zone's centre, ends clear of every zone
    by the margin; sometimes a third waypoint so corners and holds are involved."""
    margin = rng.uniform(0.3, 2.5)
    while True:
        cx, cy = rng.uniform(-20.0, 20.0), rng.uniform(-20.0, 20.0)
        zones = [random_zone(rng, cx, cy)]
        for _ in range(rng.randint(0, 3)):
            zones.append(random_zone(rng, rng.uniform(-35.0, 35.0), rng.uniform(-35.0, 35.0)))
        zones = [
            type(z)(
                **{
                    **{f: getattr(z, f) for f in z.__dataclass_fields__ if not f.startswith("_")},
                    "name": f"z{i}",
                }
            )
            for i, z in enumerate(zones)
        ]
        ang = rng.uniform(0.0, 2.0 * math.pi)
        dist = rng.uniform(15.0, 40.0)
        off = rng.uniform(-2.0, 2.0)
        ux, uy = math.cos(ang), math.sin(ang)
        a = (cx - dist * ux - off * uy, cy - dist * uy + off * ux, rng.uniform(2.0, 16.0))
        b = (cx + dist * ux - off * uy, cy + dist * uy + off * ux, rng.uniform(2.0, 16.0))
        pts = [a, b]
        if rng.random() < 0.3:
            pts.append((rng.uniform(-40.0, 40.0), rng.uniform(-40.0, 40.0), rng.uniform(2.0, 16.0)))
        if all(min_clearance(zones, p) >= margin for p in pts):
            return zones, pts, margin


def test_routing_keeps_the_reference_clear_on_random_layouts():
    """On 1,000 routed random layouts (seeded), the smooth reference sampled every 25 ms keeps
    >= the margin (to the router's 0.1 mm + 1e-6 x length acceptance tolerance) from every zone and still ends at the last waypoint; every vertex of the routed
    polyline keeps the margin too (evidence: offboard.geometry's exact signed distances,
    independent of the router's 2-D footprint tests)."""
    rng = random.Random(20260412)
    routed = detoured = no_path = 0
    limits = VehicleLimits()
    while routed < LAYOUTS:
        zones, pts, margin = random_layout(rng)
        spec = MissionSpec(
            name="random",
            frame="enu",
            waypoints=[Waypoint(p, hold_s=0.0) for p in pts],
            waypoint_items=[f"waypoints[{i}]" for i in range(len(pts))],
            zones=zones,
            margin_m=margin,
            speed_m_s=rng.uniform(2.0, 8.0),
        )
        try:
            m = assemble(spec, "random", limits)
        except Exception as exc:  # only "no path" is acceptable, and it must stay rare
            assert "no path around" in str(exc), str(exc)
            no_path += 1
            continue
        routed += 1
        detoured += bool(m.detours)
        assert all(min_clearance(zones, p) >= margin - 1e-9 for p in m.path_enu_m)
        n = int(m.duration_s / 0.025) + 2
        worst = min(min_clearance(zones, m.sample(m.duration_s * i / (n - 1)).p_enu_m) for i in range(n))
        assert worst >= margin - 2e-4, (zones, pts, margin, worst)
        assert m.sample(m.duration_s).p_enu_m == pytest.approx(pts[-1], abs=1e-9)
    assert detoured >= LAYOUTS // 2  # the layouts do exercise the router
    assert no_path <= LAYOUTS // 20


def test_leg_aimed_through_a_centre_is_detoured_and_does_not_stall():
    """A leg aimed exactly through a sphere's centre gets a detour; the reference keeps the
    margin, reaches the goal, and never pauses except at the two ends (no stall at the zone)."""
    zone = SphereZone((20.0, 0.0, 5.0), 4.0, "ball")
    spec = MissionSpec(
        name="headon",
        frame="enu",
        waypoints=[Waypoint((0.0, 0.0, 5.0)), Waypoint((40.0, 0.0, 5.0))],
        waypoint_items=["waypoints[0]", "waypoints[1]"],
        zones=[zone],
        speed_m_s=3.0,
    )
    m = assemble(spec, "headon", VehicleLimits())
    assert len(m.detours) == 1 and m.detours[0].zones == ("ball",)
    ts = np.arange(0.0, m.duration_s, 0.01)
    refs = [m.sample(float(t)) for t in ts]
    assert min(min_clearance([zone], r.p_enu_m) for r in refs) >= 1.0
    speed = np.array([math.dist((0, 0, 0), r.v_enu_m_s) for r in refs])
    inner = (ts > 2.0) & (ts < m.duration_s - 2.0)
    assert speed[inner].min() > 0.5
    assert m.sample(m.duration_s).p_enu_m == (40.0, 0.0, 5.0)


def test_climb_over_a_cylinder_top_flies_level_after_climbing():
    """The goal is above a cylinder's footprint: no horizontal detour exists in the leg's altitude
    band, so the router climbs first and then flies level above the top."""
    zone = CylinderZone((20.0, 0.0), 5.0, 0.0, 10.0, "tank")
    pts = route_leg((0.0, 0.0, 5.0), (20.0, 0.0, 11.5), [zone], 1.0, 0.5)
    assert pts == [(0.0, 0.0, 5.0), (0.0, 0.0, 11.5), (20.0, 0.0, 11.5)]
    assert segment_clearance(pts[1], pts[2], [zone], tol_m=1e-3) == pytest.approx(1.5, abs=1e-3)


def test_vertical_leg_through_a_sphere_goes_round_it():
    """A straight climb through a sphere (start below, goal above) moves sideways, climbs beside
    the sphere and comes back: every piece keeps the margin and the goal is reached."""
    zone = SphereZone((0.0, 0.0, 10.0), 3.0, "ball")
    pts = route_leg((0.0, 0.0, 3.0), (0.0, 0.0, 17.0), [zone], 1.0, 0.5)
    assert pts[0] == (0.0, 0.0, 3.0) and pts[-1] == (0.0, 0.0, 17.0) and len(pts) == 4
    assert pts[1][2] == 3.0 and pts[2][2] == 17.0 and pts[1][:2] == pts[2][:2]
    for p0, p1 in itertools.pairwise(pts):
        assert segment_clearance(p0, p1, [zone], tol_m=1e-3) >= 1.0 - 1e-3


def test_clear_leg_is_left_alone():
    """A leg that already keeps the margin is not changed."""
    zone = SphereZone((20.0, 10.0, 5.0), 3.0, "ball")
    assert route_leg((0.0, 0.0, 5.0), (40.0, 0.0, 5.0), [zone], 1.0, 0.5) == [
        (0.0, 0.0, 5.0),
        (40.0, 0.0, 5.0),
    ]


def test_segment_clearance_matches_dense_sampling():
    """The branch-and-bound lower bound is within its tolerance of (and never above) the minimum
    over 5,000 dense samples of the exact signed distance (evidence: brute force)."""
    rng = random.Random(7)
    for _ in range(25):
        zones = [random_zone(rng, rng.uniform(-10, 10), rng.uniform(-10, 10)) for _ in range(2)]
        a = (rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(0, 20))
        b = (rng.uniform(-30, 30), rng.uniform(-30, 30), rng.uniform(0, 20))
        lb = segment_clearance(a, b, zones, tol_m=1e-3)
        dense = min(
            min_clearance(zones, tuple(a[k] + t * (b[k] - a[k]) for k in range(3)))
            for t in np.linspace(0.0, 1.0, 5001)
        )
        assert lb <= dense + 1e-9
        assert lb >= dense - 1e-3 - math.dist(a, b) / 5000
