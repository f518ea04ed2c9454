"""The daemon's control step, one per accepted state sample, in three named steps:

1. `_take_state`: the sample goes to the supervisor and the protocol (which may answer);
2. `_control`: the reference of the flight plan at the sample's vehicle time and the
   controller's setpoint for it (a level idle setpoint on the ground, before arming);
3. `_send_setpoint`: SET_ATTITUDE_TARGET out at once, the latency and the flight-log record,
   then the supervisor's in-flight checks and the end of the plan.

In position mode (`DaemonOptions.setpoint == "position"`) step 2 is the reference alone
(`_reference_only`), sent as SET_POSITION_TARGET_LOCAL_NED (position, velocity, acceleration,
yaw) at `position_setpoint_rate_hz`: PX4's own position controller flies it. The same plan, the
same records, the same checks: the baseline a PX4 user has without this project.

The sample's vehicle time is the controller's time. Controller step time is measured with
`time.perf_counter`; everything else reads the link's clock.
"""

from __future__ import annotations

import math
import time
from typing import Any, NamedTuple

from offboard import frames
from offboard.control.interface import PredictiveController
from offboard.control.types import Reference, VehicleState
from offboard.daemon.base import DaemonBase
from offboard.daemon.flightlog import StepRecord
from offboard.daemon.plan import FlightPlan
from offboard.daemon.supervisor import Failsafe
from offboard.daemon.traffic import TrafficPicture
from offboard.geometry import signed_distance
from offboard.link import messages
from offboard.link.protocol import ExitReason, OffboardProtocol, Phase


def _control_fields(out: Any) -> tuple[Any, tuple[float, float, float], tuple[str, ...], float, bool]:
    """(AttitudeTarget, u_enu_m_s2, active constraint labels, clearance_m, infeasible) of a
    `ControlOutput` (offboard.control.interface). An output flagged invalid is an error."""
    diag = out.diagnostics
    if not diag.valid:
        raise ValueError("the controller reported unusable input (diagnostics.valid = False)")
    u = out.accel_enu_m_s2
    return (
        out.target,
        (float(u[0]), float(u[1]), float(u[2])),
        tuple(diag.active_constraints),
        float(diag.clearance_m),
        bool(diag.infeasible),
    )


_NO_OBSERVER = (math.nan, math.nan, math.nan, math.nan)
_NO_ACCEL = (math.nan, math.nan, math.nan)
_NO_QUAT = (math.nan, math.nan, math.nan, math.nan)


def _observer_fields(out: Any) -> tuple[float, float, float, float]:
    """(D_e, D_n, D_u, drag) of the offset-free law's diagnostics, NaN where a controller has
    no observer (baselines whose diagnostics lack the fields included)."""
    diag = out.diagnostics
    d = getattr(diag, "disturbance_enu_m_s2", None)
    if d is None:
        return _NO_OBSERVER
    return (float(d[0]), float(d[1]), float(d[2]), float(getattr(diag, "drag_per_s", math.nan)))


class Control(NamedTuple):
    """What `_control` decided for one sample (a NamedTuple: built on every step, and cheaper
    to build than a dataclass)."""

    phase: Phase  # the protocol's, when the sample came in
    ref: Reference
    plan_phase: str
    waypoint: int
    q_ned_frd: tuple[float, float, float, float]
    thrust_norm: float
    accel_enu_m_s2: tuple[float, float, float]
    active: tuple[str, ...]
    clearance_m: float
    infeasible: bool
    step_s: float
    observer: tuple[float, float, float, float]


class ControlStep(DaemonBase):
    """state -> control -> send, for every accepted state sample."""

    def _on_state(self, state: VehicleState, t_recv: float) -> None:
        proto = self.proto
        assert proto is not None
        if not self._take_state(proto, state, t_recv):
            return
        if self._position_period_s:
            # PX4 flies the reference itself: a trajectory point per period, no law
            if state.t_s - self._last_position_sp_t < self._position_period_s - 1e-3:
                return
            self._last_position_sp_t = state.t_s
            ctl: Control | None = self._reference_only(proto, state)
        else:
            ctl = self._control(proto, state, t_recv)
        if ctl is not None:
            self._send_setpoint(proto, state, t_recv, ctl)

    # -- 1. state ------------------------------------------------------------------------------
    def _take_state(self, proto: OffboardProtocol, state: VehicleState, t_recv: float) -> bool:
        """Record the sample; True when a setpoint is to be computed for it (the protocol
        streams setpoints)."""
        self._last_state = state
        self.supervisor.state_received(t_recv)
        answer = proto.on_state(state.t_s, t_recv)
        if answer:  # usually nothing: skip `_send`'s clock read (once per sample)
            self._send(answer)
        if not proto.streaming:
            return False
        if self.controller is None and not self._position_period_s:  # setup ended in this batch
            self._build_controller(t_recv)
        return True

    # -- 2. control ----------------------------------------------------------------------------
    def _plan_reference(self, proto: OffboardProtocol, state: VehicleState, t_recv: float) -> tuple:
        """(phase, flying, armed, reference, plan phase, waypoint) for `state`: the flight
        plan's reference while flying, else the vehicle's own position and yaw."""
        phase = proto.phase
        flying = phase in (Phase.FLYING, Phase.FINISHING)
        armed = bool(proto.status and proto.status.armed)
        if flying:
            plan = self.plan if self.plan is not None else self._start_flight(state, t_recv)
            t = state.t_s
            ref = plan.reference(t)
            plan_phase = "takeoff" if plan.in_takeoff(t) else ("hold" if plan.done(t) else "mission")
            waypoint = plan.waypoint_index(t)
        else:
            ref = Reference(state.p_enu_m, yaw_enu_rad=frames.quat_to_euler_zyx(state.q_enu_flu)[2])
            plan_phase = "prearm" if not armed else ("paused" if phase is Phase.PAUSED else "hold")
            waypoint = 0
        return phase, flying, armed, ref, plan_phase, waypoint

    def _reference_only(self, proto: OffboardProtocol, state: VehicleState) -> Control:
        """The setpoint of the position mode: the reference, for PX4's own controller."""
        phase, _flying, _armed, ref, plan_phase, waypoint = self._plan_reference(proto, state, state.t_s)
        return Control(
            phase,
            ref,
            plan_phase,
            waypoint,
            _NO_QUAT,
            math.nan,
            _NO_ACCEL,
            (),
            self._clearance(state.p_enu_m),
            False,
            math.nan,
            _NO_OBSERVER,
        )

    def _give_traffic(self, pic: TrafficPicture, state: VehicleState, t_recv: float) -> None:
        """The live tracks to the law (stale ones dropped, with their log lines)."""
        tracks = pic.tracks(state.t_s)
        self._traffic_events(t_recv)
        set_traffic = getattr(self.controller, "set_traffic", None)
        if set_traffic is not None and self.opt.traffic is not None:
            set_traffic(tracks, self.opt.traffic)

    def _clearance(self, p_enu_m: tuple[float, float, float]) -> float:
        """Smallest signed distance to the mission's zones (inf without zones)."""
        zones = getattr(self.mission, "zones", ())
        return min((signed_distance(z, p_enu_m)[0] for z in zones), default=math.inf)

    def _control(self, proto: OffboardProtocol, state: VehicleState, t_recv: float) -> Control | None:
        """The reference and the setpoint for `state`; None when the controller failed (the
        protocol is then in failsafe: hold)."""
        phase, flying, armed, ref, plan_phase, waypoint = self._plan_reference(proto, state, t_recv)
        if not (flying or armed):  # on the ground: level, idle thrust (PX4 ignores it until armed)
            yaw_ned = frames.yaw_ned_from_enu(ref.yaw_enu_rad)
            q_idle = frames.euler_zyx_to_quat(0.0, 0.0, yaw_ned)
            return Control(
                phase,
                ref,
                plan_phase,
                waypoint,
                q_idle,
                self.opt.ground_idle_thrust,
                _NO_ACCEL,
                (),
                math.nan,
                False,
                math.nan,
                _NO_OBSERVER,
            )
        t_c = time.perf_counter()
        try:
            pic = self.traffic
            if pic is not None:
                self._give_traffic(pic, state, t_recv)
            out = self.controller.update(state, ref)
            target, u, active, clearance, infeasible = _control_fields(out)
            obs = _observer_fields(out)
            q_ned_frd = frames.q_ned_frd_from_q_enu_flu(target.q_enu_flu)
            thrust = float(target.thrust_norm)
            if not math.isfinite(thrust):
                raise ValueError(f"thrust {thrust} is not finite")
        except Exception as exc:  # never crash the control loop: hold and report
            self._failsafe(
                Failsafe(ExitReason.CONTROLLER_ERROR, "hold", f"{type(exc).__name__}: {exc}"), t_recv
            )
            return None
        step_s = time.perf_counter() - t_c
        self._steps.append(step_s)
        thrust = min(1.0, max(0.0, thrust))
        return Control(
            phase, ref, plan_phase, waypoint, q_ned_frd, thrust, u, active, clearance, infeasible, step_s, obs
        )

    def _start_flight(self, state: VehicleState, t_recv: float) -> FlightPlan:
        """The flight plan from the vehicle's position and yaw at `state` (take-off, then the
        mission from where it was left); the controller starts afresh."""
        yaw0 = frames.quat_to_euler_zyx(state.q_enu_flu)[2]
        plan = self.plan = FlightPlan(
            self.mission.trajectory,
            state.p_enu_m,
            yaw0,
            state.t_s,
            self.opt.takeoff,
            mission_start_s=self._resume_mission_s,
        )
        if self._flight_t0_s is None:
            self._flight_t0_s = state.t_s
        # a new flight: the offset-free law's observer starts from its priors, and holds
        # until lift-off when the daemon armed the vehicle itself (it is on the ground)
        reset = getattr(self.controller, "reset", None)
        if isinstance(self.controller, PredictiveController):
            self.controller.reset(on_ground=self.opt.arm and self._resume_mission_s == 0.0)
        elif reset is not None:
            reset()
        self._event(
            t_recv,
            f"flight starts at t = {state.t_s:.3f} s: take-off "
            f"{plan.takeoff_end_s - state.t_s:.2f} s, mission "
            f"{plan.end_s - plan.takeoff_end_s:.2f} s",
        )
        return plan

    # -- 3. send -------------------------------------------------------------------------------
    def _send_setpoint(
        self, proto: OffboardProtocol, state: VehicleState, t_recv: float, ctl: Control
    ) -> None:
        """SET_ATTITUDE_TARGET for `ctl` out at once; latency, the step's record; the in-flight
        checks (infeasible, geofence) and the end of the plan."""
        # time_boot_ms of the setpoint = the vehicle time of the sample it answers (PX4 ignores
        # the field; it tells the autopilot, the bundled SITL's lockstep and a log reader exactly
        # which sample each setpoint was computed from)
        phase, ref, plan_phase, waypoint, q_ned_frd, thrust, u, active, clearance, infeasible, step_s, obs = (
            ctl
        )
        ms = int(round(state.t_s * 1000.0))
        if self._position_period_s:
            sp = messages.set_position_target_local_ned(
                ms,
                self.target_system,
                1,
                frames.enu_to_ned(ref.p_enu_m),
                frames.enu_to_ned(ref.v_enu_m_s),
                frames.enu_to_ned(ref.a_enu_m_s2),
                frames.yaw_ned_from_enu(ref.yaw_enu_rad),
            )
        else:
            sp = messages.set_attitude_target(ms, self.target_system, 1, q_ned_frd, thrust)
        self._processing.append(time.perf_counter() - t_recv if self._perf_link else math.nan)
        t_sent = self.link.send(sp)
        latency = t_sent - t_recv
        self._latency.append(latency)
        answer = proto.setpoint_sent(sp, state.t_s, t_sent)
        if answer:  # usually nothing: skip `_send`'s clock read (once per setpoint)
            self._send(answer)
        err = math.dist(state.p_enu_m, ref.p_enu_m)
        self._last_err, self._last_clearance, self._last_ref = err, clearance, ref
        flight_log = self.flight_log
        if flight_log is not None or self.opt.keep_records:
            rec = StepRecord(
                state.t_s,
                t_recv - self._t0,
                phase.value,
                plan_phase,
                waypoint,
                *state.p_enu_m,
                *state.v_enu_m_s,
                *state.q_enu_flu,
                *ref.p_enu_m,
                *ref.v_enu_m_s,
                *ref.a_enu_m_s2,
                ref.yaw_enu_rad,
                *u,
                *q_ned_frd,
                thrust,
                err,
                clearance,
                ";".join(active),
                int(infeasible),
                latency * 1e6,
                step_s * 1e6,
                *obs,
            )
            if flight_log is not None:
                flight_log.write(rec)
            if self.opt.keep_records:
                self._records.append(rec)
        if proto.phase is Phase.FLYING and self.plan is not None:
            # Rows of other aircraft that cannot all be met (a crowd closing from several sides)
            # are no reason to hand over to PX4's Hold, which avoids nothing: the law keeps
            # flying the least-violating command (the zones' slack stage) and the episode is
            # counted; infeasible static zones alone still fail safe.
            if infeasible and any(a.startswith("traffic:") for a in active):
                self.traffic_infeasible_steps += 1
                if self.traffic_infeasible_steps == 1:
                    self._event(
                        t_recv,
                        "traffic: the rows of other aircraft cannot all be met; flying the "
                        "least-violating command (counted, logged once)",
                    )
                infeasible = False
            fs = self.supervisor.check_control(state.t_s, infeasible, self._geofence_breach(state.p_enu_m))
            if fs is not None:
                self._failsafe(fs, t_sent)
            elif self.plan.done(state.t_s):
                self._send(proto.finish(str(getattr(self.mission, "on_complete", "hold")), t_sent))

    def _geofence_breach(self, p_enu_m: tuple[float, float, float]) -> str | None:
        fence = getattr(self.mission, "geofence", None)
        return None if fence is None else fence.breach(p_enu_m)
