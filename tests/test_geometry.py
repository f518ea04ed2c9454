"""Tests of offboard.geometry: zone shapes and their exact signed distance.

Independent evidence: a brute-force reference that takes the minimum distance over the surface
pieces (side rectangles of each polygon edge, the two caps) in numpy, with the inside test done
by matplotlib's `Path.contains_points` (a separate point-in-polygon implementation); cylinders
are checked against that reference on a 4096-gon (chord error R(1 - cos(pi/4096)) < 3e-7 R);
plus hand-computed values.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st
from matplotlib.path import Path

from offboard.errors import ConfigError
from offboard.geometry import (
    CylinderZone,
    PolygonZone,
    SphereZone,
    min_clearance,
    signed_distance,
)

# ---------------------------------------------------------------------------------------------
# brute-force reference
# ---------------------------------------------------------------------------------------------


def ref_prism_sdf(verts, z_min, z_max, p):
    """Signed distance to a vertical prism by minimising over its faces (numpy)."""
    v = np.asarray(verts, dtype=float)
    a = v
    b = np.roll(v, -1, axis=0)
    d = b - a
    xy = np.asarray(p[:2], dtype=float)
    z = float(p[2])
    t = np.clip(((xy - a) * d).sum(axis=1) / (d * d).sum(axis=1), 0.0, 1.0)
    closest = a + t[:, None] * d
    zc = min(max(z, z_min), z_max)
    side = np.sqrt(((xy - closest) ** 2).sum(axis=1) + (z - zc) ** 2).min()
    inside_xy = bool(Path(v).contains_points([xy])[0])
    best = side
    if inside_xy:
        best = min(best, abs(z - z_min), abs(z - z_max))
    inside = inside_xy and z_min < z < z_max
    return -best if inside else best


def ngon(cx, cy, r, n=4096):
    ang = np.arange(n) * (2 * math.pi / n)
    return [(cx + r * math.cos(x), cy + r * math.sin(x)) for x in ang]


coord = st.floats(-20, 20, allow_nan=False)
point = st.tuples(coord, coord, coord)


@st.composite
def star_polygon(draw):
    """Random simple (star-shaped) polygon, random winding."""
    n = draw(st.integers(3, 9))
    cx = draw(st.floats(-5, 5))
    cy = draw(st.floats(-5, 5))
    angs = sorted(draw(st.lists(st.floats(0, 2 * math.pi - 1e-3), min_size=n, max_size=n, unique=True)))
    # keep vertices well separated in angle so the polygon is not degenerate
    gaps = [b - a for a, b in itertools.pairwise(angs)] + [angs[0] + 2 * math.pi - angs[-1]]
    if min(gaps) < 0.05 or max(gaps) > math.pi - 0.05:  # star-shaped about (cx, cy): simple
        angs = [i * 2 * math.pi / n for i in range(n)]
    radii = draw(st.lists(st.floats(1, 8), min_size=n, max_size=n))
    verts = [(cx + r * math.cos(a), cy + r * math.sin(a)) for r, a in zip(radii, angs)]
    if draw(st.booleans()):
        verts.reverse()
    z_min = draw(st.floats(-5, 5))
    z_max = z_min + draw(st.floats(0.5, 10))
    return PolygonZone(tuple(verts), z_min, z_max)


# ---------------------------------------------------------------------------------------------
# sphere
# ---------------------------------------------------------------------------------------------


def test_sphere_known_value():
    """Hand value: distance from (4, 0, 3) to the sphere |p| = 2 is 5 - 2 = 3, gradient (0.8, 0, 0.6)."""
    d, g = signed_distance(SphereZone((0.0, 0.0, 0.0), 2.0), (4.0, 0.0, 3.0))
    assert d == pytest.approx(3.0, abs=1e-15)
    assert g == pytest.approx((0.8, 0.0, 0.6), abs=1e-15)


def test_sphere_centre_has_defined_gradient():
    """At the centre the SDF is -R and the gradient is defined as straight up (+z)."""
    d, g = signed_distance(SphereZone((1.0, 2.0, 3.0), 5.0), (1.0, 2.0, 3.0))
    assert d == -5.0
    assert g == (0.0, 0.0, 1.0)


@settings(max_examples=300, deadline=None)
@given(point, point, st.floats(0.1, 10))
# found by a random run: the gradient's normalisation underflowed 1e-162 m from the centre
@example((0.0, 0.0, 0.0), (0.0, 0.0, 2.1e-162), 1.0)
def test_sphere_matches_analytic(c, p, r):
    """Analytic: d = |p - c| - R for random spheres and points."""
    d, g = signed_distance(SphereZone(c, r), p)
    assert d == pytest.approx(math.dist(p, c) - r, abs=1e-12)
    assert math.hypot(*g) == pytest.approx(1.0, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# cylinder
# ---------------------------------------------------------------------------------------------


def test_cylinder_known_values():
    """Hand values for the cylinder r = 1 around the z axis, z in [0, 2]: beside, above,
    beyond the rim (distance to the edge circle), inside nearer the side, inside nearer a cap."""
    cyl = CylinderZone((0.0, 0.0), 1.0, 0.0, 2.0)
    assert signed_distance(cyl, (3.0, 0.0, 1.0)) == (2.0, (1.0, 0.0, 0.0))
    assert signed_distance(cyl, (0.0, 0.5, 5.0)) == (3.0, (0.0, 0.0, 1.0))
    d, g = signed_distance(cyl, (4.0, 0.0, -4.0))
    assert d == pytest.approx(5.0, abs=1e-15)
    assert g == pytest.approx((0.6, 0.0, -0.8), abs=1e-15)
    assert signed_distance(cyl, (0.0, 0.8, 1.0))[0] == pytest.approx(-0.2, abs=1e-15)
    d, g = signed_distance(cyl, (0.0, 0.0, 1.9))
    assert d == pytest.approx(-0.1, abs=1e-15)
    assert g == (0.0, 0.0, 1.0)


def test_cylinder_axis_has_defined_gradient():
    """On the axis, mid-height, the side is nearest in every direction: gradient defined +x."""
    d, g = signed_distance(CylinderZone((2.0, 3.0), 1.0, -10.0, 10.0), (2.0, 3.0, 0.0))
    assert d == -1.0
    assert g == (1.0, 0.0, 0.0)


@settings(max_examples=150, deadline=None)
@given(st.tuples(coord, coord), st.floats(0.5, 8), st.floats(-5, 5), st.floats(0.5, 10), point)
def test_cylinder_matches_bruteforce(c, r, z_min, height, p):
    """Brute-force face minimisation on a 4096-gon approximating the circle agrees to 1e-5 m."""
    cyl = CylinderZone(c, r, z_min, z_min + height)
    d, _ = signed_distance(cyl, p)
    ref = ref_prism_sdf(ngon(c[0], c[1], r), z_min, z_min + height, p)
    assert d == pytest.approx(ref, abs=1e-5 * max(1.0, r))


# ---------------------------------------------------------------------------------------------
# polygon prism
# ---------------------------------------------------------------------------------------------

L_SHAPE = ((0.0, 0.0), (4.0, 0.0), (4.0, 1.0), (1.0, 1.0), (1.0, 4.0), (0.0, 4.0))


def test_polygon_nonconvex_known_values():
    """Hand values for an L-shaped prism (z in [0, 3]): inside near the reflex corner the
    nearest point is the vertex (1, 1); outside in the notch it is a face; beyond a convex
    corner it is the vertex (4, 0); inside a leg the nearest face is the leg's side."""
    zone = PolygonZone(L_SHAPE, 0.0, 3.0)
    d, g = signed_distance(zone, (0.8, 0.8, 1.5))
    assert d == pytest.approx(-math.sqrt(0.08), abs=1e-15)
    assert g == pytest.approx((math.sqrt(0.5), math.sqrt(0.5), 0.0), abs=1e-15)
    d, g = signed_distance(zone, (3.0, 2.5, 1.5))
    assert d == pytest.approx(1.5, abs=1e-15)
    assert g == pytest.approx((0.0, 1.0, 0.0), abs=1e-15)
    d, g = signed_distance(zone, (5.0, -1.0, 1.5))
    assert d == pytest.approx(math.sqrt(2.0), abs=1e-15)
    assert g == pytest.approx((math.sqrt(0.5), -math.sqrt(0.5), 0.0), abs=1e-15)
    d, g = signed_distance(zone, (0.5, 2.5, 1.5))
    assert d == pytest.approx(-0.5, abs=1e-15)


def test_polygon_winding_does_not_matter():
    """The same polygon listed clockwise gives the same signed distance and gradient."""
    a = PolygonZone(L_SHAPE, 0.0, 3.0)
    b = PolygonZone(tuple(reversed(L_SHAPE)), 0.0, 3.0)
    for p in [(3.0, 2.5, 1.5), (0.5, 2.7, 1.5), (0.2, 0.3, 2.9), (-1.0, 2.0, 4.0), (0.5, 0.0, 1.0)]:
        (da, ga), (db, gb) = signed_distance(a, p), signed_distance(b, p)
        assert da == pytest.approx(db, abs=1e-15)
        assert ga == pytest.approx(gb, abs=1e-15)


def test_polygon_on_boundary_gradient_is_face_normal():
    """A point exactly on a side face has distance 0 and the face's outward normal."""
    d, g = signed_distance(PolygonZone(L_SHAPE, 0.0, 3.0), (2.0, 0.0, 1.0))
    assert d == 0.0
    assert g == pytest.approx((0.0, -1.0, 0.0), abs=1e-15)


@settings(max_examples=300, deadline=None)
@given(star_polygon(), point)
def test_polygon_matches_bruteforce(zone, p):
    """Brute-force face minimisation + matplotlib point-in-polygon agree to 1e-9 m."""
    d, _ = signed_distance(zone, p)
    ref = ref_prism_sdf(zone.vertices_enu_m, zone.z_min_m, zone.z_max_m, p)
    assert d == pytest.approx(ref, abs=1e-9)


@settings(max_examples=300, deadline=None)
@given(star_polygon(), point)
def test_polygon_gradient_points_from_nearest_surface_point(zone, p):
    """The gradient is a unit vector and p - d * grad lies on the surface (reference SDF 0):
    the defining property of the gradient of an exact SDF, valid also where it is not
    differentiable (any nearest point will do)."""
    d, g = signed_distance(zone, p)
    assert math.hypot(*g) == pytest.approx(1.0, abs=1e-12)
    foot = (p[0] - d * g[0], p[1] - d * g[1], p[2] - d * g[2])
    assert ref_prism_sdf(zone.vertices_enu_m, zone.z_min_m, zone.z_max_m, foot) == pytest.approx(
        0.0, abs=1e-9
    )


@settings(max_examples=150, deadline=None)
@given(st.tuples(coord, coord), st.floats(0.5, 8), st.floats(-5, 5), st.floats(0.5, 10), point)
def test_cylinder_gradient_points_from_nearest_surface_point(c, r, z_min, height, p):
    """Cylinder gradient: unit, and p - d * grad is on the surface (analytic cylinder test)."""
    cyl = CylinderZone(c, r, z_min, z_min + height)
    d, g = signed_distance(cyl, p)
    assert math.hypot(*g) == pytest.approx(1.0, abs=1e-12)
    fx, fy, fz = p[0] - d * g[0], p[1] - d * g[1], p[2] - d * g[2]
    rho = math.hypot(fx - c[0], fy - c[1])
    on_side = abs(rho - r) < 1e-9 and z_min - 1e-9 <= fz <= z_min + height + 1e-9
    on_cap = rho <= r + 1e-9 and (abs(fz - z_min) < 1e-9 or abs(fz - z_min - height) < 1e-9)
    assert on_side or on_cap


# ---------------------------------------------------------------------------------------------
# min_clearance and validation
# ---------------------------------------------------------------------------------------------


def test_min_clearance_is_smallest_distance():
    """min over zones: spheres at distance 3 and 1 give 1; no zones give inf."""
    zones = [SphereZone((10.0, 0.0, 0.0), 7.0), SphereZone((0.0, 5.0, 0.0), 4.0)]
    assert min_clearance(zones, (0.0, 0.0, 0.0)) == pytest.approx(1.0)
    assert min_clearance([], (0.0, 0.0, 0.0)) == math.inf


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: SphereZone((0, 0, 0), 0.0), "radius_m"),
        (lambda: SphereZone((0, 0), 1.0), "center_enu_m"),
        (lambda: SphereZone((0, 0, float("nan")), 1.0), "center_enu_m[2]"),
        (lambda: CylinderZone((0, 0), -1.0, 0, 1), "radius_m"),
        (lambda: CylinderZone((0, 0), 1.0, 2, 1), "z_max_m"),
        (lambda: PolygonZone(((0, 0), (1, 0)), 0, 1), "vertices_enu_m"),
        (lambda: PolygonZone(((0, 0), (1, 1), (1, 0), (0, 1)), 0, 1), "vertices_enu_m"),
        (lambda: PolygonZone(((0, 0), (1, 0), (0, 1), (0, 0)), 0, 1), "vertices_enu_m"),
        (lambda: PolygonZone(((0, 0), (1, 0), (2, 0)), 0, 1), "vertices_enu_m"),
        (lambda: PolygonZone(((0, 0), (1, 0), ("a", 1)), 0, 1), "vertices_enu_m[2][0]"),
    ],
)
def test_invalid_zone_names_field(make, field):
    """Each invalid shape raises ConfigError naming the offending field."""
    with pytest.raises(ConfigError) as info:
        make()
    assert info.value.field == field


def test_self_intersection_message():
    """A bow-tie polygon's error says which edges cross and how to fix it."""
    with pytest.raises(ConfigError) as info:
        PolygonZone(((0, 0), (1, 1), (1, 0), (0, 1)), 0, 1)
    assert str(info.value) == (
        "vertices_enu_m: edge 0-1 crosses edge 2-3 (give a simple (non-self-intersecting) polygon)"
    )


@st.composite
def convex_polygon(draw):
    """Random convex polygon (vertices on an ellipse at sorted angles), random winding."""
    n = draw(st.integers(3, 9))
    cx, cy = draw(st.floats(-5, 5)), draw(st.floats(-5, 5))
    rx, ry = draw(st.floats(1, 8)), draw(st.floats(1, 8))
    rot = draw(st.floats(0, math.pi))
    angs = [i * 2 * math.pi / n + draw(st.floats(0, 0.5 * 2 * math.pi / n)) for i in range(n)]
    verts = []
    for a in angs:
        x, y = rx * math.cos(a), ry * math.sin(a)
        verts.append((cx + x * math.cos(rot) - y * math.sin(rot), cy + x * math.sin(rot) + y * math.cos(rot)))
    if draw(st.booleans()):
        verts.reverse()
    z_min = draw(st.floats(-5, 5))
    return PolygonZone(tuple(verts), z_min, z_min + draw(st.floats(0.5, 10)))


@settings(max_examples=300, deadline=None)
@given(convex_polygon(), point)
def test_convex_polygon_shortcut_matches_bruteforce(zone, p):
    """Convex prisms take the half-plane shortcut (zone._lines is set): distance equals the
    brute-force face minimisation (+ matplotlib inside test) to 1e-9 m, and p - d * grad lies
    on the surface."""
    assert zone._lines
    d, g = signed_distance(zone, p)
    assert d == pytest.approx(ref_prism_sdf(zone.vertices_enu_m, zone.z_min_m, zone.z_max_m, p), abs=1e-9)
    assert math.hypot(*g) == pytest.approx(1.0, abs=1e-12)
    foot = (p[0] - d * g[0], p[1] - d * g[1], p[2] - d * g[2])
    assert ref_prism_sdf(zone.vertices_enu_m, zone.z_min_m, zone.z_max_m, foot) == pytest.approx(
        0.0, abs=1e-9
    )


def test_nonconvex_polygon_has_no_shortcut():
    """The L-shaped (non-convex) prism keeps the general edge scan (no half-plane lines)."""
    assert PolygonZone(L_SHAPE, 0.0, 3.0)._lines == ()
