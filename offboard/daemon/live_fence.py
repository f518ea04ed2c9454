"""Live fence updates: the plan on the autopilot changes in flight.

With `autopilot_plan` set (the mission was downloaded from the autopilot), the daemon watches
MISSION_CURRENT's plan ids (`offboard.link.plan_watch.PlanWatcher`); a new fence is downloaded
between control steps, its zones go to the controller (`set_zones`) at once and the rest of the
route is re-planned from the vehicle's position (`offboard.daemon.fence_update`); a vehicle
inside a new zone holds (exit 5). A new fence that cannot be downloaded for `fence_stale_s`
(`[failsafe]` of `--config`, 10 s) holds too (exit 5): the fence in force is known to be out of
date. A new mission is refused with a log line."""

from __future__ import annotations

import time
from dataclasses import replace

from offboard import frames
from offboard.daemon.base import DaemonBase
from offboard.daemon.fence_update import fence_change
from offboard.daemon.plan import FlightPlan
from offboard.daemon.supervisor import Failsafe
from offboard.link.messages import MAVLinkMessage
from offboard.link.mission_protocol import TransferResult, current_plan_ids
from offboard.link.protocol import ExitReason, Phase


class LiveFence(DaemonBase):
    """The plan-message handlers and the re-plan of the route around a new fence."""

    def _on_mission_current(self, msg: MAVLinkMessage, t_recv: float) -> None:
        watch = self.plan_watch
        if watch is None or self.proto is None or self.proto.done:
            return
        mission_id, fence_id, _rally = current_plan_ids(msg)
        self._send(watch.on_mission_current(mission_id, fence_id, t_recv))
        self._take_fence(t_recv)

    def _on_plan_message(self, msg: MAVLinkMessage, t_recv: float) -> None:
        watch = self.plan_watch
        if watch is None or self.proto is None or self.proto.done:
            return
        self._send(watch.on_message(msg, t_recv))
        self._take_fence(t_recv)

    def _next_waypoint(self) -> int | None:
        """Original (downloaded) index of the waypoint being flown to; 0 before the first leg
        of the mission as downloaded; None when the mission is flown to its end."""
        traj = self.mission.trajectory
        st = self._last_state
        if self.plan is not None and st is not None:
            if self.plan.done(st.t_s):
                return None
            mission_s = self.plan.mission_time(st.t_s)
        else:
            mission_s = self._resume_mission_s
        j = 0 if mission_s <= 0.0 else max(0, int(traj.waypoint_index(mission_s)) - 1)
        if self._wp_base is None:
            return j
        return self._wp_base + max(j - 1, 0)

    def _take_fence(self, now: float) -> None:
        watch = self.plan_watch
        assert watch is not None
        got = watch.take_fence()
        if got is not None:
            self._apply_fence(got, now)
        limit = self.supervisor.cfg.fence_stale_s
        stale = watch.stale_s(now)
        proto = self.proto
        if stale >= limit and proto is not None and not proto.done and proto.phase is not Phase.FAILSAFE:
            why = f" (last: {watch.last_error})" if watch.last_error else ""
            self._failsafe(
                Failsafe(
                    ExitReason.FENCE_STALE,
                    "hold",
                    f"the autopilot announced fence {watch.outstanding_fence_id} {stale:.1f} s ago "
                    f"and it could not be downloaded ({watch.failed_downloads} failed download(s)"
                    f"{why}); the fence in force (id {watch.fence_id}) is out of date: holding "
                    f"(failsafe.fence_stale_s = {limit:g} s)",
                ),
                now,
            )

    def _apply_fence(self, fence: TransferResult, now: float) -> None:
        proto = self.proto
        assert proto is not None
        st = self._last_state
        yaw = frames.quat_to_euler_zyx(st.q_enu_flu)[2] if st is not None else 0.0
        nxt = self._next_waypoint()
        t_c = time.perf_counter()
        ch = fence_change(
            self.autopilot_plan,
            fence.items,
            fence.opaque_id,
            self.mission,
            st.p_enu_m if st is not None else None,
            yaw,
            nxt,
        )
        took_s = time.perf_counter() - t_c
        self.fence_updates.append((fence.opaque_id, took_s))
        self._event(now, ch.summary())
        for note in ch.notes:
            self._event(now, note)
        if self.controller is not None:
            set_zones = getattr(self.controller, "set_zones", None)
            if set_zones is None:
                self._failsafe(
                    Failsafe(
                        ExitReason.CONTROLLER_ERROR,
                        "hold",
                        f"{type(self.controller).__name__} cannot take new no-fly "
                        f"zones in flight (fence {fence.opaque_id})",
                    ),
                    now,
                )
                return
            set_zones(ch.zones)  # the law keeps out of the new zones from the next step on
        if ch.failsafe is not None:
            self.mission = replace(self.mission, zones=ch.zones, geofence=ch.geofence)
            self._failsafe(ch.failsafe, now)
            return
        if ch.mission is None:
            self.mission = replace(self.mission, zones=ch.zones, geofence=ch.geofence)
            self._event(now, "the mission is flown: no re-plan")
            return
        joined = bool(nxt) and st is not None
        self.mission = ch.mission
        self._wp_base = nxt if joined else None
        self._resume_mission_s = 0.0
        where = "from the vehicle's position" if joined else "from the mission's start"
        if self.plan is not None and st is not None:
            self.plan = FlightPlan(ch.mission.trajectory, st.p_enu_m, yaw, st.t_s, self.opt.takeoff)
        n_left = len(ch.mission.waypoints) - (1 if joined else 0)
        self._event(
            now,
            f"re-planned {where} in {took_s * 1e3:.1f} ms: {n_left} waypoint(s), "
            f"{ch.mission.duration_s:.2f} s, {len(ch.mission.detours)} detour(s)",
        )
