"""The controller interface shared by the daemon, the SITL tools and the baselines.

A controller is configured once (parameters, no-fly zones, hover thrust) and then called once
per sample with the vehicle state and the reference at that instant; time is in the state
(`VehicleState.t_s`, vehicle time), never read from a clock::

    class Controller(Protocol):
        def update(self, state: VehicleState, ref: Reference) -> ControlOutput: ...
        def reset(self) -> None: ...

* `update` must never raise: bad input (NaN, inf) gives a level hover command at the hover
  thrust and `diagnostics.valid = False`; the caller (the daemon's supervisor) decides what to
  do about it.
* `reset` clears internal state (integrators, filters) when the daemon (re)enters offboard;
  the predictive controller is stateless and does nothing.
* Everything is in the control frame: world ENU, body FLU (see `offboard.frames`); the daemon
  converts `ControlOutput.target.q_enu_flu` to PX4's q_ned_frd at the link edge with
  `offboard.frames.q_ned_frd_from_q_enu_flu`, and sends `target.thrust_norm` as
  SET_ATTITUDE_TARGET.thrust (normalized 0..1, t = t_hover * |u + g e3| / g).

`ControlOutput` (frozen):
    target            AttitudeTarget(q_enu_flu, thrust_norm)
    accel_enu_m_s2    the commanded acceleration u (after constraints), m/s^2
    diagnostics       Diagnostics: active constraint labels and multipliers, saturation flags,
                      clearance to the nearest zone, infeasible flag, validity.

`PredictiveController(params, zones)` implements it with the paper's predictive position law
(`offboard.control.position.position_step`, prepared once as a `PositionLaw`). Baselines (PX4 cascade, SMPC) implement the same
Protocol; they fill the diagnostics they have and leave the rest at the defaults.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from typing import Protocol, runtime_checkable

from offboard.control.offset_free import ObserverState, OffsetFreeLaw
from offboard.control.params import ControllerParams
from offboard.control.position import PositionLaw, PositionParams
from offboard.control.position import control_output as control_output  # re-exported (was defined here)
from offboard.control.setpoint import attitude_from_thrust
from offboard.control.traffic import (
    Y_T,
    PackedTraffic,
    TrafficParams,
    TrafficTrack,
    new_yield_state,
    repack,
    yield_at_rest,
)
from offboard.control.types import AttitudeTarget, Reference, VehicleState
from offboard.control.types import ControlOutput as ControlOutput  # re-exported (was defined here)
from offboard.control.types import Diagnostics as Diagnostics  # re-exported (was defined here)
from offboard.frames import GRAVITY_M_S2
from offboard.geometry import CylinderZone, PolygonZone, SphereZone, Zone, min_clearance
from offboard.jit import warmer


@runtime_checkable
class Controller(Protocol):
    """Configured once, then `update` per sample; `update` never raises."""

    def update(self, state: VehicleState, ref: Reference) -> ControlOutput: ...

    def reset(self) -> None: ...


def hover_output(
    hover_thrust_norm: float, yaw_enu_rad: float = 0.0, valid: bool = False, clearance_m: float = math.inf
) -> ControlOutput:
    """Level attitude at hover thrust: the safe answer to unusable input."""
    yaw = yaw_enu_rad if isinstance(yaw_enu_rad, (int, float)) and math.isfinite(yaw_enu_rad) else 0.0
    q = attitude_from_thrust(0.0, 0.0, GRAVITY_M_S2, yaw)
    return ControlOutput(
        AttitudeTarget(q, hover_thrust_norm),
        (0.0, 0.0, 0.0),
        Diagnostics(valid=valid, clearance_m=clearance_m),
    )


def invalid_output(
    hover_thrust_norm: float, zones: Iterable[Zone], state: object, ref: object
) -> ControlOutput:
    """The answer to input a controller could not use: a level hover command flagged invalid,
    with the clearance at the state's position when it can be computed (NaN otherwise)."""
    try:
        # `state` is whatever the caller could not use: a missing p_enu_m is caught below
        clearance = min_clearance(zones, state.p_enu_m)  # type: ignore[attr-defined]
    except Exception:
        clearance = math.nan
    return hover_output(hover_thrust_norm, getattr(ref, "yaw_enu_rad", 0.0), False, clearance)


class PredictiveController:
    """The paper's continuous predictive position controller with no-fly zones.

    `params`: a `ControllerParams` (uses its `.position`) or a `PositionParams`; `zones`: the
    no-fly zones (ENU). With the paper's law (lag_tau_s, delay_s and observer_bandwidth_rad_s
    all 0) it is stateless between calls; otherwise it runs the offset-free, lag-aware law
    (`offboard.control.offset_free`), whose observer `reset()` clears."""

    def __init__(self, params: ControllerParams | PositionParams, zones: Iterable[Zone] = ()) -> None:
        self.position_params: PositionParams = (
            params.position if isinstance(params, ControllerParams) else params
        )
        if not isinstance(self.position_params, PositionParams):
            raise TypeError("params must be ControllerParams or PositionParams")
        self.zones: tuple[Zone, ...] = tuple(zones)
        pp = self.position_params
        self.offset_free = (
            pp.lag_tau_s > 0.0
            or pp.delay_s > 0.0
            or pp.observer_bandwidth_rad_s > 0.0
            or pp.drag_per_s > 0.0
            or pp.velocity_bias_rad_s > 0.0
        )
        self._law = PositionLaw(pp, self.zones)  # zone constants, once
        self._of = OffsetFreeLaw(pp, self.zones) if self.offset_free else None
        self._traffic: tuple[TrafficTrack, ...] = ()
        self._packed = PackedTraffic(())
        self._tparams = TrafficParams()
        #: the paper's law's right-of-way smoother (`traffic.smooth_yield`; the offset-free law
        #: keeps its own)
        self._ys = new_yield_state()

    @property
    def hover_thrust_norm(self) -> float:
        return self.position_params.hover_thrust_norm

    @property
    def observer(self) -> ObserverState | None:
        """The offset-free law's estimates (None for the paper's stateless law)."""
        return None if self._of is None else self._of.observer

    def reset(self, on_ground: bool = False) -> None:
        """Clear the offset-free law's observer and setpoint history (the paper's law is a pure
        function of the current sample: nothing to clear). `on_ground`: the flight starts on the
        ground (the observer holds until lift-off)."""
        self._ys = new_yield_state()
        if self._of is not None:
            self._of.reset(on_ground)

    def set_zones(self, zones: Iterable[Zone]) -> None:
        """Replace the no-fly zones in flight (a fence uploaded to the autopilot): both laws'
        zone constants are rebuilt at once; the offset-free observer's state is kept."""
        new = tuple(zones)
        law = PositionLaw(self.position_params, new)
        if self._of is not None:
            self._of.set_zones(new)
        self._law = law
        self.zones = new

    def set_traffic(self, tracks: Iterable[TrafficTrack], params: TrafficParams) -> None:
        """Other aircraft to keep clear of from the next step on (moving-sphere rows,
        `offboard.control.traffic`); () clears them."""
        self._traffic = tuple(tracks)
        self._tparams = params
        if self._of is not None:
            self._of.set_traffic(self._traffic, params)
        else:
            self._packed = repack(self._packed, self._traffic)  # the paper's law's steps read it packed

    def update(self, state: VehicleState, ref: Reference) -> ControlOutput:
        try:
            of = self._of
            if of is not None:
                return of.control(state, ref)
            ys = self._ys
            if self._traffic or ys[Y_T] == ys[Y_T]:  # traffic, or an offset still decaying
                out = self._law.step(state, ref, self._packed, self._tparams, ys)
                if not self._traffic and yield_at_rest(ys):
                    ys[Y_T] = math.nan  # settled with nothing around: skip until traffic returns
                return control_output(out)
            return control_output(self._law.step(state, ref))
        except Exception:
            return invalid_output(self.hover_thrust_norm, self.zones, state, ref)


@warmer
def _warm_up_laws() -> None:
    """The outer laws' compiled steps as flight calls them (`offboard.jit.warm_up`): the
    offset-free default and the paper's law in the one_step and barrier modes, over every zone
    kind, with and without another aircraft nearby."""
    from dataclasses import replace  # lazy: the warm-up alone needs it

    from offboard.control.params import DEFAULT, PAPER  # lazy: params imports this module's types

    zones = (
        SphereZone((6.0, 0.0, 10.0), 3.0, "s"),
        CylinderZone((-5.0, -4.0), 2.0, 0.0, 12.0, "c"),
        PolygonZone(((2.0, -8.0), (6.0, -8.0), (6.0, -4.0), (3.0, -3.0)), 0.0, 25.0, "convex"),
        PolygonZone(((-8.0, 3.0), (-3.0, 3.0), (-3.0, 8.0), (-5.0, 5.0), (-8.0, 8.0)), 8.0, 11.0, "notch"),
    )
    ref = Reference((0.0, 0.0, 10.0), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    ctl = PredictiveController(DEFAULT, zones)
    for k in range(3):
        if k == 2:
            track = TrafficTrack("traffic:warm-up:1", (3.0, 0.0, 10.0), (-1.0, 0.0, 0.0), 0.02, 1.0)
            ctl.set_traffic((track,), TrafficParams())
        ctl.update(VehicleState(0.01 * k, (0.0, 0.0, 10.0), (1.0, 0.0, 0.0)), ref)
    for mode in ("one_step", "barrier"):  # barrier: `rows.outer_step_kernel`, the one-call step
        PositionLaw(replace(PAPER.position, zone_mode=mode), zones).step(
            VehicleState(0.0, (0.0, 0.0, 10.0), (1.0, 0.0, 0.0)), ref
        )
