"""No-fly zones as linear constraints on the commanded acceleration u (ENU, m/s^2).

Every constraint is returned as a unit normal n and a bound b meaning n^T u >= b, so that the
exact projection in `offboard.control.qp` works on rows of one scale (m/s^2). Two forms:

``one_step`` (the paper, eq. 10-15). The zone must not contain the one-step prediction
p(t+h) = p + h v + (h^2/2) u.
  * Sphere (centre o, radius D): with r = p + h v - o, |r + (h^2/2) u|^2 >= D^2 linearised at
    u = 0 (eq. 14; the dropped (h^4/4)|u|^2 term makes it conservative) is
    h^2 r^T u >= D^2 - |r|^2  (eq. 15), i.e. n = r/|r|, b = (D^2 - |r|^2) / (h^2 |r|).
  * Cylinder / polygon prism: the same idea through the signed distance d and its outward
    gradient n at p + h v: d + (h^2/2) n^T u >= 0, i.e. b = -2 d / h^2.

``barrier`` (exponential control barrier function of relative degree 2, docs/DESIGN.md sec. 3):
H'' + k1 H' + k0 H >= 0 with k0 = w^2, k1 = 2 w (a critically damped "braking" response of
rate w = `barrier_omega_rad_s`); linear in u because H'' contains u.
  * Sphere: H = |p - o|^2 - D^2 (squared distance), H' = 2 r^T v, H'' = 2|v|^2 + 2 r^T u with
    r = p - o:  n = r/|r|, b = -(2|v|^2 + 2 k1 r^T v + k0 H) / (2 |r|).
  * Cylinder / polygon prism: H = d (signed distance), H' = n^T v, H'' = n^T u + v^T (hess d) v;
    the curvature term is >= 0 for convex shapes (the distance to a convex set is convex) and is
    dropped, which is conservative for convex zones; for non-convex polygons it is an
    approximation near the reflex corners. n^T u >= -k1 n^T v - k0 d.

`zone_margin_m` inflates every zone (D -> D + margin, d -> d - margin).

A point exactly at a sphere's centre (|r| = 0) uses n = +z and a large bound (the constraint
is then infeasible and the slack stage of the projection takes over).
Pure functions of (state, params): no clocks, no I/O.
"""

from __future__ import annotations

import math

from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone, signed_distance

ZONE_MODES = ("barrier", "one_step")

_TINY = 1e-9


def zone_row(
    zone: Zone,
    p: tuple[float, float, float],
    v: tuple[float, float, float],
    mode: str,
    h_s: float,
    omega: float,
    margin_m: float,
) -> tuple[float, float, float, float, float]:
    """(nx, ny, nz, b, d_m) for one zone: n^T u >= b, and the zone's current signed distance d_m
    (at p, including the margin)."""
    px, py, pz = p
    vx, vy, vz = v
    if type(zone) is SphereZone:
        ox, oy, oz = zone.center_enu_m
        D = zone.radius_m + margin_m
        rx, ry, rz = px - ox, py - oy, pz - oz
        dist = math.sqrt(rx * rx + ry * ry + rz * rz)
        if mode == "one_step":
            qx, qy, qz = rx + h_s * vx, ry + h_s * vy, rz + h_s * vz
            nq2 = qx * qx + qy * qy + qz * qz
            nq = math.sqrt(nq2)
            if nq < _TINY:
                return 0.0, 0.0, 1.0, D * D / (h_s * h_s * _TINY), dist - D
            return qx / nq, qy / nq, qz / nq, (D * D - nq2) / (h_s * h_s * nq), dist - D
        if dist < _TINY:
            return 0.0, 0.0, 1.0, 1.0 / _TINY, dist - D
        k1 = 2.0 * omega
        k0 = omega * omega
        H = dist * dist - D * D
        rv = rx * vx + ry * vy + rz * vz
        b = -(2.0 * (vx * vx + vy * vy + vz * vz) + 2.0 * k1 * rv + k0 * H) / (2.0 * dist)
        return rx / dist, ry / dist, rz / dist, b, dist - D
    if mode == "one_step":
        d, (nx, ny, nz) = signed_distance(zone, (px + h_s * vx, py + h_s * vy, pz + h_s * vz))
        d_now = signed_distance(zone, p)[0] - margin_m
        return nx, ny, nz, -2.0 * (d - margin_m) / (h_s * h_s), d_now
    d, (nx, ny, nz) = signed_distance(zone, p)
    d -= margin_m
    b = -2.0 * omega * (nx * vx + ny * vy + nz * vz) - omega * omega * d
    return nx, ny, nz, b, d


__all__ = ["ZONE_MODES", "CylinderZone", "PolygonZone", "SphereZone", "zone_row"]
