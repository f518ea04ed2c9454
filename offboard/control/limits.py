"""Thrust and tilt limits on the commanded acceleration u (ENU, m/s^2).

The thrust vector per unit mass is T = u + g e3 (eq. 21: f_T = m |T|). With PX4's hover thrust
t_h (MPC_THR_HOVER) the normalized thrust is t = t_h |T| / g, so normalized limits
[t_min, t_max] are |T| in [g t_min / t_h, g t_max / t_h].

Limits, as used by the projection (`offboard.control.position`):

* tilt of T from vertical <= tilt_max (PX4 MPC_TILTMAX_AIR): the cone |T_xy| <= tan(tilt) T_z,
  as N linear facets (n_k^T T_xy <= tan(tilt) cos(pi/N) T_z, n_k at angles 2 pi k / N) of the
  polygon *inscribed* in the cone, so satisfying the facets implies tilt <= tilt_max;
* T_z >= g t_min / t_h: at least the minimum collective thrust, pointing up (a linear row);
* |T| <= g t_max / t_h: the collective thrust limit (a ball; lazy tangent cuts in the QP).

`presaturate` applies PX4's PositionControl priority to the *unconstrained* demand before the
projection: vertical first (T_z clamped to the thrust range), then the horizontal part limited
to what is left, sqrt(T_max^2 - T_z^2), and to the tilt limit. When no zone binds, this is the
command; when zones bind, the exact projection of the pre-saturated demand onto zones and limits
together (one problem, so a limit cannot undo a zone) is the command.
"""

from __future__ import annotations

import math

from offboard.frames import GRAVITY_M_S2


def tilt_rows(tilt_max_rad: float, n_facets: int) -> list[tuple[float, float, float, float]]:
    """Unit rows (nx, ny, nz, b) with n^T u >= b for the inscribed tilt polygon (u = T - g e3)."""
    c = math.tan(tilt_max_rad) * math.cos(math.pi / n_facets)
    rows = []
    for k in range(n_facets):
        a = 2.0 * math.pi * k / n_facets
        # c T_z - cos(a) T_x - sin(a) T_y >= 0  with T = u + g e3
        nx, ny, nz = -math.cos(a), -math.sin(a), c
        s = math.sqrt(nx * nx + ny * ny + nz * nz)
        rows.append((nx / s, ny / s, nz / s, -c * GRAVITY_M_S2 / s))
    return rows


def presaturate(
    ux: float, uy: float, uz: float, t_min: float, t_max: float, tan_tilt: float, n_facets: int
) -> tuple[float, float, float, bool, bool]:
    """PX4-style limit of the demand: vertical priority, then horizontal by the thrust left
    and by the tilt limit (the same inscribed N-facet polygon as `tilt_rows`, so the result
    satisfies those rows). Returns (ux, uy, uz, thrust_limited, tilt_limited); t_min, t_max
    are |T| limits in m/s^2."""
    g = GRAVITY_M_S2
    tz = uz + g
    thrust_limited = False
    tilt_limited = False
    if tz < t_min:
        tz = t_min
        thrust_limited = True
    elif tz > t_max:
        tz = t_max
        thrust_limited = True
    hxy = math.hypot(ux, uy)
    lim_thrust = math.sqrt(max(t_max * t_max - tz * tz, 0.0))
    lim_tilt = tan_tilt * tz
    if hxy > 0.0:
        # radial extent of the inscribed polygon in the direction of u_xy
        sector = 2.0 * math.pi / n_facets
        delta = abs((math.atan2(uy, ux) + 0.5 * sector) % sector - 0.5 * sector)
        lim_tilt *= math.cos(0.5 * sector) / math.cos(delta)
    lim = lim_thrust if lim_thrust < lim_tilt else lim_tilt
    if hxy > lim:
        if lim_tilt <= lim_thrust:
            tilt_limited = True
        else:
            thrust_limited = True
        f = lim / hxy
        ux *= f
        uy *= f
    return ux, uy, tz - g, thrust_limited, tilt_limited
