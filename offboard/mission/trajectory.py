"""Reference trajectories: what the controller tracks, sampled at the control rate.

Every trajectory has ``duration_s``, ``start_enu_m``, ``end_enu_m``, ``path_length_m``,
``waypoint_count`` and the two pure, allocation-light methods

    sample(t_s) -> offboard.control.types.Reference      (ENU, SI units)
    waypoint_index(t_s) -> int                          (1-based waypoint being flown to / held)

Before ``t_s = 0`` the reference rests at ``start_enu_m``; after ``duration_s`` it rests at
``end_enu_m`` (the daemon then holds or lands, as the mission's ``on_complete`` says).

Waypoint references (`WaypointTrajectory`) move along the straight legs of a polyline. Each leg
has a rest-to-rest speed profile whose speed-up and slow-down follow the quintic smoothstep
``S(x) = 10x^3 - 15x^4 + 6x^5`` in *velocity* (``v = v_cruise * S(t / T_a)``): acceleration and
jerk are continuous (the reference is C^3), the peak acceleration is ``1.875 v / T_a`` and the
peak jerk ``5.7735 v / T_a^2``, and ``T_a`` is the shortest time that keeps both within the
planner's limits. A short leg that cannot reach its cruise speed gets the largest speed that fits.
At a corner without a hold the next leg starts before the previous one has stopped (the two
profiles are superposed: ``p(t) = V - r_prev(t) d_prev + s_next(t) d_next``), so the reference
rounds the corner without stopping. The overlap is the largest that keeps (i) the speed within
the legs' cruise speeds, (ii) the acceleration within the planner's limit and (iii) the distance
from the polyline within the corner's allowance (the superposed point is within
``min(r_prev, s_next)`` of the polyline, which bounds how far the corner is cut). With no
allowance, or a hold, the vehicle stops at the corner.

Yaw: each leg has a heading (the waypoint's ``yaw_deg`` when given, else the leg's horizontal
direction of travel; a vertical leg keeps the previous heading). Heading changes happen around
the corner (within the window from the middle of one leg's cruise to the middle of the next's)
with the same quintic smoothstep (peak yaw rate 1.875 * change / time), and where that window is
too short for the yaw-rate limit the vehicle pauses at the corner for as long as needed.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass

from offboard.control.types import Reference
from offboard.frames import Vec3, vec3, wrap_pi

#: Peak of S'(x) = 30 x^2 (1 - x)^2 (at x = 1/2).
_S1_PEAK = 1.875
#: Peak of |S''(x)| = |60 x - 180 x^2 + 120 x^3| (at x = (3 - sqrt 3) / 6).
_S2_PEAK = 10.0 / math.sqrt(3.0)


def smoothstep5(x: float) -> tuple[float, float, float]:
    """S(x) = 10x^3 - 15x^4 + 6x^5 on [0, 1] with its first two derivatives (clamped outside)."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    x2 = x * x
    return (
        x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        30.0 * x2 * (1.0 - x) * (1.0 - x),
        60.0 * x - 180.0 * x2 + 120.0 * x2 * x,
    )


def _integral_s(x: float) -> float:
    """Integral of S from 0 to x: 2.5 x^4 - 3 x^5 + x^6 (I(1) = 1/2)."""
    x2 = x * x
    return x2 * x2 * (2.5 - 3.0 * x + x2)


@dataclass(frozen=True, slots=True)
class LegProfile:
    """Rest-to-rest motion over `length_m`: speed-up (T_a), cruise (T_c), slow-down (T_a)."""

    length_m: float
    cruise_m_s: float
    accel_time_s: float
    cruise_time_s: float

    @property
    def duration_s(self) -> float:
        return 2.0 * self.accel_time_s + self.cruise_time_s

    @staticmethod
    def plan(length_m: float, speed_m_s: float, accel_m_s2: float, jerk_m_s3: float) -> LegProfile:
        """The fastest profile with cruise <= speed, |a| <= accel and |jerk| <= jerk."""
        if not (length_m > 0.0 and speed_m_s > 0.0 and accel_m_s2 > 0.0 and jerk_m_s3 > 0.0):
            raise ValueError("length, speed, acceleration and jerk must be positive")
        a_coef = _S1_PEAK / accel_m_s2  # T_a >= a_coef * v       (acceleration)
        b_coef = _S2_PEAK / jerk_m_s3  # T_a >= sqrt(b_coef * v) (jerk)
        # the speed-up and slow-down together cover v * T_a <= length
        v = min(speed_m_s, math.sqrt(length_m / a_coef), (length_m * length_m / b_coef) ** (1 / 3))
        ta = max(a_coef * v, math.sqrt(b_coef * v))
        tc = max(0.0, length_m / v - ta)
        return LegProfile(length_m, v, ta, tc)

    def at(self, tau_s: float) -> tuple[float, float, float]:
        """(distance, speed, acceleration) along the leg, `tau_s` after its start."""
        v, ta = self.cruise_m_s, self.accel_time_s
        total = 2.0 * ta + self.cruise_time_s
        if tau_s <= 0.0:
            return 0.0, 0.0, 0.0
        if tau_s >= total:
            return self.length_m, 0.0, 0.0
        if tau_s < ta:
            x = tau_s / ta
            s, s1, _ = smoothstep5(x)
            return v * ta * _integral_s(x), v * s, v / ta * s1
        if tau_s <= ta + self.cruise_time_s:
            return 0.5 * v * ta + v * (tau_s - ta), v, 0.0
        x = (total - tau_s) / ta
        s, s1, _ = smoothstep5(x)
        return self.length_m - v * ta * _integral_s(x), v * s, -v / ta * s1


@dataclass(frozen=True, slots=True)
class PathVertex:
    """A corner of the flown polyline (ENU). `waypoint` is the 0-based index of the mission
    waypoint it is, or None for a vertex the router inserted. `yaw_enu_rad` is the heading asked
    for on the legs that end at this waypoint (None: along-track)."""

    p_enu_m: Vec3
    waypoint: int | None = None
    hold_s: float = 0.0
    yaw_enu_rad: float | None = None


def _sub(a: Sequence[float], b: Sequence[float]) -> Vec3:
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _norm(v: Sequence[float]) -> float:
    return math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])


class WaypointTrajectory:
    """Smooth reference along a polyline of `PathVertex` (see the module docstring).

    Parameters: `vertices` (>= 1), `leg_speeds_m_s` (one per leg, the cruise speed wanted),
    `leg_waypoints` (per leg, the 0-based mission waypoint the leg flies to), `corner_caps_m`
    (per vertex, how far the reference may cut that corner; 0 = stop), the planner's
    `accel_m_s2`, `jerk_m_s3`, `max_climb_m_s`, `max_descent_m_s`, `yaw_rate_rad_s`, and
    `waypoint_count` (number of mission waypoints)."""

    kind = "waypoints"

    def __init__(
        self,
        vertices: Sequence[PathVertex],
        leg_speeds_m_s: Sequence[float],
        leg_waypoints: Sequence[int],
        corner_caps_m: Sequence[float],
        *,
        accel_m_s2: float,
        jerk_m_s3: float,
        max_climb_m_s: float,
        max_descent_m_s: float,
        yaw_rate_rad_s: float,
        waypoint_count: int,
        initial_yaw_enu_rad: float | None = None,
    ) -> None:
        if not vertices:
            raise ValueError("a waypoint trajectory needs at least one vertex")
        n_legs = len(vertices) - 1
        if not (len(leg_speeds_m_s) == n_legs == len(leg_waypoints) and len(corner_caps_m) == len(vertices)):
            raise ValueError("one speed and waypoint per leg, one corner cap per vertex")
        self.vertices = tuple(vertices)
        self.waypoint_count = int(waypoint_count)
        self.start_enu_m: Vec3 = vec3(vertices[0].p_enu_m)
        self.end_enu_m: Vec3 = vec3(vertices[-1].p_enu_m)
        accel = float(accel_m_s2)
        self.accel_m_s2 = accel
        dirs, profiles = _leg_profiles(
            vertices, leg_speeds_m_s, accel, jerk_m_s3, max_climb_m_s, max_descent_m_s
        )
        self.leg_lengths_m = tuple(p.length_m for p in profiles)
        self.leg_cruise_m_s = tuple(p.cruise_m_s for p in profiles)
        self.path_length_m = float(sum(self.leg_lengths_m))
        psi_init, unwrapped = _leg_headings(vertices, dirs, initial_yaw_enu_rad)
        starts, yaw_windows, self.duration_s = self._schedule(
            vertices, profiles, dirs, corner_caps_m, psi_init, unwrapped, accel, float(yaw_rate_rad_s)
        )
        self.leg_start_s = tuple(starts)
        self.leg_duration_s = tuple(p.duration_s for p in profiles)
        self._profiles = tuple(profiles)
        self._dirs = tuple(dirs)
        self._leg_wp = tuple(int(w) for w in leg_waypoints)
        # flat tuples for the hot path
        self._legs = tuple(
            (
                starts[k],
                p.duration_s,
                p.length_m,
                p.cruise_m_s,
                p.accel_time_s,
                p.cruise_time_s,
                vertices[k].p_enu_m[0],
                vertices[k].p_enu_m[1],
                vertices[k].p_enu_m[2],
                dirs[k][0],
                dirs[k][1],
                dirs[k][2],
            )
            for k, p in enumerate(profiles)
        )
        self._yaw_t0 = tuple(w[0] for w in yaw_windows)
        self._yaw_win = tuple(yaw_windows)
        self.initial_yaw_enu_rad = wrap_pi(psi_init)
        self.final_yaw_enu_rad = wrap_pi(unwrapped[-1] if unwrapped else psi_init)
        self._psi_init = psi_init
        self._start_ref = Reference(self.start_enu_m, yaw_enu_rad=self.initial_yaw_enu_rad)
        self._end_ref = Reference(self.end_enu_m, yaw_enu_rad=self.final_yaw_enu_rad)

    def _schedule(
        self,
        vertices: Sequence[PathVertex],
        profiles: Sequence[LegProfile],
        dirs: Sequence[Vec3],
        corner_caps_m: Sequence[float],
        psi_init: float,
        unwrapped: Sequence[float],
        accel: float,
        yaw_rate: float,
    ) -> tuple[list[float], list[tuple[float, float, float, float]], float]:
        """(leg start times, yaw windows (t0, t1, psi0, dpsi), duration): holds, corner overlaps
        and the pauses the heading needs to turn at `yaw_rate`."""
        n_legs = len(profiles)
        starts: list[float] = []
        yaw_windows: list[tuple[float, float, float, float]] = []  # (t0, t1, psi0, dpsi)
        hold0 = float(vertices[0].hold_s)
        if n_legs:
            d_psi0 = unwrapped[0] - psi_init
            need = _S1_PEAK * abs(d_psi0) / yaw_rate
            room0 = profiles[0].accel_time_s + 0.5 * profiles[0].cruise_time_s
            dwell0 = max(0.0, need - (hold0 + room0))
            t0 = hold0 + dwell0
            starts.append(t0)
            if abs(d_psi0) > 1e-12:
                yaw_windows.append((0.0, max(need, t0), psi_init, d_psi0))
            for i in range(1, n_legs):  # vertex i joins leg i-1 and leg i
                p_prev, p_next = profiles[i - 1], profiles[i]
                d_psi = unwrapped[i] - unwrapped[i - 1]
                need = _S1_PEAK * abs(d_psi) / yaw_rate
                hold = float(vertices[i].hold_s)
                # the heading may turn from mid-cruise of the previous leg to mid-cruise of the next
                room = (
                    p_prev.accel_time_s
                    + 0.5 * p_prev.cruise_time_s
                    + p_next.accel_time_s
                    + 0.5 * p_next.cruise_time_s
                    + hold
                )
                overlap = 0.0
                if hold <= 0.0 and corner_caps_m[i] > 0.0:
                    overlap = self._corner_overlap(
                        p_prev, dirs[i - 1], p_next, dirs[i], float(corner_caps_m[i]), accel, need - room
                    )
                dwell = max(0.0, need - (room - overlap))
                end_prev = starts[i - 1] + p_prev.duration_s
                t_next = end_prev - overlap + hold + dwell
                starts.append(t_next)
                if abs(d_psi) > 1e-12:
                    lo = end_prev - p_prev.accel_time_s - 0.5 * p_prev.cruise_time_s
                    hi = t_next + p_next.accel_time_s + 0.5 * p_next.cruise_time_s
                    mid = 0.5 * (end_prev + t_next)  # middle of the corner (overlap or stop)
                    w0 = min(max(mid - 0.5 * need, lo), hi - need)
                    yaw_windows.append((w0, w0 + need, unwrapped[i - 1], d_psi))
            end_last = starts[-1] + profiles[-1].duration_s
            duration = end_last + float(vertices[-1].hold_s)
        else:
            duration = hold0
        return starts, yaw_windows, duration

    # ------------------------------------------------------------------------------------
    @staticmethod
    def _corner_overlap(
        p_prev: LegProfile,
        d_prev: Vec3,
        p_next: LegProfile,
        d_next: Vec3,
        cap_m: float,
        accel: float,
        yaw_short_s: float,
    ) -> float:
        """Largest overlap (s) of the slow-down of `p_prev` with the speed-up of `p_next` that
        keeps speed, acceleration, corner deviation and the yaw window within bounds
        (`yaw_short_s` > 0: the heading change needs that much more time than the corner
        offers without overlap, so the vehicle must stop)."""
        o_phase = min(p_prev.accel_time_s, p_next.accel_time_s)
        if o_phase <= 0.0:
            return 0.0

        def deviation(o: float) -> float:
            a0 = p_prev.cruise_m_s * p_prev.accel_time_s * _integral_s(o / p_prev.accel_time_s)
            b1 = p_next.cruise_m_s * p_next.accel_time_s * _integral_s(o / p_next.accel_time_s)
            return min(a0, b1)

        o_max = o_phase
        if deviation(o_max) > cap_m:
            lo, hi = 0.0, o_max
            for _ in range(40):
                mid = 0.5 * (lo + hi)
                if deviation(mid) > cap_m:
                    hi = mid
                else:
                    lo = mid
            o_max = lo
        # the yaw window shrinks as the overlap grows
        o_max = min(o_max, -yaw_short_s)
        if o_max <= 0.0:
            return 0.0
        v_cap = max(p_prev.cruise_m_s, p_next.cruise_m_s) * (1.0 + 1e-9)
        a_cap = accel * 0.98  # samples are discrete: keep a little room for the true peak
        t_end_prev = p_prev.duration_s
        for frac in (1.0, 0.85, 0.7, 0.55, 0.4, 0.25, 0.12):
            o = frac * o_max
            ok = True
            for j in range(33):
                u = o * j / 32.0  # time since the next leg started
                _, v1, a1 = p_prev.at(t_end_prev - o + u)
                _, v2, a2 = p_next.at(u)
                vx = v1 * d_prev[0] + v2 * d_next[0]
                vy = v1 * d_prev[1] + v2 * d_next[1]
                vz = v1 * d_prev[2] + v2 * d_next[2]
                ax = a1 * d_prev[0] + a2 * d_next[0]
                ay = a1 * d_prev[1] + a2 * d_next[1]
                az = a1 * d_prev[2] + a2 * d_next[2]
                if vx * vx + vy * vy + vz * vz > v_cap * v_cap or ax * ax + ay * ay + az * az > a_cap * a_cap:
                    ok = False
                    break
            if ok:
                return o
        return 0.0

    # ------------------------------------------------------------------------------------
    def _yaw(self, t_s: float) -> tuple[float, float]:
        i = bisect_right(self._yaw_t0, t_s) - 1
        if i < 0:
            return self._psi_init, 0.0
        t0, t1, psi0, dpsi = self._yaw_win[i]
        if t_s >= t1:
            return psi0 + dpsi, 0.0
        span = t1 - t0
        s, s1, _ = smoothstep5((t_s - t0) / span)
        return psi0 + dpsi * s, dpsi * s1 / span

    def sample(self, t_s: float) -> Reference:
        """Reference at mission time `t_s` (s)."""
        legs = self._legs
        if t_s >= self.duration_s:
            return self._end_ref
        if not legs or t_s <= legs[0][0]:
            yaw, rate = self._yaw(t_s)
            return Reference(self.start_enu_m, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), wrap_pi(yaw), rate)
        k = bisect_right(self.leg_start_s, t_s) - 1
        if k < 0:
            k = 0
        t0, dur, length, v, ta, tc, px, py, pz, dx, dy, dz = legs[k]
        s, sv, sa = _profile(t_s - t0, dur, length, v, ta, tc)
        x = px + s * dx
        y = py + s * dy
        z = pz + s * dz
        vx, vy, vz = sv * dx, sv * dy, sv * dz
        ax, ay, az = sa * dx, sa * dy, sa * dz
        if k > 0:
            t0p, durp, lengthp, vp, tap, tcp, _, _, _, dxp, dyp, dzp = legs[k - 1]
            if t_s < t0p + durp:
                s2, sv2, sa2 = _profile(t_s - t0p, durp, lengthp, vp, tap, tcp)
                r = lengthp - s2
                x -= r * dxp
                y -= r * dyp
                z -= r * dzp
                vx += sv2 * dxp
                vy += sv2 * dyp
                vz += sv2 * dzp
                ax += sa2 * dxp
                ay += sa2 * dyp
                az += sa2 * dzp
        yaw, rate = self._yaw(t_s)
        return Reference((x, y, z), (vx, vy, vz), (ax, ay, az), wrap_pi(yaw), rate)

    def waypoint_index(self, t_s: float) -> int:
        """1-based index of the mission waypoint being flown to (or held at) at `t_s`."""
        if not self._legs or t_s < self.leg_start_s[0]:
            return 1
        k = bisect_right(self.leg_start_s, t_s) - 1
        return self._leg_wp[k] + 1


def _leg_profiles(
    vertices: Sequence[PathVertex],
    leg_speeds_m_s: Sequence[float],
    accel: float,
    jerk_m_s3: float,
    max_climb_m_s: float,
    max_descent_m_s: float,
) -> tuple[list[Vec3], list[LegProfile]]:
    """Per leg: the unit direction and the rest-to-rest profile (cruise speed capped by the
    climb / descent limits along the leg)."""
    dirs: list[Vec3] = []
    profiles: list[LegProfile] = []
    for k in range(len(vertices) - 1):
        delta = _sub(vertices[k + 1].p_enu_m, vertices[k].p_enu_m)
        length = _norm(delta)
        if length <= 1e-9:
            raise ValueError(f"leg {k} has zero length")
        d = (delta[0] / length, delta[1] / length, delta[2] / length)
        v = float(leg_speeds_m_s[k])
        if d[2] > 1e-12:
            v = min(v, max_climb_m_s / d[2])
        elif d[2] < -1e-12:
            v = min(v, max_descent_m_s / -d[2])
        dirs.append(d)
        profiles.append(LegProfile.plan(length, v, accel, jerk_m_s3))
    return dirs, profiles


def _leg_headings(
    vertices: Sequence[PathVertex], dirs: Sequence[Vec3], initial_yaw_enu_rad: float | None
) -> tuple[float, list[float]]:
    """(initial heading, heading of each leg unwrapped along the path): a vertex's given yaw,
    else along-track, else (a vertical leg) the previous one."""
    headings: list[float | None] = []
    for k in range(len(dirs)):
        given = vertices[k + 1].yaw_enu_rad
        if given is not None:
            headings.append(float(given))
        elif math.hypot(dirs[k][0], dirs[k][1]) > 1e-6:
            headings.append(math.atan2(dirs[k][1], dirs[k][0]))
        else:
            headings.append(None)
    first = vertices[0].yaw_enu_rad if vertices[0].yaw_enu_rad is not None else initial_yaw_enu_rad
    known = [h for h in headings if h is not None]
    fallback = first if first is not None else (known[0] if known else 0.0)
    psi_init = first if first is not None else fallback
    prev = psi_init
    unwrapped: list[float] = []
    for h in headings:
        target = prev if h is None else h
        cur = prev + wrap_pi(target - prev)  # shortest turn, unwrapped
        unwrapped.append(cur)
        prev = cur
    return psi_init, unwrapped


def _profile(
    tau: float, total: float, length: float, v: float, ta: float, tc: float
) -> tuple[float, float, float]:
    """Inline copy of `LegProfile.at` on plain floats (the hot path)."""
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= total:
        return length, 0.0, 0.0
    if tau < ta:
        x = tau / ta
        x2 = x * x
        return (
            v * ta * x2 * x2 * (2.5 - 3.0 * x + x2),
            v * x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
            v / ta * 30.0 * x2 * (1.0 - x) * (1.0 - x),
        )
    if tau <= ta + tc:
        return 0.5 * v * ta + v * (tau - ta), v, 0.0
    x = (total - tau) / ta
    x2 = x * x
    return (
        length - v * ta * x2 * x2 * (2.5 - 3.0 * x + x2),
        v * x2 * x * (10.0 - 15.0 * x + 6.0 * x2),
        -v / ta * 30.0 * x2 * (1.0 - x) * (1.0 - x),
    )
