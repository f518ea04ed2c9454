"""The outer position law's parameters (`PositionParams`): the paper's prediction time, PX4's
thrust and tilt limits, the zone constraint's mode, and the offset-free, lag-aware law's model
(see `offboard.control.position` and `offboard.control.offset_free`), validated on construction
with a ConfigError naming the field; the per-params constants of the step are derived here once.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field

from offboard.control.fields import build_dataclass, positive_float
from offboard.control.limits import tilt_rows
from offboard.control.zones import ZONE_MODES
from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2, Vec3


@dataclass(frozen=True, slots=True)
class PositionParams:
    """Outer-loop parameters.

    h_s: prediction time (s), the one tuning knob (w_n = sqrt(2)/h).
    hover_thrust_norm: PX4 MPC_THR_HOVER, normalized thrust that hovers (0..1).
    thrust_min_norm, thrust_max_norm: normalized collective thrust range (PX4 MPC_THR_MIN 0.12,
        MPC_THR_MAX 1.0); thrust_min_norm > 0 keeps body z well defined.
    tilt_max_deg: maximum tilt of the thrust vector from vertical (PX4 MPC_TILTMAX_AIR), deg.
    zone_mode: "barrier" (exponential CBF, default) or "one_step" (paper eq. 15).
    barrier_omega_rad_s: barrier rate w (k0 = w^2, k1 = 2 w), rad/s.
    zone_margin_m: extra clearance added to every zone, m.
    tilt_facets: number of linear facets of the (inscribed) tilt cone, >= 4.
    barrier_braking_m_s2: the speed-aware barrier (0 = off: constant barrier_omega_rad_s). The
        barrier's rate is chosen per zone and step from the approach speed s toward the zone:
        w = clamp(e * a_b / s, barrier_omega_rad_s, barrier_omega_max_rad_s), the largest rate
        whose critically damped braking from s peaks at a_b = this value (peak s w / e); slow
        or tangential passes get the fast rate (no hold-back at a detour's margin), fast
        approaches the slow one (braking starts early).
    barrier_omega_max_rad_s: the speed-aware barrier's fastest rate, rad/s.

    The offset-free, lag-aware law (`offboard.control.offset_free`; all 0 = the paper's law):
    lag_tau_s: time constant of the autopilot's first-order response from commanded to
        achieved acceleration (attitude + thrust), s; > 0 selects the relative-degree-3 law.
    delay_s: delay from a telemetry sample's time to the moment a setpoint computed from it
        starts acting (transport + autopilot dead time), s; predicted across.
    observer_bandwidth_rad_s: disturbance observer bandwidth (both poles), rad/s; 0 = no
        observer.
    disturbance_max_m_s2: bound on the estimated constant disturbance, m/s^2 per axis.
    drag_per_s: the linear drag coefficient (k/m, 1/s) the law starts from (drag -k/m v).
    drag_adapt: adaptation gain of the online drag estimate (1/m^2, 0 = fixed at drag_per_s).
    drag_max_per_s: upper bound of the drag estimate, 1/s (the lower bound is 0).
    velocity_bias_rad_s: bandwidth of the velocity-consistency filter, rad/s (0 = off): the law
        uses the telemetry's velocity plus a low-passed estimate of its disagreement with the
        derivative of the telemetry's position (PX4's EKF2 velocity drifts from its own
        position's derivative by 0.1-0.3 m/s in a manoeuvre); no lag on the consistent part.
    """

    h_s: float
    hover_thrust_norm: float = 0.5
    thrust_min_norm: float = 0.12
    thrust_max_norm: float = 1.0
    tilt_max_deg: float = 45.0
    zone_mode: str = "barrier"
    barrier_omega_rad_s: float = 1.0
    zone_margin_m: float = 0.0
    tilt_facets: int = 8
    barrier_braking_m_s2: float = 0.0
    barrier_omega_max_rad_s: float = 4.0
    lag_tau_s: float = 0.0
    delay_s: float = 0.0
    observer_bandwidth_rad_s: float = 0.0
    disturbance_max_m_s2: float = 4.0
    drag_per_s: float = 0.0
    drag_adapt: float = 0.0
    drag_max_per_s: float = 3.0
    velocity_bias_rad_s: float = 0.0
    # derived (not part of init/equality)
    _tilt_rows: tuple[tuple[float, float, float, float], ...] = field(
        init=False, repr=False, compare=False, default=()
    )
    _t_min: float = field(init=False, repr=False, compare=False, default=0.0)
    _t_max: float = field(init=False, repr=False, compare=False, default=0.0)
    _tan_tilt: float = field(init=False, repr=False, compare=False, default=0.0)
    _cos_sector: float = field(init=False, repr=False, compare=False, default=0.0)
    _sector: float = field(init=False, repr=False, compare=False, default=0.0)
    _limit_a: tuple[Vec3, ...] = field(init=False, repr=False, compare=False, default=())
    _limit_b: tuple[float, ...] = field(init=False, repr=False, compare=False, default=())
    _barrier_brake: float = field(init=False, repr=False, compare=False, default=0.0)

    def __post_init__(self) -> None:
        # checked in field order (the first bad field is the one reported), then derived
        self._check_limits()
        self._check_zones_and_law()
        self._derive()

    def _check_limits(self) -> None:
        """h_s, the thrust range around the hover thrust, the tilt limit."""
        s = object.__setattr__
        s(self, "h_s", positive_float(self.h_s, "h_s", "s"))
        th = positive_float(self.hover_thrust_norm, "hover_thrust_norm", "normalized thrust (0..1)")
        if th >= 1.0:
            raise ConfigError(
                "hover_thrust_norm", f"{th} is not below 1", "give PX4's MPC_THR_HOVER, e.g. 0.5"
            )
        s(self, "hover_thrust_norm", th)
        tmin = positive_float(self.thrust_min_norm, "thrust_min_norm", "normalized thrust (0..1)")
        tmax = positive_float(self.thrust_max_norm, "thrust_max_norm", "normalized thrust (0..1)")
        if tmax > 1.0:
            raise ConfigError("thrust_max_norm", f"{tmax} is above 1", "give a value in (0, 1]")
        if not tmin < th < tmax:
            raise ConfigError(
                "hover_thrust_norm",
                f"{th} is not between thrust_min_norm = {tmin} and thrust_max_norm = {tmax}",
                "the vehicle must be able to hover inside the thrust range",
            )
        s(self, "thrust_min_norm", tmin)
        s(self, "thrust_max_norm", tmax)
        tilt = positive_float(self.tilt_max_deg, "tilt_max_deg", "deg")
        if tilt >= 90.0:
            raise ConfigError(
                "tilt_max_deg", f"{tilt} is not below 90", "give a tilt in (0, 90) deg, e.g. 45"
            )
        s(self, "tilt_max_deg", tilt)

    def _check_zones_and_law(self) -> None:
        """The zone constraint's settings, the tilt facets, the offset-free law's model."""
        s = object.__setattr__
        if self.zone_mode not in ZONE_MODES:
            raise ConfigError(
                "zone_mode", f"{self.zone_mode!r} is not a zone mode", "use one of: " + ", ".join(ZONE_MODES)
            )
        s(
            self,
            "barrier_omega_rad_s",
            positive_float(self.barrier_omega_rad_s, "barrier_omega_rad_s", "rad/s"),
        )
        try:
            margin = float(self.zone_margin_m)
        except (TypeError, ValueError):
            raise ConfigError(
                "zone_margin_m", f"{self.zone_margin_m!r} is not a number", "give metres >= 0"
            ) from None
        if not (math.isfinite(margin) and margin >= 0.0):
            raise ConfigError("zone_margin_m", f"{margin} is not a finite number >= 0", "give metres >= 0")
        s(self, "zone_margin_m", margin)
        if not (
            isinstance(self.tilt_facets, int)
            and not isinstance(self.tilt_facets, bool)
            and 4 <= self.tilt_facets <= 64
        ):
            raise ConfigError(
                "tilt_facets", f"{self.tilt_facets!r} is not an integer in 4..64", "give e.g. 8"
            )
        for name, unit in (
            ("barrier_braking_m_s2", "m/s^2"),
            ("lag_tau_s", "s"),
            ("delay_s", "s"),
            ("observer_bandwidth_rad_s", "rad/s"),
            ("drag_per_s", "1/s"),
            ("drag_adapt", "1/m^2"),
            ("velocity_bias_rad_s", "rad/s"),
        ):
            s(self, name, _nonneg(getattr(self, name), name, unit))
        for name, unit in (
            ("barrier_omega_max_rad_s", "rad/s"),
            ("disturbance_max_m_s2", "m/s^2"),
            ("drag_max_per_s", "1/s"),
        ):
            s(self, name, positive_float(getattr(self, name), name, unit))
        if self.barrier_omega_max_rad_s < self.barrier_omega_rad_s:
            raise ConfigError(
                "barrier_omega_max_rad_s",
                f"{self.barrier_omega_max_rad_s} is below barrier_omega_rad_s = {self.barrier_omega_rad_s}",
                "the fastest rate must be at least the base rate",
            )
        if self.drag_per_s > self.drag_max_per_s:
            raise ConfigError(
                "drag_per_s",
                f"{self.drag_per_s} is above drag_max_per_s = {self.drag_max_per_s}",
                "raise drag_max_per_s or lower drag_per_s",
            )
        if self.delay_s > 0.5:
            raise ConfigError(
                "delay_s",
                f"{self.delay_s} s is not a control-loop delay",
                "give the telemetry-to-actuation delay in seconds, e.g. 0.05",
            )

    def _derive(self) -> None:
        """The per-params constants of the step (thrust bounds in m/s^2, tilt rows, ...)."""
        s = object.__setattr__
        th, tmin, tmax, tilt = (
            self.hover_thrust_norm,
            self.thrust_min_norm,
            self.thrust_max_norm,
            self.tilt_max_deg,
        )
        s(self, "_barrier_brake", math.e * self.barrier_braking_m_s2)
        g = GRAVITY_M_S2
        s(self, "_t_min", g * tmin / th)
        s(self, "_t_max", g * tmax / th)
        s(self, "_tan_tilt", math.tan(math.radians(tilt)))
        rows = tuple(tilt_rows(math.radians(tilt), self.tilt_facets))
        s(self, "_cos_sector", math.cos(math.pi / self.tilt_facets))
        s(self, "_sector", 2.0 * math.pi / self.tilt_facets)
        s(self, "_tilt_rows", rows)
        # limit rows of the projection: T_z >= t_min, then the tilt facets (scanned lazily)
        s(self, "_limit_a", ((0.0, 0.0, 1.0),) + tuple(r[:3] for r in rows))
        s(self, "_limit_b", (self._t_min - g,) + tuple(r[3] for r in rows))

    @classmethod
    def from_dict(cls, data: Mapping[str, object], prefix: str = "") -> PositionParams:
        """From a mapping of the public fields; unknown keys are a ConfigError naming the key."""
        return build_dataclass(cls, data, prefix)


def _nonneg(value: object, name: str, unit: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type] # any object: a non-number is the TypeError below
    except (TypeError, ValueError):
        raise ConfigError(name, f"{value!r} is not a number", f"give {unit} >= 0") from None
    if isinstance(value, bool) or not (math.isfinite(v) and v >= 0.0):
        raise ConfigError(name, f"{value!r} is not a finite number >= 0", f"give {unit} >= 0 (0 = off)")
    return v
