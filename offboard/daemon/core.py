"""The offboard daemon: telemetry -> state -> controller -> SET_ATTITUDE_TARGET, supervised.

Event-driven, one thread, one reader: `Link.poll` returns every message that arrived and
`_dispatch` hands each to its handler. A setpoint is computed for every accepted state sample
(LOCAL_POSITION_NED with the latest ATTITUDE_QUATERNION, or ODOMETRY), using the sample's vehicle
time as controller time, and sent at once; the protocol's watchdog re-sends the last setpoint if
telemetry slows below 20 Hz. Heartbeats, command timeouts and failsafe checks run on the link's
clock between messages.

`Daemon` is put together by job: the run loop here (heartbeat wait, setup, ticks, supervision,
result), the message handlers (`offboard.daemon.intake`), the control step
(`offboard.daemon.step`: state -> control -> send), the live fence updates
(`offboard.daemon.live_fence`), on the state and helpers of `offboard.daemon.base`.

These modules are the I/O edge: they read clocks through the `Link` (`link.now()`) and measure
controller step time with `time.perf_counter`. Everything they decide with is pure
(`OffboardProtocol`, `Supervisor`, `FlightPlan`, `TelemetryDecoder`).
"""

from __future__ import annotations

import gc
import math
from dataclasses import replace

from offboard.daemon.base import DEFAULT_OPTIONS, DaemonBase
from offboard.daemon.intake import (
    HANDLED_MESSAGE_IDS,
    PLAN_MESSAGE_IDS,
    PLAN_MESSAGES,
    UNREAD_STATE_IDS,
    TelemetryIntake,
)
from offboard.daemon.options import AUTOPILOT_PARAMS, STATE_SOURCES, DaemonOptions
from offboard.daemon.result import STATS_WINDOW, Result, Stats
from offboard.daemon.supervisor import Failsafe
from offboard.daemon.traffic import TrafficPicture
from offboard.errors import HeartbeatTimeout
from offboard.jit import warm_up
from offboard.link import px4
from offboard.link.address import parse_connection
from offboard.link.announce import Announcer, no_heartbeat_hint
from offboard.link.mission_protocol import MissionTransferConfig
from offboard.link.plan_watch import PlanWatcher
from offboard.link.protocol import ExitReason, OffboardProtocol, Phase, ProtocolConfig
from offboard.link.traffic import DECODERS as TRAFFIC_DECODERS
from offboard.link.traffic import TRAFFIC_MESSAGE_IDS
from offboard.link.transport import MavlinkTransport

__all__ = [
    "AUTOPILOT_PARAMS",
    "DEFAULT_OPTIONS",
    "HANDLED_MESSAGE_IDS",
    "PLAN_MESSAGES",
    "PLAN_MESSAGE_IDS",
    "STATE_SOURCES",
    "STATS_WINDOW",
    "Daemon",
    "DaemonBase",
    "DaemonOptions",
    "Result",
    "Stats",
]


class Daemon(TelemetryIntake):
    """Flies `mission` through `link`. `controller` has `update(state, ref) -> ControlOutput`;
    None builds the predictive controller from `controller_params` (with the autopilot's
    MPC_THR_HOVER / MPC_TILTMAX_AIR when they are read) and the mission's zones.

    `autopilot_plan` (an `offboard.daemon.autopilot_plan.AutopilotPlan`: `mission` was
    downloaded from the autopilot): the daemon watches MISSION_CURRENT's plan ids
    (`offboard.link.plan_watch.PlanWatcher`); a new fence is downloaded between control steps,
    its zones go to the controller (`set_zones`) at once and the rest of the route is re-planned
    from the vehicle's position (`offboard.daemon.fence_update`); a vehicle inside a new zone
    holds (exit 5). A new mission is refused with a log line."""

    # -- public ----------------------------------------------------------------------------
    def request_stop(self) -> None:
        """Ask the daemon to hold and exit (thread- and signal-safe)."""
        self._stop.set()

    def run(self) -> Result:
        try:
            # the compiled law is loaded (or compiled, after an install) now, not in the loop
            warm_up()
            self._t0 = self.link.now()
            if self._wait_heartbeat():
                self._loop()
        except Exception as exc:
            # a bug, not a user mistake: leave the reason as the last line of the events log
            self.events.write(self.link.now() - self._t0, f"exit: crashed: {type(exc).__name__}: {exc}")
            raise
        finally:
            for tl in self._traffic_links:
                tl.close()
            gc.unfreeze()
            self.status.clear()
            if self.flight_log is not None:
                self.flight_log.close()
            self.events.close()
        return self._result()

    def _wait_heartbeat(self) -> bool:
        """Wait for the autopilot; False if a stop was requested meanwhile."""
        deadline = self.link.now() + self.opt.heartbeat_timeout_s
        heard: dict[int, str] = {}
        # our own HEARTBEAT from the start: an autopilot that answers only once addressed
        # (udpout, tcp, serial) is reached too
        announcer = Announcer(self.opt.gcs_heartbeat)
        while True:
            now = self.link.now()
            if self._stop.is_set():
                self._early_exit = "stopped before an autopilot was heard"
                return False
            if now >= deadline:
                break
            self._send(announcer.due(now))
            for msg, _t in self.link.poll(min(0.1, deadline - now)):
                if msg.get_type() != "HEARTBEAT":
                    continue
                sysid, compid = msg.get_srcSystem(), msg.get_srcComponent()
                is_autopilot = (
                    msg.autopilot != px4.MAV_AUTOPILOT_INVALID
                    and compid == px4.MAV_COMP_ID_AUTOPILOT1
                    and msg.type not in (px4.MAV_TYPE_GCS, px4.MAV_TYPE_ONBOARD_CONTROLLER)
                )
                if not is_autopilot:
                    continue
                if self.opt.sysid is not None and sysid != self.opt.sysid:
                    heard[sysid] = "autopilot"
                    self.other_systems[sysid] = self.other_systems.get(sysid, 0) + 1
                    continue
                self.target_system = sysid
                self.link.set_target(sysid)
                self._first_heartbeat = (msg, _t)
                self._heartbeat_due_s = announcer.next_s
                self._event(
                    self.link.now(),
                    f"autopilot heartbeat from system {sysid} (autopilot type {msg.autopilot})",
                )
                return True
        hint = no_heartbeat_hint(getattr(self.link, "spec", None))
        if heard:
            hint = (
                f"heard autopilot(s) {sorted(heard)} but --sysid {self.opt.sysid} was asked; "
                "drop --sysid or give the right one"
            )
        raise HeartbeatTimeout(
            f"no autopilot HEARTBEAT (compid 1, autopilot != INVALID) within "
            f"{self.opt.heartbeat_timeout_s:g} s ({hint})"
        )

    def _protocol_config(self) -> ProtocolConfig:
        base = self.opt.protocol
        streams = (
            (px4.MSG_ID_ODOMETRY,)
            if self.opt.state_source == "odometry"
            else (px4.MSG_ID_LOCAL_POSITION_NED, px4.MSG_ID_ATTITUDE_QUATERNION)
        )
        return replace(
            base,
            target_system=self.target_system,
            arm=self.opt.arm,
            resume_after_takeover=self.opt.resume_after_takeover,
            gcs_heartbeat=self.opt.gcs_heartbeat,
            telemetry_rate_hz=self.opt.telemetry_rate_hz,
            stream_messages=streams,
            params=AUTOPILOT_PARAMS if self.opt.read_params else (),
        )

    def _loop(self) -> None:
        proto = self.proto = OffboardProtocol(self._protocol_config())
        set_filter = getattr(self.link, "set_message_filter", None)
        ap = self.autopilot_plan
        if ap is not None:
            self.plan_watch = PlanWatcher(
                ap.mission_id,
                ap.fence_id,
                MissionTransferConfig(self.target_system, px4.MAV_COMP_ID_AUTOPILOT1),
            )
        if self.opt.traffic is not None:
            self._start_traffic()
        if set_filter is not None:
            set_filter(
                (HANDLED_MESSAGE_IDS - UNREAD_STATE_IDS.get(self.opt.state_source, frozenset()))
                | (PLAN_MESSAGE_IDS if ap is not None else frozenset())
                | (TRAFFIC_MESSAGE_IDS if self.traffic is not None else frozenset())
            )
        # Everything loaded so far (numpy, scipy, pymavlink, the mission) is long-lived: move it
        # out of the collector's way so a full collection cannot stall a control step.
        gc.collect()
        gc.freeze()
        now = self.link.now()
        self.supervisor.heartbeat_received(now)
        self._send(proto.start(now, self._heartbeat_due_s))
        if self._first_heartbeat is not None:
            self._on_heartbeat(*self._first_heartbeat)
        self._after_setup_check(now)
        while not proto.done:
            now = self.link.now()
            deadline = proto.next_deadline_s()
            timeout = 0.05 if deadline is None else min(0.05, max(0.0, deadline - now))
            for msg, t_recv in self.link.poll(timeout):
                self._dispatch(msg, t_recv)
                if proto.done:
                    break
            for tl in self._traffic_links:  # traffic-only endpoints (`--traffic`)
                for msg, t_recv in tl.poll(0.0):
                    if msg.get_type() in TRAFFIC_DECODERS:
                        self._on_traffic(msg, t_recv)
            now = self.link.now()
            self._send(proto.tick(now))
            if self.plan_watch is not None and self.plan_watch.busy and not proto.done:
                self._send(self.plan_watch.tick(now))
                self._take_fence(now)
            self._after_setup_check(now)
            self._supervise(now)
            if self._stop.is_set() or (
                self.opt.max_wall_s is not None and now - self._t0 > self.opt.max_wall_s
            ):
                self._stop.clear()
                self._send(proto.interrupt(now))
            self._drain_events()
            self._status(now)
        self._drain_events()

    def _start_traffic(self) -> None:
        """The traffic picture for this vehicle and the traffic-only endpoints, opened here and
        closed when the run ends (`run`)."""
        params = self.opt.traffic
        assert params is not None
        self.traffic = TrafficPicture(params, self.target_system, self.opt.cooperative_sysids)
        for url in self.opt.traffic_connections:
            tl = MavlinkTransport(
                parse_connection(url),
                source_system=self.opt.source_system,
                source_component=self.opt.source_component,
            )
            tl.set_message_filter(set(TRAFFIC_MESSAGE_IDS))
            self._traffic_links.append(tl)
        where = ", ".join(("the autopilot link", *self.opt.traffic_connections))
        self._event(
            self.link.now(),
            f"traffic: on ({where}); separation {params.separation_m:g} m + margin {params.margin_m:g} m, "
            f"cooperative systems {sorted(self.traffic.cooperative) or 'none'}",
        )

    def _after_setup_check(self, now: float) -> None:
        proto = self.proto
        assert proto is not None
        if proto.phase is not Phase.SETUP and self.controller is None and not self._position_period_s:
            self._build_controller(now)
        if proto.phase is Phase.WAIT_STATE:
            if self._first_state_wait_since is None:
                self._first_state_wait_since = now
            elif now - self._first_state_wait_since > self.opt.first_state_timeout_s:
                c = self.decoder.counters
                self._failsafe(
                    Failsafe(
                        ExitReason.TELEMETRY_LOST,
                        "none",
                        f"no valid state sample within {self.opt.first_state_timeout_s:g} s of setup "
                        f"(accepted {c.accepted}, rejected {c.rejected}); is the autopilot sending "
                        "LOCAL_POSITION_NED and ATTITUDE_QUATERNION (or ODOMETRY)?",
                    ),
                    now,
                )

    def _supervise(self, now: float) -> None:
        proto = self.proto
        assert proto is not None
        if proto.done or proto.phase is Phase.FAILSAFE:
            return
        fs = self.supervisor.check_link(now, proto.streaming)
        if fs is not None:
            self._failsafe(fs, now)

    def _status(self, now: float) -> None:
        if not self.status.enabled or self.proto is None:
            return
        st = self.proto.status
        mode = st.mode.name if st else "?"
        wp = ""
        if self.plan is not None and self._last_state is not None:
            n = getattr(self.mission.trajectory, "waypoint_count", None)
            i = self.plan.waypoint_index(self._last_state.t_s)
            wp = f" wp {i}/{n}" if n else ""
        clr = "" if math.isnan(self._last_clearance) else f" clear {self._last_clearance:.2f} m"
        err = "" if math.isnan(self._last_err) else f" err {self._last_err:.2f} m"
        self.status.update(now, f"{mode:<14} {self.proto.phase.value:<16}{wp}{err}{clr}")

    def _result(self) -> Result:
        proto = self.proto
        if proto is None:
            reason, detail = ExitReason.INTERRUPTED, self._early_exit
        else:
            reason = proto.exit_reason or ExitReason.COMMAND_FAILED
            detail = proto.exit_detail
        flight_time = 0.0
        if self._flight_t0_s is not None and self._last_state is not None:
            flight_time = self._last_state.t_s - self._flight_t0_s
        log_path = self.flight_log.path if self.flight_log else None
        return Result(
            completed=reason is ExitReason.COMPLETED,
            exit_reason=reason,
            detail=detail,
            exit_code=reason.exit_code,
            target_system=self.target_system,
            latency=Stats.of(self._latency),
            processing=Stats.of([x for x in self._processing if not math.isnan(x)]),
            controller_step=Stats.of(self._steps),
            setpoints_sent=proto.stats.setpoints_sent if proto else 0,
            watchdog_resends=proto.stats.watchdog_resends if proto else 0,
            telemetry_accepted=self.decoder.counters.accepted,
            telemetry_rejected=dict(self.decoder.counters.rejected),
            other_systems=dict(self.other_systems),
            autopilot_params=dict(proto.param_values) if proto else {},
            params_missing=tuple(proto.params_missing) if proto else (),
            flight_time_s=flight_time,
            final_state=self._last_state,
            log_path=log_path,
            tlog_path=self.tlog_path,
            events=tuple(self.events.lines),
            records=tuple(self._records),
            link_rejected=self._link_rejected(),
        )

    def _link_rejected(self) -> dict[str, int]:
        out: dict[str, int] = {}
        if self.other_systems:
            out["other systems"] = sum(self.other_systems.values())
        if self.other_components:
            out["other components"] = self.other_components
        n = getattr(self.link, "foreign_datagrams", 0)
        if n:
            out["other sources"] = int(n)
        ver = getattr(self.link, "verifier", None)
        if ver is not None:
            out.update({f"signing: {k}": v for k, v in ver.counters.items()})
        return out
