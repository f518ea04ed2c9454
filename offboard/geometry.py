"""No-fly-zone shapes in the ENU control frame and their exact signed distance.

Three shapes, all frozen dataclasses, coordinates in metres in the local ENU frame
(x east, y north, z up):

* ``SphereZone(center_enu_m, radius_m)``
* ``CylinderZone(center_enu_m=(x, y), radius_m, z_min_m, z_max_m)``: a vertical, finite cylinder
  (a ground-station geofence circle with a height band).
* ``PolygonZone(vertices_enu_m=((x, y), ...), z_min_m, z_max_m)``: a vertical prism over a simple
  polygon (no self-intersection), given in either winding.

``signed_distance(zone, p_enu_m)`` returns ``(d_m, grad)``: the exact Euclidean distance from
``p`` to the zone's surface, positive outside and negative inside (edges, rims and caps
included), and the unit gradient of that distance, which points outward (away from the zone).
Where the distance is not differentiable (the sphere's centre, a cylinder's axis, a point
equidistant from two faces, a point on an edge or vertex) a defined unit vector is still
returned: the one-sided gradient of one of the nearest surface pieces, and at the centre/axis of
a sphere/cylinder straight up (+z), so that a caller always gets a finite unit vector.

``min_clearance(zones, p_enu_m)`` is the smallest signed distance over the zones (``inf`` when
there are none).

The functions are plain-float Python (no numpy) because the control loop calls them at
100-500 Hz. Invalid shapes raise ``ConfigError`` naming the field.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from offboard.errors import ConfigError
from offboard.frames import Vec3
from offboard.jit import njit

Vec2 = tuple[float, float]

_UP: Vec3 = (0.0, 0.0, 1.0)


def _finite(value: object, field_name: str) -> float:
    try:
        x = float(value)  # type: ignore[arg-type] # any object: a non-number is the TypeError below
    except (TypeError, ValueError):
        raise ConfigError(field_name, f"{value!r} is not a number", "give a number in metres") from None
    if not math.isfinite(x):
        raise ConfigError(field_name, f"{value!r} is not finite", "give a finite number in metres")
    return x


def _vec(value: object, n: int, field_name: str) -> tuple[float, ...]:
    try:
        items = list(value)  # type: ignore[call-overload] # any object: a non-iterable is the TypeError below
    except TypeError:
        raise ConfigError(
            field_name,
            f"{value!r} is not a sequence of {n} numbers",
            f"give [{', '.join(['x', 'y', 'z'][:n])}] in metres",
        ) from None
    if len(items) != n:
        raise ConfigError(
            field_name,
            f"has {len(items)} components, expected {n}",
            f"give [{', '.join(['x', 'y', 'z'][:n])}] in metres",
        )
    return tuple(_finite(v, f"{field_name}[{i}]") for i, v in enumerate(items))


def _radius(value: object) -> float:
    """A finite, positive `radius_m` (ConfigError naming the field otherwise)."""
    r = _finite(value, "radius_m")
    if r <= 0.0:
        raise ConfigError("radius_m", f"{r} is not positive", "give a radius > 0 in metres")
    return r


def _check_z_range(z_min: object, z_max: object) -> tuple[float, float]:
    lo = _finite(z_min, "z_min_m")
    hi = _finite(z_max, "z_max_m")
    if not hi > lo:
        raise ConfigError(
            "z_max_m", f"{hi} is not above z_min_m = {lo}", "give z_max_m > z_min_m (ENU, metres up)"
        )
    return lo, hi


@dataclass(frozen=True, slots=True)
class SphereZone:
    """A sphere of radius `radius_m` around `center_enu_m` (ENU, metres)."""

    center_enu_m: Vec3
    radius_m: float
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_enu_m", _vec(self.center_enu_m, 3, "center_enu_m"))
        object.__setattr__(self, "radius_m", _radius(self.radius_m))
        object.__setattr__(self, "name", str(self.name))


@dataclass(frozen=True, slots=True)
class CylinderZone:
    """A vertical cylinder: circle of `radius_m` around `center_enu_m` = (x, y), from
    `z_min_m` to `z_max_m` (ENU z up, metres)."""

    center_enu_m: tuple[float, float]
    radius_m: float
    z_min_m: float
    z_max_m: float
    name: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "center_enu_m", _vec(self.center_enu_m, 2, "center_enu_m"))
        object.__setattr__(self, "radius_m", _radius(self.radius_m))
        lo, hi = _check_z_range(self.z_min_m, self.z_max_m)
        object.__setattr__(self, "z_min_m", lo)
        object.__setattr__(self, "z_max_m", hi)
        object.__setattr__(self, "name", str(self.name))


def _segments_cross(a: Sequence[float], b: Sequence[float], c: Sequence[float], d: Sequence[float]) -> bool:
    """True when closed segments ab and cd share a point (2-D points)."""

    def orient(p: Sequence[float], q: Sequence[float], r: Sequence[float]) -> float:
        return (q[0] - p[0]) * (r[1] - p[1]) - (q[1] - p[1]) * (r[0] - p[0])

    def on_seg(
        p: Sequence[float], q: Sequence[float], r: Sequence[float]
    ) -> bool:  # r collinear with pq: is it within?
        return min(p[0], q[0]) <= r[0] <= max(p[0], q[0]) and min(p[1], q[1]) <= r[1] <= max(p[1], q[1])

    o1, o2, o3, o4 = orient(a, b, c), orient(a, b, d), orient(c, d, a), orient(c, d, b)
    if ((o1 > 0) != (o2 > 0)) and o1 != 0 and o2 != 0 and ((o3 > 0) != (o4 > 0)) and o3 != 0 and o4 != 0:
        return True
    return (
        (o1 == 0 and on_seg(a, b, c))
        or (o2 == 0 and on_seg(a, b, d))
        or (o3 == 0 and on_seg(c, d, a))
        or (o4 == 0 and on_seg(c, d, b))
    )


@dataclass(frozen=True, slots=True)
class PolygonZone:
    """A vertical prism over a simple polygon `vertices_enu_m` = ((x, y), ...), either winding,
    from `z_min_m` to `z_max_m` (ENU, metres). Do not repeat the first vertex at the end."""

    vertices_enu_m: tuple[tuple[float, float], ...]
    z_min_m: float
    z_max_m: float
    name: str = ""
    # Precomputed per edge: (ax, ay, by, dx, dy, 1/len^2, outward nx, ny). Not part of equality.
    _edges: tuple[tuple[float, float, float, float, float, float, float, float], ...] = field(
        init=False, repr=False, compare=False, default=()
    )
    # Convex polygons only (else ()): per edge its outward line (nx, ny, c), n^T p = c on it.
    _lines: tuple[tuple[float, float, float], ...] = field(init=False, repr=False, compare=False, default=())
    # `polygon_buffer` as a float64 array, for the compiled distance
    _buf: Any = field(init=False, repr=False, compare=False, default=None)

    def __post_init__(self) -> None:
        try:
            raw = list(self.vertices_enu_m)
        except TypeError:
            raise ConfigError(
                "vertices_enu_m",
                f"{self.vertices_enu_m!r} is not a list of [x, y]",
                "give at least 3 [x, y] vertices in metres",
            ) from None
        verts = tuple(_vec(v, 2, f"vertices_enu_m[{i}]") for i, v in enumerate(raw))
        if len(verts) >= 2 and verts[0] == verts[-1]:
            raise ConfigError(
                "vertices_enu_m",
                "the last vertex repeats the first",
                "list each vertex once; the polygon is closed automatically",
            )
        if len(verts) < 3:
            raise ConfigError(
                "vertices_enu_m", f"has {len(verts)} vertices", "give at least 3 [x, y] vertices in metres"
            )
        n = len(verts)
        for i in range(n):
            for j in range(i + 1, n):
                if verts[i] == verts[j]:
                    raise ConfigError(
                        f"vertices_enu_m[{j}]",
                        f"repeats vertex {i} {verts[i]}",
                        "remove the duplicate vertex",
                    )
        # simple polygon: non-adjacent edges must not touch
        for i in range(n):
            a, b = verts[i], verts[(i + 1) % n]
            for j in range(i + 1, n):
                if j == i or (j + 1) % n == i or (i + 1) % n == j:
                    continue
                c, d = verts[j], verts[(j + 1) % n]
                if _segments_cross(a, b, c, d):
                    raise ConfigError(
                        "vertices_enu_m",
                        f"edge {i}-{(i + 1) % n} crosses edge {j}-{(j + 1) % n}",
                        "give a simple (non-self-intersecting) polygon",
                    )
        area2 = 0.0
        for i in range(n):
            a, b = verts[i], verts[(i + 1) % n]
            area2 += a[0] * b[1] - b[0] * a[1]
        if abs(area2) < 1e-12:
            raise ConfigError(
                "vertices_enu_m", "the polygon has zero area", "give vertices that enclose an area"
            )
        ccw = area2 > 0.0
        edges = []
        for i in range(n):
            a, b = verts[i], verts[(i + 1) % n]
            dx, dy = b[0] - a[0], b[1] - a[1]
            ln = math.hypot(dx, dy)
            # outward normal: right of the edge for a CCW polygon, left for CW
            nx, ny = (dy / ln, -dx / ln) if ccw else (-dy / ln, dx / ln)
            edges.append((a[0], a[1], b[1], dx, dy, 1.0 / (ln * ln), nx, ny))
        # convex (every turn the same way; the polygon is simple): the fast distance applies
        turns = [
            (verts[(i + 1) % n][0] - verts[i][0]) * (verts[(i + 2) % n][1] - verts[i][1])
            - (verts[(i + 1) % n][1] - verts[i][1]) * (verts[(i + 2) % n][0] - verts[i][0])
            for i in range(n)
        ]
        convex = all(t >= 0.0 for t in turns) if ccw else all(t <= 0.0 for t in turns)
        lines = tuple((e[6], e[7], e[6] * e[0] + e[7] * e[1]) for e in edges) if convex else ()
        lo, hi = _check_z_range(self.z_min_m, self.z_max_m)
        object.__setattr__(self, "_lines", lines)
        object.__setattr__(self, "vertices_enu_m", verts)
        object.__setattr__(self, "z_min_m", lo)
        object.__setattr__(self, "z_max_m", hi)
        object.__setattr__(self, "name", str(self.name))
        object.__setattr__(self, "_edges", tuple(edges))
        object.__setattr__(self, "_buf", np.array(polygon_buffer(self), dtype=np.float64))


Zone = SphereZone | CylinderZone | PolygonZone


def _polygon_sdf2(zone: PolygonZone, x: float, y: float) -> tuple[float, float, float]:
    """Signed horizontal distance to the polygon boundary (< 0 inside) and its unit outward
    gradient (gx, gy) (`polygon_sdf2_kernel` on the zone's packed edges)."""
    buf = zone._buf
    return polygon_sdf2_kernel(buf, 0, len(zone._edges), len(zone._lines) > 0, x, y)


def polygon_buffer(zone: PolygonZone) -> list[float]:
    """The zone's edges (8 numbers each: ax, ay, by, dx, dy, 1/len^2, outward nx, ny), then for a
    convex polygon its edge lines (3 each: nx, ny, c), flat: what `polygon_sdf2_kernel` reads."""
    out = [v for e in zone._edges for v in e]
    out += [v for ln in zone._lines for v in ln]
    return out


@njit
def polygon_sdf2_kernel(
    buf: np.ndarray, off: int, m: int, convex: bool, x: float, y: float
) -> tuple[float, float, float]:
    """Signed horizontal distance from (x, y) to the boundary of the polygon whose `m` edges (and,
    if `convex`, lines) are packed in `buf` from `off` (`polygon_buffer`), and its unit outward
    gradient (compiled, `offboard.jit`; the zone rows of the law call it at every step).

    Convex polygons first take a shortcut: the polygon is the intersection of its edges'
    half-planes, so the distance is at least e = max_i n_i^T p - c_i (the farthest edge line).
    Inside (e <= 0) it is exactly -e (the nearest edge line's foot lies on that edge), gradient
    n_i; outside it is exactly e when the foot of p on that line lies within the edge.
    Otherwise (outside near a vertex, or non-convex) every edge is examined."""
    lo = off + 8 * m  # the lines
    if convex:
        emax = -math.inf
        imax = 0
        for i in range(m):
            e = buf[lo + 3 * i] * x + buf[lo + 3 * i + 1] * y - buf[lo + 3 * i + 2]
            if e > emax:
                emax = e
                imax = i
        if emax < 0.0:
            return emax, buf[lo + 3 * imax], buf[lo + 3 * imax + 1]
        if emax > 0.0:
            k = off + 8 * imax
            t = ((x - buf[k]) * buf[k + 3] + (y - buf[k + 1]) * buf[k + 4]) * buf[k + 5]
            if 0.0 <= t <= 1.0:
                return emax, buf[k + 6], buf[k + 7]
            # near a vertex: the nearest point lies on an edge that faces p (e_i >= 0)
            best = math.inf
            bx = by = 0.0
            for i in range(m):
                if buf[lo + 3 * i] * x + buf[lo + 3 * i + 1] * y - buf[lo + 3 * i + 2] >= 0.0:
                    k = off + 8 * i
                    dx, dy = buf[k + 3], buf[k + 4]
                    px, py = x - buf[k], y - buf[k + 1]
                    t = (px * dx + py * dy) * buf[k + 5]
                    if t < 0.0:
                        t = 0.0
                    elif t > 1.0:
                        t = 1.0
                    rx, ry = px - t * dx, py - t * dy
                    d2 = rx * rx + ry * ry
                    if d2 < best:
                        best, bx, by = d2, rx, ry
            dist = math.sqrt(best)
            return dist, bx / dist, by / dist
    best = math.inf
    bx = by = 0.0  # vector from closest boundary point to p
    bnx, bny = 1.0, 0.0  # normal of the closest edge (for p on the boundary)
    inside = False
    for i in range(m):
        k = off + 8 * i
        ax, ay, by_, dx, dy, inv_l2 = buf[k], buf[k + 1], buf[k + 2], buf[k + 3], buf[k + 4], buf[k + 5]
        px, py = x - ax, y - ay
        t = (px * dx + py * dy) * inv_l2
        if t < 0.0:
            t = 0.0
        elif t > 1.0:
            t = 1.0
        rx, ry = px - t * dx, py - t * dy
        d2 = rx * rx + ry * ry
        if d2 < best:
            best, bx, by, bnx, bny = d2, rx, ry, buf[k + 6], buf[k + 7]
        # crossing-number test on the half-open edge [a, b)
        if (ay > y) != (by_ > y) and x < ax + (y - ay) * dx / dy:
            inside = not inside
    dist = math.sqrt(best)
    if dist > 0.0:
        gx, gy = bx / dist, by / dist
        if inside:
            return -dist, -gx, -gy
        return dist, gx, gy
    return 0.0, bnx, bny


def _combine(s_h: float, gx: float, gy: float, z: float, z_min: float, z_max: float) -> tuple[float, Vec3]:
    """Exact SDF of the intersection of a vertical 'column' (horizontal SDF s_h with unit
    gradient (gx, gy)) and a height band [z_min, z_max]."""
    zc = 0.5 * (z_min + z_max)
    dz = abs(z - zc) - 0.5 * (z_max - z_min)
    sz = 1.0 if z >= zc else -1.0
    if s_h > 0.0 and dz > 0.0:  # outside, beyond a rim: distance to the edge circle/segment
        d = math.hypot(s_h, dz)
        return d, (s_h / d * gx, s_h / d * gy, dz / d * sz)
    if s_h >= dz:  # the side is the nearest (outside: beside it; inside: closer than the caps)
        return s_h, (gx, gy, 0.0)
    return dz, (0.0, 0.0, sz)


def signed_distance(zone: Zone, p_enu_m: Sequence[float]) -> tuple[float, Vec3]:
    """Exact signed Euclidean distance (m) from `p_enu_m` to the surface of `zone` (> 0 outside,
    < 0 inside) and its outward unit gradient (see the module docstring for the degenerate
    points)."""
    x, y, z = p_enu_m[0], p_enu_m[1], p_enu_m[2]
    if type(zone) is SphereZone:
        cx, cy, cz = zone.center_enu_m
        rx, ry, rz = x - cx, y - cy, z - cz
        # hypot scales before squaring: a point 1e-162 m from the centre still gets a unit
        # gradient (the sum of squares underflowed there and the "unit" vector came out 0.949)
        n = math.hypot(rx, ry, rz)
        if n > 0.0:
            return n - zone.radius_m, (rx / n, ry / n, rz / n)
        return -zone.radius_m, _UP
    if type(zone) is CylinderZone:
        cx, cy = zone.center_enu_m
        rx, ry = x - cx, y - cy
        rho = math.hypot(rx, ry)  # no underflow near the axis (see the sphere)
        if rho > 0.0:
            gx, gy = rx / rho, ry / rho
        else:  # on the axis: the side is equally near in every direction; pick +x (east)
            gx, gy = 1.0, 0.0
        return _combine(rho - zone.radius_m, gx, gy, z, zone.z_min_m, zone.z_max_m)
    if type(zone) is PolygonZone:
        s_h, gx, gy = _polygon_sdf2(zone, x, y)
        return _combine(s_h, gx, gy, z, zone.z_min_m, zone.z_max_m)
    raise TypeError(f"not a zone: {zone!r}")


def min_clearance(zones: Iterable[Zone], p_enu_m: Sequence[float]) -> float:
    """Smallest signed distance (m) from `p_enu_m` to any of `zones`; ``inf`` for no zones."""
    best = math.inf
    for zone in zones:
        d = signed_distance(zone, p_enu_m)[0]
        if d < best:
            best = d
    return best
