"""Parametric references with analytic derivatives: helix, lemniscate of Gerono, line, step.

Each curve is written as p(tau), p'(tau), p''(tau) in a *path time* tau. Mission time t maps to
tau through an optional smooth ramp of `ramp_s` seconds at both ends (tau' rises from 0 to 1 with
the quintic smoothstep S(t / ramp), and falls back to 0 over the last `ramp_s` seconds), so that
with a ramp the reference starts and ends at rest; without one (``ramp_s = 0``, the default) the
reference is the bare analytic curve from t = 0, as in the paper, and rests at its end point after
`duration_s`. The chain rule gives the exact derivatives:

    v = p'(tau) tau',   a = p''(tau) tau'^2 + p'(tau) tau''.

Yaw is fixed when the mission gives `yaw_deg`; otherwise it follows the horizontal tangent,
psi = atan2(p'_y, p'_x), with the analytic rate tau' (p'_x p''_y - p'_y p''_x) / (p'_x^2 + p'_y^2)
(a vertical line keeps yaw 0 = east).

Helix: centre c, radius R, tangential speed v, climb rate w (counter-clockwise seen from above):
    p = c + (R cos(v tau / R), R sin(v tau / R), w tau)          (R = 0: straight climb)
Lemniscate of Gerono, half-width A, peak speed v, omega = v / (A sqrt 2):
    p = c + (A cos(omega tau), (A / 2) sin(2 omega tau), 0)       (|p'| peaks at A omega sqrt 2)
Line: p = start + velocity * tau.
"""

from __future__ import annotations

import math

from offboard.control.types import Reference
from offboard.frames import Vec3, vec3, wrap_pi
from offboard.mission.trajectory import _integral_s, smoothstep5

_ZERO: Vec3 = (0.0, 0.0, 0.0)


class _Parametric:
    """Time-scaled analytic curve; subclasses define `_curve(tau)` -> (p, p', p'')."""

    kind = "parametric"
    waypoint_count = 1

    def __init__(self, duration_s: float, ramp_s: float, yaw_enu_rad: float | None) -> None:
        if not duration_s > 0.0:
            raise ValueError("duration must be positive")
        if ramp_s < 0.0 or 2.0 * ramp_s > duration_s:
            raise ValueError("ramp must be in [0, duration / 2]")
        self.duration_s = float(duration_s)
        self.ramp_s = float(ramp_s)
        self.tau_total_s = self.duration_s - self.ramp_s
        self.fixed_yaw_enu_rad = yaw_enu_rad
        self.start_enu_m: Vec3 = self._curve(0.0)[0]
        self.end_enu_m: Vec3 = self._curve(self.tau_total_s)[0]
        self._end_ref = Reference(self.end_enu_m, _ZERO, _ZERO, self._yaw_of(self.tau_total_s)[0], 0.0)

    def _curve(self, tau: float) -> tuple[Vec3, Vec3, Vec3]:  # pragma: no cover - abstract
        raise NotImplementedError

    def _time_scale(self, t_s: float) -> tuple[float, float, float]:
        """(tau, tau', tau'') at mission time t_s (0 <= t_s <= duration)."""
        r = self.ramp_s
        if r <= 0.0:
            return t_s, 1.0, 0.0
        if t_s < r:
            x = t_s / r
            s, s1, _ = smoothstep5(x)
            return r * _integral_s(x), s, s1 / r
        if t_s <= self.duration_s - r:
            return 0.5 * r + (t_s - r), 1.0, 0.0
        x = (self.duration_s - t_s) / r
        s, s1, _ = smoothstep5(x)
        return self.tau_total_s - r * _integral_s(x), s, -s1 / r

    def _yaw_of(self, tau: float, tau_dot: float = 0.0) -> tuple[float, float]:
        if self.fixed_yaw_enu_rad is not None:
            return wrap_pi(self.fixed_yaw_enu_rad), 0.0
        _, d1, d2 = self._curve(tau)
        h2 = d1[0] * d1[0] + d1[1] * d1[1]
        if h2 < 1e-18:
            return 0.0, 0.0
        return (math.atan2(d1[1], d1[0]), tau_dot * (d1[0] * d2[1] - d1[1] * d2[0]) / h2)

    def sample(self, t_s: float) -> Reference:
        """Reference at mission time `t_s` (s)."""
        if t_s >= self.duration_s:
            return self._end_ref
        if t_s < 0.0:
            t_s = 0.0
        tau, td, tdd = self._time_scale(t_s)
        p, d1, d2 = self._curve(tau)
        td2 = td * td
        v = (d1[0] * td, d1[1] * td, d1[2] * td)
        a = (d2[0] * td2 + d1[0] * tdd, d2[1] * td2 + d1[1] * tdd, d2[2] * td2 + d1[2] * tdd)
        if t_s == 0.0 and self.ramp_s > 0.0:
            v = _ZERO
        yaw, rate = self._yaw_of(tau, td)
        return Reference(p, v, a, yaw, rate)

    def waypoint_index(self, t_s: float) -> int:
        return 1

    @property
    def path_length_m(self) -> float:
        """Length of the path (numerical quadrature of |p'| over path time, 2000 panels)."""
        n = 2000
        h = self.tau_total_s / n
        total = 0.0
        for i in range(n):
            d1 = self._curve((i + 0.5) * h)[1]
            total += math.sqrt(d1[0] * d1[0] + d1[1] * d1[1] + d1[2] * d1[2]) * h
        return total


class HelixTrajectory(_Parametric):
    """Helix around `center_enu_m` (see the module docstring); radius 0 climbs straight up."""

    kind = "helix"

    def __init__(
        self,
        center_enu_m: Vec3,
        radius_m: float,
        speed_m_s: float,
        climb_m_s: float,
        duration_s: float,
        ramp_s: float = 0.0,
        yaw_enu_rad: float | None = None,
    ) -> None:
        self.center_enu_m = vec3(center_enu_m)
        self.radius_m = float(radius_m)
        self.speed_m_s = float(speed_m_s)
        self.climb_m_s = float(climb_m_s)
        self.omega_rad_s = self.speed_m_s / self.radius_m if self.radius_m > 0.0 else 0.0
        super().__init__(duration_s, ramp_s, yaw_enu_rad)

    def _curve(self, tau: float) -> tuple[Vec3, Vec3, Vec3]:
        cx, cy, cz = self.center_enu_m
        r, w, c = self.radius_m, self.omega_rad_s, self.climb_m_s
        th = w * tau
        co, si = math.cos(th), math.sin(th)
        return (
            (cx + r * co, cy + r * si, cz + c * tau),
            (-r * w * si, r * w * co, c),
            (-r * w * w * co, -r * w * w * si, 0.0),
        )


class LemniscateTrajectory(_Parametric):
    """Figure-eight of Gerono around `center_enu_m`, half-width `radius_m`, peak speed
    `speed_m_s` (reached at the crossing point), at constant altitude."""

    kind = "lemniscate"

    def __init__(
        self,
        center_enu_m: Vec3,
        radius_m: float,
        speed_m_s: float,
        duration_s: float,
        ramp_s: float = 0.0,
        yaw_enu_rad: float | None = None,
    ) -> None:
        self.center_enu_m = vec3(center_enu_m)
        self.radius_m = float(radius_m)
        self.speed_m_s = float(speed_m_s)
        self.omega_rad_s = self.speed_m_s / (self.radius_m * math.sqrt(2.0))
        super().__init__(duration_s, ramp_s, yaw_enu_rad)

    def _curve(self, tau: float) -> tuple[Vec3, Vec3, Vec3]:
        cx, cy, cz = self.center_enu_m
        a, w = self.radius_m, self.omega_rad_s
        th = w * tau
        c1, s1 = math.cos(th), math.sin(th)
        c2, s2 = math.cos(2.0 * th), math.sin(2.0 * th)
        return (
            (cx + a * c1, cy + 0.5 * a * s2, cz),
            (-a * w * s1, a * w * c2, 0.0),
            (-a * w * w * c1, -2.0 * a * w * w * s2, 0.0),
        )


class LineTrajectory(_Parametric):
    """Straight line from `start_enu_m` at constant `velocity_enu_m_s`."""

    kind = "line"

    def __init__(
        self,
        start_enu_m: Vec3,
        velocity_enu_m_s: Vec3,
        duration_s: float,
        ramp_s: float = 0.0,
        yaw_enu_rad: float | None = None,
    ) -> None:
        self.origin_enu_m = vec3(start_enu_m)
        self.velocity_enu_m_s = vec3(velocity_enu_m_s)
        super().__init__(duration_s, ramp_s, yaw_enu_rad)

    def _curve(self, tau: float) -> tuple[Vec3, Vec3, Vec3]:
        s, v = self.origin_enu_m, self.velocity_enu_m_s
        return ((s[0] + v[0] * tau, s[1] + v[1] * tau, s[2] + v[2] * tau), v, _ZERO)


class StepTrajectory:
    """Hover at `start_enu_m`, then at `step_at_s` jump to `start + step_enu_m` and hover there
    until `duration_s`: a deliberate discontinuity, for measuring the controller's step
    response (its velocity and acceleration references are zero throughout)."""

    kind = "step"
    waypoint_count = 2

    def __init__(
        self,
        start_enu_m: Vec3,
        step_enu_m: Vec3,
        step_at_s: float,
        duration_s: float,
        yaw_enu_rad: float | None = None,
    ) -> None:
        if not 0.0 <= step_at_s < duration_s:
            raise ValueError("the step must come before the end")
        self.start_enu_m: Vec3 = vec3(start_enu_m)
        self.step_enu_m: Vec3 = vec3(step_enu_m)
        self.end_enu_m: Vec3 = (
            self.start_enu_m[0] + self.step_enu_m[0],
            self.start_enu_m[1] + self.step_enu_m[1],
            self.start_enu_m[2] + self.step_enu_m[2],
        )
        self.step_at_s = float(step_at_s)
        self.duration_s = float(duration_s)
        yaw = wrap_pi(yaw_enu_rad) if yaw_enu_rad is not None else 0.0
        self.fixed_yaw_enu_rad = yaw_enu_rad
        self._before = Reference(self.start_enu_m, _ZERO, _ZERO, yaw, 0.0)
        self._after = Reference(self.end_enu_m, _ZERO, _ZERO, yaw, 0.0)
        self.path_length_m = math.sqrt(sum(c * c for c in self.step_enu_m))

    def sample(self, t_s: float) -> Reference:
        return self._before if t_s < self.step_at_s else self._after

    def waypoint_index(self, t_s: float) -> int:
        return 1 if t_s < self.step_at_s else 2
