"""The nonlinear-MPC baseline's model pieces (see `offboard.control.baselines.nmpc`): the
optional CasADi import, the exact ZOH discretisation of the lagged point-mass model, and each
zone's smooth CasADi constraint function h(p) >= 0.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from types import ModuleType
from typing import Any

import numpy as np

from offboard.control.baselines.arrays import FloatArray
from offboard.errors import ConfigError
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone

#: A CasADi symbolic expression (SX); typed Any: the module comes from `require_casadi` at run time
CasadiExpr = Any


def require_casadi() -> ModuleType:
    try:  # optional: CasADi comes with the nmpc extra, not the base install
        import casadi
    except ImportError as exc:
        raise ConfigError(
            "--controller",
            "nmpc needs the optional CasADi package",
            "pip install -e '.[nmpc]' (installs casadi)",
        ) from exc
    return casadi


def _convex_hull(points: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
    """Counter-clockwise convex hull (Andrew's monotone chain)."""
    pts = sorted({(float(x), float(y)) for x, y in points})
    if len(pts) <= 2:
        return pts

    def cross(o: tuple[float, float], a: tuple[float, float], b: tuple[float, float]) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple[float, float]] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple[float, float]] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return lower[:-1] + upper[:-1]


def zone_function(
    ca: ModuleType, zone: Zone, p: CasadiExpr, margin_m: float, sharpness_per_m: float
) -> CasadiExpr:
    """CasADi expression h(p) >= 0 exactly outside `zone` grown by `margin_m` (inner
    approximation for the smooth maximum; see the module docstring)."""

    def smooth_max(pieces: list[CasadiExpr]) -> CasadiExpr:
        v = ca.vertcat(*pieces)
        k = sharpness_per_m
        return ca.logsumexp(k * v) / k - math.log(len(pieces)) / k

    if isinstance(zone, SphereZone):
        r = zone.radius_m + margin_m
        o = ca.DM(zone.center_enu_m)
        d = p - o
        return (ca.dot(d, d) - r * r) / (2.0 * r)
    if isinstance(zone, CylinderZone):
        r = zone.radius_m + margin_m
        dx, dy = p[0] - zone.center_enu_m[0], p[1] - zone.center_enu_m[1]
        side = (dx * dx + dy * dy - r * r) / (2.0 * r)
        return smooth_max([side, zone.z_min_m - margin_m - p[2], p[2] - zone.z_max_m - margin_m])
    if isinstance(zone, PolygonZone):
        hull = _convex_hull(zone.vertices_enu_m)
        pieces = []
        n = len(hull)
        for i in range(n):
            (ax, ay), (bx, by) = hull[i], hull[(i + 1) % n]
            ln = math.hypot(bx - ax, by - ay)
            nx, ny = (by - ay) / ln, -(bx - ax) / ln  # outward for a CCW hull
            pieces.append(nx * (p[0] - ax) + ny * (p[1] - ay) - margin_m)
        pieces += [zone.z_min_m - margin_m - p[2], p[2] - zone.z_max_m - margin_m]
        return smooth_max(pieces)
    raise TypeError(f"not a zone: {zone!r}")


def discretise(
    lag_tau_s: float, drag_per_s: float, step_s: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Exact ZOH discretisation (A, B, E) of one axis-block of the model: x = [p, v(, a)] per
    axis (3 axes stacked as [p(3), v(3)(, a(3))]), input u (3), constant disturbance d (3)."""
    # optional: SciPy comes with the nmpc extra (pyproject), not with the base install
    from scipy.linalg import expm

    lag = lag_tau_s > 0.0
    n1 = 3 if lag else 2
    ac = np.zeros((n1, n1))
    bc = np.zeros(n1)
    ec = np.zeros(n1)
    ac[0, 1] = 1.0
    ac[1, 1] = -drag_per_s
    ec[1] = 1.0
    if lag:
        ac[1, 2] = 1.0
        ac[2, 2] = -1.0 / lag_tau_s
        bc[2] = 1.0 / lag_tau_s
    else:
        bc[1] = 1.0
    # augmented exponential: [[A, B, E], [0, 0, 0], [0, 0, 0]]
    m = np.zeros((n1 + 2, n1 + 2))
    m[:n1, :n1] = ac
    m[:n1, n1] = bc
    m[:n1, n1 + 1] = ec
    em = expm(m * step_s)
    a1, b1, e1 = em[:n1, :n1], em[:n1, n1], em[:n1, n1 + 1]
    i3 = np.eye(3)
    return np.kron(a1, i3), np.kron(b1[:, None], i3), np.kron(e1[:, None], i3)
