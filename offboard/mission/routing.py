"""Routing: re-route the legs of a waypoint mission around no-fly zones before flight.

The reference must keep at least ``margin_m`` from every zone; the controller's constraint is the
safety net, not the planner. Each leg A -> B that comes closer than the margin is replaced by a
shortest path in a **2.5-D visibility graph**:

* Every zone whose height band, grown by the clearance ``r``, overlaps the leg's altitude band
  [min(z_A, z_B), max(z_A, z_B)] becomes a horizontal *footprint*: a cylinder its disc of radius
  R + r, a polygon prism its polygon grown by r, a sphere the disc of radius
  sqrt((R + r)^2 - dz^2), dz being the vertical distance from the sphere's centre to the leg's
  altitude band (the widest cross-section the leg can meet). Zones outside the band are at least r
  away vertically and are ignored.
* Graph nodes sit on polygons *circumscribed* about the grown footprints (12 per disc; around
  polygon corners, arcs split into steps of at most 30 deg), so an edge between neighbouring nodes
  is tangent to the grown footprint: a tangent detour. Edges are kept when the 2-D segment keeps
  >= r from every footprint (exact segment-disc and segment-polygon distances).
* A* (Euclidean heuristic) finds the shortest horizontal path; the altitude then varies linearly
  with the horizontal distance flown, from z_A to z_B.

A point whose horizontal distance to a footprint is >= r, and whose altitude lies in the leg's
band, is >= r from the zone in 3-D, so the routed polyline clears every zone by >= r by
construction. The router first tries r = margin + corner allowance (room for the trajectory to
round the detour's corners), then r = margin. If a leg's end lies inside a footprint (e.g. a
climb straight over a zone) it tries "climb or descend first, then fly level" and "fly level
first, then climb or descend", and last "fly level to a node beside the footprints, climb or
descend there, fly level to the goal" (a vertical leg through a zone). When nothing works the
mission is rejected: the zones leave no path.

A leg aimed straight through a zone's centre gets a detour like any other (the graph has nodes on
both sides and A* picks the shorter, ties broken by node order), so the reference never drives
the vehicle into a zone's boundary and leaves it to the controller to slide off.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence
from dataclasses import dataclass

from offboard.frames import Vec3, vec3
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone, min_clearance, signed_distance

Vec2 = tuple[float, float]

_DISC_NODES = 12
_MAX_ARC_STEP = math.pi / 6.0
_GROW = 1.0 + 1e-6  # nodes sit a hair outside the grown footprint
_TOL = 1e-9


class NoPathError(Exception):
    """No route around the zones (carries the names of the zones in the way, and, once `route`
    has seen it, the index of the leg: -1 before)."""

    def __init__(self, zone_names: Sequence[str], leg: int = -1) -> None:
        self.zone_names = tuple(zone_names)
        self.leg = leg
        super().__init__(", ".join(zone_names))


@dataclass(frozen=True, slots=True)
class Detour:
    """A re-routed mission leg: the leg from waypoint `leg` to `leg + 1` (0-based) came closer than
    the margin to `zones` (names) and now flies through `points_enu_m` instead, `added_length_m`
    longer."""

    leg: int
    zones: tuple[str, ...]
    points_enu_m: tuple[Vec3, ...]
    added_length_m: float


# ---------------------------------------------------------------------------------------------
# 3-D clearance of a segment (branch and bound on the 1-Lipschitz signed distance)
# ---------------------------------------------------------------------------------------------


def segment_clearance(
    a: Sequence[float],
    b: Sequence[float],
    zones: Sequence[Zone],
    tol_m: float = 0.005,
    target_m: float | None = None,
) -> float:
    """Lower bound (within `tol_m`) of the smallest signed distance from the segment a-b to
    `zones`. With `target_m` it answers "is the segment clear of target_m?" and stops early: the
    result is < target_m when some point of the segment is closer than target_m, and >= target_m
    when every point keeps at least target_m - tol_t (tol_t = 1e-4 m + 1e-6 of the length; a
    segment hugging a zone at exactly the target distance would otherwise never finish)."""
    if not zones:
        return math.inf
    dx, dy, dz = b[0] - a[0], b[1] - a[1], b[2] - a[2]
    length = math.sqrt(dx * dx + dy * dy + dz * dz)

    def f(t: float) -> float:
        return min_clearance(zones, (a[0] + t * dx, a[1] + t * dy, a[2] + t * dz))

    d0, d1 = f(0.0), f(1.0)
    best = min(d0, d1)
    if length == 0.0:
        return best
    heap = [(0.5 * (d0 + d1 - length), 0.0, 1.0, d0, d1)]
    tol_t = 1e-4 + 1e-6 * length
    while heap:
        lb, t0, t1, e0, e1 = heapq.heappop(heap)
        if target_m is not None:
            if best < target_m:
                return best
            if lb >= target_m - tol_t:
                return max(lb, target_m)
        if lb >= best - tol_m:
            return lb
        tm = 0.5 * (t0 + t1)
        em = f(tm)
        best = min(best, em)
        half = length * (tm - t0)
        heapq.heappush(heap, (0.5 * (e0 + em - half), t0, tm, e0, em))
        heapq.heappush(heap, (0.5 * (em + e1 - half), tm, t1, em, e1))
    return best


# ---------------------------------------------------------------------------------------------
# 2-D footprints
# ---------------------------------------------------------------------------------------------


def _point_seg_dist2(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    dx, dy = bx - ax, by - ay
    l2 = dx * dx + dy * dy
    if l2 <= 0.0:
        return (px - ax) ** 2 + (py - ay) ** 2
    t = ((px - ax) * dx + (py - ay) * dy) / l2
    t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
    ex, ey = px - ax - t * dx, py - ay - t * dy
    return ex * ex + ey * ey


def _orient(ax: float, ay: float, bx: float, by: float, cx: float, cy: float) -> float:
    return (bx - ax) * (cy - ay) - (by - ay) * (cx - ax)


def _segs_intersect(a: Vec2, b: Vec2, c: Vec2, d: Vec2) -> bool:
    o1 = _orient(a[0], a[1], b[0], b[1], c[0], c[1])
    o2 = _orient(a[0], a[1], b[0], b[1], d[0], d[1])
    o3 = _orient(c[0], c[1], d[0], d[1], a[0], a[1])
    o4 = _orient(c[0], c[1], d[0], d[1], b[0], b[1])
    return (o1 > 0) != (o2 > 0) and (o3 > 0) != (o4 > 0) and o1 != 0 and o2 != 0 and o3 != 0 and o4 != 0


class _Disc:
    __slots__ = ("box", "cx", "cy", "name", "rad")

    def __init__(self, cx: float, cy: float, rad: float, name: str) -> None:
        self.cx, self.cy, self.rad, self.name = cx, cy, rad, name
        self.box = (cx - rad, cy - rad, cx + rad, cy + rad)

    def point_clear(self, x: float, y: float) -> bool:
        return (x - self.cx) ** 2 + (y - self.cy) ** 2 >= (self.rad * (1.0 - _TOL)) ** 2

    def seg_clear(self, a: Vec2, b: Vec2) -> bool:
        return _point_seg_dist2(self.cx, self.cy, a[0], a[1], b[0], b[1]) >= (self.rad * (1.0 - _TOL)) ** 2

    def nodes(self) -> list[Vec2]:
        rr = self.rad / math.cos(math.pi / _DISC_NODES) * _GROW
        return [
            (
                self.cx + rr * math.cos(2.0 * math.pi * (k + 0.5) / _DISC_NODES),
                self.cy + rr * math.sin(2.0 * math.pi * (k + 0.5) / _DISC_NODES),
            )
            for k in range(_DISC_NODES)
        ]


def _convex_hull(points: Sequence[Vec2]) -> list[Vec2]:
    pts = sorted(set(points))
    if len(pts) <= 2:
        return pts
    lower: list[Vec2] = []
    for p in pts:
        while len(lower) >= 2 and _orient(*lower[-2], *lower[-1], *p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[Vec2] = []
    for p in reversed(pts):
        while len(upper) >= 2 and _orient(*upper[-2], *upper[-1], *p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]  # counter-clockwise


def _arc_nodes(v: Vec2, n_in: Vec2, n_out: Vec2, r: float) -> list[Vec2]:
    """Vertices of the polyline circumscribed about the arc of radius r around v from outward
    normal n_in to n_out (counter-clockwise turn)."""
    a0 = math.atan2(n_in[1], n_in[0])
    turn = (math.atan2(n_out[1], n_out[0]) - a0) % (2.0 * math.pi)
    k = max(1, math.ceil(turn / _MAX_ARC_STEP - 1e-9))
    step = turn / k
    rr = r / math.cos(0.5 * step) * _GROW
    return [
        (v[0] + rr * math.cos(a0 + (j + 0.5) * step), v[1] + rr * math.sin(a0 + (j + 0.5) * step))
        for j in range(k)
    ]


def _outward_normal_ccw(a: Vec2, b: Vec2) -> Vec2:
    dx, dy = b[0] - a[0], b[1] - a[1]
    ln = math.hypot(dx, dy)
    return (dy / ln, -dx / ln)


class _Poly:
    __slots__ = ("_edges", "box", "name", "r", "verts")

    def __init__(self, verts: Sequence[Vec2], r: float, name: str) -> None:
        area2 = sum(
            verts[i][0] * verts[(i + 1) % len(verts)][1] - verts[(i + 1) % len(verts)][0] * verts[i][1]
            for i in range(len(verts))
        )
        self.verts = list(verts) if area2 > 0 else list(reversed(verts))
        self.r, self.name = r, name
        xs = [v[0] for v in verts]
        ys = [v[1] for v in verts]
        self.box = (min(xs) - r, min(ys) - r, max(xs) + r, max(ys) + r)
        n = len(self.verts)
        self._edges = [(self.verts[i], self.verts[(i + 1) % n]) for i in range(n)]

    def _inside(self, x: float, y: float) -> bool:
        inside = False
        for (ax, ay), (bx, by) in self._edges:
            if (ay > y) != (by > y) and x < ax + (y - ay) * (bx - ax) / (by - ay):
                inside = not inside
        return inside

    def point_clear(self, x: float, y: float) -> bool:
        if self._inside(x, y):
            return False
        lim = (self.r * (1.0 - _TOL)) ** 2
        return all(_point_seg_dist2(x, y, a[0], a[1], b[0], b[1]) >= lim for a, b in self._edges)

    def seg_clear(self, a: Vec2, b: Vec2) -> bool:
        if self._inside(a[0], a[1]):
            return False
        lim = (self.r * (1.0 - _TOL)) ** 2
        for c, d in self._edges:
            if _segs_intersect(a, b, c, d):
                return False
            if (
                _point_seg_dist2(c[0], c[1], a[0], a[1], b[0], b[1]) < lim
                or _point_seg_dist2(a[0], a[1], c[0], c[1], d[0], d[1]) < lim
                or _point_seg_dist2(b[0], b[1], c[0], c[1], d[0], d[1]) < lim
            ):
                return False
        return True

    def nodes(self) -> list[Vec2]:
        out: list[Vec2] = []
        hull = _convex_hull(self.verts)
        m = len(hull)
        for i in range(m):
            out += _arc_nodes(
                hull[i],
                _outward_normal_ccw(hull[i - 1], hull[i]),
                _outward_normal_ccw(hull[i], hull[(i + 1) % m]),
                self.r,
            )
        hull_set = set(hull)
        n = len(self.verts)
        for i in range(n):  # convex corners inside pockets (for ends that lie in a pocket)
            p, v, q = self.verts[i - 1], self.verts[i], self.verts[(i + 1) % n]
            if v not in hull_set and _orient(*p, *v, *q) > 0:
                out += _arc_nodes(v, _outward_normal_ccw(p, v), _outward_normal_ccw(v, q), self.r)
        return out


def _footprints(zones: Sequence[Zone], z_lo: float, z_hi: float, r: float) -> list[_Disc | _Poly]:
    out: list[_Disc | _Poly] = []
    for i, zone in enumerate(zones):
        name = zone.name or f"zones[{i}]"
        if isinstance(zone, SphereZone):
            cx, cy, cz = zone.center_enu_m
            dz = 0.0 if z_lo <= cz <= z_hi else min(abs(z_lo - cz), abs(z_hi - cz))
            rad2 = (zone.radius_m + r) ** 2 - dz * dz
            if rad2 > 0.0:
                out.append(_Disc(cx, cy, math.sqrt(rad2), name))
        elif isinstance(zone, CylinderZone):
            if z_hi > zone.z_min_m - r and z_lo < zone.z_max_m + r:
                out.append(_Disc(zone.center_enu_m[0], zone.center_enu_m[1], zone.radius_m + r, name))
        elif isinstance(zone, PolygonZone):
            if z_hi > zone.z_min_m - r and z_lo < zone.z_max_m + r:
                out.append(_Poly(zone.vertices_enu_m, r, name))
        else:  # pragma: no cover - the loader builds only these
            raise TypeError(f"not a zone: {zone!r}")
    return out


def _seg_visible(a: Vec2, b: Vec2, fps: Sequence[_Disc | _Poly]) -> bool:
    lo_x, hi_x = min(a[0], b[0]), max(a[0], b[0])
    lo_y, hi_y = min(a[1], b[1]), max(a[1], b[1])
    for fp in fps:
        x0, y0, x1, y1 = fp.box
        if hi_x < x0 or lo_x > x1 or hi_y < y0 or lo_y > y1:
            continue
        if not fp.seg_clear(a, b):
            return False
    return True


def plan_2d(a: Vec2, b: Vec2, fps: Sequence[_Disc | _Poly]) -> list[Vec2] | None:
    """Shortest visibility-graph path from a to b around the footprints, or None."""
    if not all(fp.point_clear(*a) and fp.point_clear(*b) for fp in fps):
        return None
    if _seg_visible(a, b, fps):
        return [a, b]
    nodes: list[Vec2] = [a, b]
    for fp in fps:
        for p in fp.nodes():
            if all(other.point_clear(*p) for other in fps):
                nodes.append(p)
    goal = 1
    dist = {0: 0.0}
    parent: dict[int, int] = {}
    closed: set[int] = set()
    heap = [(math.dist(a, b), 0.0, 0)]
    while heap:
        _, g, u = heapq.heappop(heap)
        if u in closed:
            continue
        if u == goal:
            path = [u]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return [nodes[i] for i in reversed(path)]
        closed.add(u)
        pu = nodes[u]
        for v in range(len(nodes)):
            if v in closed or v == u:
                continue
            pv = nodes[v]
            ng = g + math.dist(pu, pv)
            if ng >= dist.get(v, math.inf):
                continue
            if not _seg_visible(pu, pv, fps):
                continue
            dist[v] = ng
            parent[v] = u
            heapq.heappush(heap, (ng + math.dist(pv, b), ng, v))
    return None


def _lift(path2: Sequence[Vec2], za: float, zb: float) -> list[Vec3]:
    """3-D points along a 2-D path, altitude linear in the horizontal distance flown."""
    total = sum(math.dist(path2[i], path2[i + 1]) for i in range(len(path2) - 1))
    out: list[Vec3] = []
    run = 0.0
    for i, p in enumerate(path2):
        if i:
            run += math.dist(path2[i - 1], p)
        frac = run / total if total > 0.0 else (0.0 if i == 0 else 1.0)
        out.append((p[0], p[1], za + (zb - za) * frac))
    return out


def _plan_25d(a: Vec3, b: Vec3, zones: Sequence[Zone], r: float) -> list[Vec3] | None:
    fps = _footprints(zones, min(a[2], b[2]), max(a[2], b[2]), r)
    path = plan_2d((a[0], a[1]), (b[0], b[1]), fps)
    if path is None:
        return None
    pts = _lift(path, a[2], b[2])
    pts[0], pts[-1] = vec3(a), vec3(b)  # exact ends
    return pts


def route_leg(a: Vec3, b: Vec3, zones: Sequence[Zone], margin_m: float, allowance_m: float) -> list[Vec3]:
    """Points from a to b (inclusive) whose polyline keeps >= margin_m from every zone.
    Raises NoPathError."""
    a, b = vec3(a), vec3(b)
    if segment_clearance(a, b, zones, target_m=margin_m) >= margin_m:
        return [a, b]
    radii = [margin_m + allowance_m, margin_m] if allowance_m > 0.0 else [margin_m]
    for r in radii:
        pts = _plan_25d(a, b, zones, r)
        if pts is not None:
            return pts
    for r in radii:
        for mid in ((a[0], a[1], b[2]), (b[0], b[1], a[2])):
            if min_clearance(zones, mid) < margin_m:
                continue
            first_vertical = mid[0] == a[0] and mid[1] == a[1]
            vert = (a, mid) if first_vertical else (mid, b)
            if segment_clearance(vert[0], vert[1], zones, target_m=margin_m) < margin_m:
                continue
            level = _plan_25d(mid, b, zones, r) if first_vertical else _plan_25d(a, mid, zones, r)
            if level is None:
                continue
            pts = [a] + level if first_vertical else level + [b]
            # drop a zero-length piece (a == mid or mid == b)
            return [p for i, p in enumerate(pts) if i == 0 or math.dist(p, pts[i - 1]) > 1e-9]
    sideways = _route_sideways(a, b, zones, margin_m, radii)
    if sideways is not None:
        return sideways
    blocking = [
        zone.name or f"zones[{i}]"
        for i, zone in enumerate(zones)
        if segment_clearance(a, b, [zone], target_m=margin_m) < margin_m
    ]
    raise NoPathError(blocking)


def _route_sideways(
    a: Vec3, b: Vec3, zones: Sequence[Zone], margin_m: float, radii: Sequence[float]
) -> list[Vec3] | None:
    """Last resort for a (nearly) vertical leg through a zone: fly level to a point beside the
    footprints, climb or descend there, fly level to the goal. Shortest such path, or None."""
    best: list[Vec3] | None = None
    best_len = math.inf
    for r in radii:
        fps = _footprints(zones, min(a[2], b[2]), max(a[2], b[2]), r)
        for fp in fps:
            for sx, sy in fp.nodes():
                low, high = (sx, sy, a[2]), (sx, sy, b[2])
                if min_clearance(zones, low) < margin_m or min_clearance(zones, high) < margin_m:
                    continue
                if segment_clearance(low, high, zones, target_m=margin_m) < margin_m:
                    continue
                first = _plan_25d(a, low, zones, r) if math.dist(a, low) > 1e-9 else [a]
                if first is None:
                    continue
                last = _plan_25d(high, b, zones, r) if math.dist(high, b) > 1e-9 else [b]
                if last is None:
                    continue
                pts = first + last
                length = sum(math.dist(pts[i], pts[i + 1]) for i in range(len(pts) - 1))
                if length < best_len:
                    best, best_len = pts, length
        if best is not None:
            return best
    return None


def route(
    points: Sequence[Vec3], zones: Sequence[Zone], margin_m: float, allowance_m: float
) -> tuple[list[list[Vec3]], list[Detour]]:
    """Route every leg of `points`. Returns, per leg, its points (both ends included) and the
    detours. Raises NoPathError with `.leg` set to the leg index."""
    legs: list[list[Vec3]] = []
    detours: list[Detour] = []
    for k in range(len(points) - 1):
        a, b = points[k], points[k + 1]
        try:
            pts = route_leg(a, b, zones, margin_m, allowance_m)
        except NoPathError as exc:
            exc.leg = k
            raise
        legs.append(pts)
        if len(pts) > 2:
            direct = math.dist(a, b)
            flown = sum(math.dist(pts[i], pts[i + 1]) for i in range(len(pts) - 1))
            names = tuple(
                zone.name or f"zones[{i}]"
                for i, zone in enumerate(zones)
                if segment_clearance(a, b, [zone], target_m=margin_m) < margin_m
            )
            detours.append(Detour(k, names, tuple(pts[1:-1]), flown - direct))
    return legs, detours


def zone_clearances(points: Sequence[Vec3], zones: Sequence[Zone]) -> list[float]:
    """Per zone, the smallest signed distance over the given points."""
    return [min(signed_distance(zone, p)[0] for p in points) for zone in zones]
