"""Tests of the zone constraint rows (offboard.control.zones), against hand-derived values of
the paper's eq. 15 and of the exponential barrier H'' + k1 H' + k0 H >= 0."""

from __future__ import annotations

import math

import pytest

from offboard.control.zones import zone_row
from offboard.geometry import CylinderZone, PolygonZone, SphereZone


def test_one_step_sphere_is_eq_15():
    """Eq. 15 by hand: o = 0, D = 1, p = (2, 0, 0), v = (-1, 0, 0), h = 0.5: r = p + h v =
    (1.5, 0, 0), M = h^2 r, D^2 - N = 1 - 2.25: row (1, 0, 0), b = -1.25 / (0.25 * 1.5)."""
    nx, ny, nz, b, d = zone_row(
        SphereZone((0.0, 0.0, 0.0), 1.0), (2.0, 0.0, 0.0), (-1.0, 0.0, 0.0), "one_step", 0.5, 2.0, 0.0
    )
    assert (nx, ny, nz) == (1.0, 0.0, 0.0)
    assert b == pytest.approx(-1.25 / 0.375, abs=1e-12)
    assert d == 1.0


def test_barrier_sphere_by_hand():
    """Barrier, w = 2: p = (3, 0, 0), v = (-2, 1, 0), D = 1: H = 8, H' = -12, H'' = 10 + 6 u_x:
    10 + 6 u_x - 48 + 32 >= 0, i.e. u_x >= 1 (row (1, 0, 0), b = 1)."""
    nx, ny, nz, b, d = zone_row(
        SphereZone((0.0, 0.0, 0.0), 1.0), (3.0, 0.0, 0.0), (-2.0, 1.0, 0.0), "barrier", 0.8, 2.0, 0.0
    )
    assert (nx, ny, nz) == (1.0, 0.0, 0.0)
    assert b == pytest.approx(1.0, abs=1e-12)
    assert d == 2.0


def test_barrier_cylinder_by_hand():
    """Barrier on the signed distance of a cylinder (r = 1 about the z axis): p = (3, 0, 5),
    v = (-1, 0, 0), w = 2, margin 0.5: d = 1.5, n = (1, 0, 0), b = -2 w n.v - w^2 d = 4 - 6 = -2."""
    nx, ny, nz, b, d = zone_row(
        CylinderZone((0.0, 0.0), 1.0, 0.0, 10.0), (3.0, 0.0, 5.0), (-1.0, 0.0, 0.0), "barrier", 0.8, 2.0, 0.5
    )
    assert (nx, ny, nz) == (1.0, 0.0, 0.0)
    assert b == pytest.approx(-2.0, abs=1e-12)
    assert d == 1.5


def test_one_step_polygon_by_hand():
    """One-step on a box prism x in [0, 1]: p = (3, 0.5, 1), v = (-2, 0, 0), h = 0.5: the
    predicted point (2, 0.5, 1) is 1 m from the face x = 1, so b = -2 * 1 / 0.25 = -8."""
    box = PolygonZone(((0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)), 0.0, 2.0)
    nx, ny, nz, b, d = zone_row(box, (3.0, 0.5, 1.0), (-2.0, 0.0, 0.0), "one_step", 0.5, 2.0, 0.0)
    assert (nx, ny, nz) == pytest.approx((1.0, 0.0, 0.0), abs=1e-15)
    assert b == pytest.approx(-8.0, abs=1e-12)
    assert d == pytest.approx(2.0)


def test_sphere_centre_gives_finite_row():
    """At a sphere's centre the row is finite (normal +z) so the projection can use slack."""
    row = zone_row(
        SphereZone((0.0, 0.0, 0.0), 2.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), "barrier", 0.8, 2.0, 0.0
    )
    assert row[:3] == (0.0, 0.0, 1.0)
    assert all(math.isfinite(x) for x in row)
