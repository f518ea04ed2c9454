"""Reliability: the daemon flown against the bundled SITL under injected faults, hostile traffic
and peer failures, each scenario a row of the fault matrix (`offboard faults`).

Every scenario runs the real pieces over loopback UDP: the SITL (`sitl.server.Sitl`, lockstep,
with `sitl.faults`) in a thread, the daemon (`offboard.daemon.run_mission`) over
`offboard.link.signing.secure_transport` (locked to the autopilot's address, optionally
signing). Verdicts come from the SITL's side of the wire (what it received, its modes, its true
plant state against the mission's no-fly zones via `offboard.geometry.signed_distance`), not from
the daemon's own account, except where the row is about what the daemon decided and when.

This module is an I/O edge (threads, sockets, processes, clocks); nothing in the control core
depends on it.
"""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from offboard.daemon.core import DaemonOptions
from offboard.daemon.runner import run_mission
from offboard.daemon.supervisor import SupervisorConfig
from offboard.evaluation.sim import (
    SimConfig,
    controller_params_for,
    load_sim_mission,
    make_controller_factory,
    preboot,
)
from offboard.geometry import signed_distance
from offboard.link.address import parse_connection
from offboard.link.protocol import ProtocolConfig
from offboard.link.signing import Signer, SigningKey, key_from_passphrase, secure_transport
from sitl import autopilot as ap
from sitl.clock import SIM_FREE_RUN
from sitl.faults import FaultConfig, LinkFaults
from sitl.profiles import DEFAULT_PROFILE, sim_config
from sitl.sensors import GyroNoiseParams
from sitl.server import Sitl, SitlConfig
from sitl.wire import Framer

#: simulated time of a point well inside the default mission (take-off ends ~7 s after boot)
MID_MISSION_S = 14.0


# ---------------------------------------------------------------------------------------------
# an observed SITL
# ---------------------------------------------------------------------------------------------


class ObservedSitl(Sitl):
    """The SITL with a record of what reached it and what it did (for verdicts):
    setpoint arrival times, commands, mode changes, HEARTBEATs sent on the offboard link, and the
    least clearance of the true plant position to the mission's zones while airborne."""

    def __init__(self, config: SitlConfig, zones: tuple = ()) -> None:
        super().__init__(config)
        self._sd = signed_distance
        self.zones = zones
        self.setpoint_times: list[float] = []
        self.commands: list[tuple[float, str, int, float, float, float]] = []
        self.modes: list[tuple[float, tuple[int, int], bool]] = []
        self.heartbeats_out: list[tuple[float, int]] = []
        self.min_clearance_m = math.inf
        self.max_alt_m = 0.0
        self.t_flying_s: float | None = None
        #: record every setpoint arrival time (off for soaks: memory)
        self.record_setpoints = True

    def _observe(self) -> None:
        sim = self.sim
        key = (sim.mode, sim.armed)
        if not self.modes or (self.modes[-1][1], self.modes[-1][2]) != key:
            self.modes.append((sim.t_s, sim.mode, sim.armed))
        if self.t_flying_s is None and sim.armed and sim.mode == ap.OFFBOARD:
            self.t_flying_s = sim.t_s
        p = sim.state.p_enu_m
        if sim.armed and p[2] > 0.05:
            self.max_alt_m = max(self.max_alt_m, p[2])
            for z in self.zones:
                d = self._sd(z, p)[0]
                if d < self.min_clearance_m:
                    self.min_clearance_m = d

    def _step_once(self) -> None:
        super()._step_once()
        self._observe()

    def _handle_now(self, link, data, addr) -> bool:
        tick = super()._handle_now(link, data, addr)
        if tick and self.record_setpoints:
            self.setpoint_times.append(self.sim.t_s)
        self._observe()
        return tick

    def _handle_command(self, link, msg) -> None:
        p = (msg.param1, msg.param2, msg.param3)
        self.commands.append((self.sim.t_s, link.name, int(msg.command), *p))
        super()._handle_command(link, msg)

    def _encode(self, link, name: str) -> bytes:
        if name == "HEARTBEAT" and link is self.offboard:
            self.heartbeats_out.append((self.sim.t_s, self.sim.custom_mode()))
        return super()._encode(link, name)

    def mode_at(self, t_s: float) -> tuple[int, int]:
        m = self.modes[0][1] if self.modes else ap.AUTO_LOITER
        for t, mode, _armed in self.modes:
            if t > t_s:
                break
            m = mode
        return m


def _serve(sitl: Sitl, stop: threading.Event, on_tick: Callable[[float], None] | None) -> None:
    # the SITL's own lockstep clock, with `offboard sim`'s free run (SitlConfig.free_run)
    sitl.serve_forever(on_period=on_tick, should_stop=stop.is_set)


@dataclass
class Flight:
    """One flight: a SITL (faults, signing) in a lockstep thread and the daemon in another, on
    loopback. `start()`, then `wait(...)` / act, then `finish()` returns the daemon's result."""

    faults: FaultConfig | None = None
    sitl_key: Any = None
    daemon_key: Any = None
    mission: str = "default"
    dynamics: str = "rigid"
    seed: int = 0
    telemetry_timeout_s: float = 0.5
    resume_after_takeover: bool = False
    timeout_s: float = 120.0
    keep_records: bool = True
    battery_mah: float = 5000.0
    on_tick: Callable[[float], None] | None = None
    result: Any = None
    error: BaseException | None = None
    #: set by start() (and replaced by the restart row)
    sitl: ObservedSitl = field(init=False)
    link: Any = None
    _threads: list = field(default_factory=list)

    def sitl_config(self, daemon_port: int, gcs_port: int, offboard_port: int = 0) -> SitlConfig:
        # the default plant profile (px4-sih), which the daemon's default law is tuned for
        sim = sim_config(
            DEFAULT_PROFILE,
            dynamics=self.dynamics,
            seed=self.seed,
            gyro=GyroNoiseParams(),
            faults=self.faults,
        )
        return SitlConfig(
            sim=sim,
            offboard_port=offboard_port,
            offboard_remote_port=daemon_port,
            gcs_port=0,
            gcs_remote_port=gcs_port,
            clock="lockstep",
            lockstep_period_s=0.01,
            free_run=SIM_FREE_RUN,
            signing_key=self.sitl_key,
            battery_capacity_mah=self.battery_mah,
        )

    def start(self) -> Flight:

        mission = load_sim_mission(self.mission) if isinstance(self.mission, str) else self.mission
        self.mission_obj = mission
        zones = tuple(mission.zones)
        simcfg = SimConfig(dynamics=self.dynamics, seed=self.seed)
        options = DaemonOptions(
            arm=True,
            keep_records=self.keep_records,
            status_line=False,
            max_wall_s=self.timeout_s,
            heartbeat_timeout_s=30.0,
            protocol=ProtocolConfig(rejected_retry_s=0.1),
            supervisor=SupervisorConfig(telemetry_timeout_s=self.telemetry_timeout_s),
            resume_after_takeover=self.resume_after_takeover,
        )
        self.options = options
        self.link = secure_transport(
            parse_connection("udpin://127.0.0.1:0"),
            self.daemon_key,
            source_system=options.source_system,
            source_component=options.source_component,
        )
        self.sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sink.bind(("127.0.0.1", 0))
        self.daemon_port = self.link.local_address[1]
        self.sitl = ObservedSitl(self.sitl_config(self.daemon_port, self.sink.getsockname()[1]), zones)
        self.sitl.record_setpoints = self.keep_records
        self.sitl.start()
        preboot(self.sitl, self.daemon_port, self.sink.getsockname()[1])
        self._start_sitl_thread()
        factory = make_controller_factory(simcfg, zones)
        params = controller_params_for(simcfg)

        def fly() -> None:
            try:
                self.result = run_mission(
                    self.link,
                    mission,
                    None,
                    options,
                    controller_params=params,
                    controller_factory=factory,
                    on_daemon=self._keep,
                )
            except BaseException as exc:  # reported by finish()
                self.error = exc

        self.daemon_thread = threading.Thread(target=fly, name="daemon", daemon=True)
        self.daemon_thread.start()
        return self

    def _keep(self, daemon) -> None:
        self.daemon = daemon

    def _start_sitl_thread(self) -> None:
        self._stop = threading.Event()
        th = threading.Thread(
            target=_serve, args=(self.sitl, self._stop, self.on_tick), name="sitl", daemon=True
        )
        th.start()
        self._sitl_thread = th

    def stop_sitl(self) -> None:
        self._stop.set()
        self._sitl_thread.join(5.0)
        self.sitl.stop()

    def wait(self, cond: Callable[[], bool], timeout_s: float) -> bool:
        """Wait (wall, bounded) until `cond()` or the daemon has ended; True if `cond()` held."""
        deadline = time.monotonic() + timeout_s
        ev = threading.Event()
        while time.monotonic() < deadline:
            if cond():
                return True
            if not self.daemon_thread.is_alive():
                return cond()
            ev.wait(0.01)
        return False

    def wait_sim(self, t_s: float, timeout_s: float = 60.0) -> bool:
        return self.wait(lambda: self.sitl.sim.t_s >= t_s, timeout_s)

    def finish(self, timeout_s: float | None = None):
        self.daemon_thread.join(self.timeout_s if timeout_s is None else timeout_s)
        try:
            self.stop_sitl()
        finally:
            self.link.close()
            self.sink.close()
        if self.error is not None:
            raise self.error
        if self.daemon_thread.is_alive():
            raise RuntimeError("the daemon did not finish in time")
        return self.result


# ---------------------------------------------------------------------------------------------
# rows
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Row:
    fault: str
    expected: str
    measured: str
    passed: bool
    #: the measured quantities behind `measured` and `passed` (exit code and reason, clearance,
    #: counts, delays, modes), by name, so that a test can state its own expected values
    facts: Mapping[str, Any] = field(default_factory=dict)


def _link_facts(sitl: ObservedSitl) -> dict[str, int]:
    """Counts of the SITL's fault pipes: {down,up}_{sent,lost,duplicated,reordered}."""
    out: dict[str, int] = {}
    for label, pipe in (("down", sitl.offboard.down), ("up", sitl.offboard.up)):
        if pipe is not None:
            st = pipe.stats()
            out |= {
                f"{label}_sent": st.sent,
                f"{label}_lost": st.lost,
                f"{label}_duplicated": st.duplicated,
                f"{label}_reordered": st.reordered,
            }
    return out


def _result_facts(res, sitl: ObservedSitl) -> dict[str, Any]:
    """The daemon's exit and the SITL's account of the flight."""
    return {
        "completed": res.completed,
        "exit_reason": res.exit_reason.value,
        "exit_code": res.exit_reason.exit_code,
        "min_clearance_m": sitl.min_clearance_m,
        "max_alt_m": sitl.max_alt_m,
        "t_end_s": sitl.sim.t_s,
        "sitl_mode": sitl.sim.mode,
        "sitl_armed": sitl.sim.armed,
        "watchdog_resends": res.watchdog_resends,
    }


def _max_err_m(res, t_from_s: float, t_to_s: float) -> float:
    """Largest 3-D position error the daemon recorded (its flight records: its estimate against
    its reference) between two times of its records' clock, the autopilot's (0 if none)."""
    return max((r.err_m for r in res.records if t_from_s <= r.t_s <= t_to_s), default=0.0)


def commands_in_window(
    commands: list[tuple[float, str, int, float, float, float]],
    command: int,
    params: Mapping[int, int],
    t_from_s: float,
    t_to_s: float,
) -> list[tuple[float, str, int, float, float, float]]:
    """The commands (as `ObservedSitl.commands` records them: t_s, link, id, param1..3) with id
    `command`, param n == `params[n]` (as integers; n in 1..3) for each n given, that reached the
    SITL at a simulated time in [t_from_s, t_to_s]."""
    return [
        c
        for c in commands
        if c[2] == command
        and all(int(c[2 + n]) == v for n, v in params.items())
        and t_from_s <= c[0] <= t_to_s
    ]


def _clear(sitl: ObservedSitl) -> str:
    return "n/a" if math.isinf(sitl.min_clearance_m) else f"{sitl.min_clearance_m:+.2f} m"


def _completes(name: str, faults: FaultConfig | None, detail: str = "", **kw) -> Row:
    f = Flight(faults=faults, **kw).start()
    res = f.finish()
    s = f.sitl
    ok = res.completed and s.min_clearance_m > 0.0 and s.max_alt_m > 1.0
    facts = _result_facts(res, s) | _link_facts(s)
    facts["max_err_after_mid_m"] = _max_err_m(res, MID_MISSION_S, MID_MISSION_S + 5.0)
    facts["max_err_before_mid_m"] = _max_err_m(res, MID_MISSION_S - 5.0, MID_MISSION_S)
    parts = [
        f"{w}: {facts[w + '_lost']}/{facts[w + '_sent']} lost, {facts[w + '_duplicated']} dup, "
        f"{facts[w + '_reordered']} reord"
        for w in ("down", "up")
        if w + "_sent" in facts
    ]
    extra = "; " + ", ".join(parts) if parts else ""
    return Row(
        name,
        "mission completes, no zone violation" + detail,
        f"{res.exit_reason.value}; min clearance {_clear(s)}; daemon watchdog resends "
        f"{res.watchdog_resends}{extra}",
        ok,
        facts,
    )


def row_baseline() -> Row:
    return _completes("none (reference flight)", None)


def row_loss_jitter() -> Row:
    lf = LinkFaults(loss_pct=10.0, jitter_s=0.02)
    return _completes("10 % loss + 20 ms jitter, both ways", FaultConfig(seed=1, uplink=lf, downlink=lf))


def row_latency_dup_reorder() -> Row:
    lf = LinkFaults(latency_s=0.03, jitter_s=0.01, duplicate_pct=5.0, reorder_pct=5.0)
    return _completes(
        "30 ms latency + 10 ms jitter, 5 % duplicated, 5 % reordered, both ways",
        FaultConfig(seed=2, uplink=lf, downlink=lf),
    )


def row_gyro_bias() -> Row:
    return _completes(
        "gyro bias step 0.05 rad/s roll + pitch mid-mission",
        FaultConfig(gyro_bias_at_s=MID_MISSION_S, gyro_bias_step_rad_s=(0.05, 0.05, 0.0)),
    )


def row_thrust_loss() -> Row:
    return _completes(
        "thrust loss step -20 % mid-mission",
        FaultConfig(thrust_loss_at_s=MID_MISSION_S, thrust_loss_fraction=0.2),
    )


def row_gust() -> Row:
    return _completes(
        "wind gust 6 m/s east (1-cos, 2 s) mid-mission",
        FaultConfig(gust_at_s=MID_MISSION_S, gust_enu_m_s=(6.0, 0.0, 0.0), gust_duration_s=2.0),
    )


def _hold_delay(res) -> tuple[float | None, float | None]:
    """(wall seconds from the daemon's last state sample to its failsafe decision, from that
    sample to the last setpoint it sent) from its own records and event log."""
    last = max((r.wall_s for r in res.records), default=None)
    t_fs = None
    for line in res.events:
        if "failsafe:" in line:
            t_fs = float(line.split("]")[0].strip("[ "))
            break
    return (None if last is None or t_fs is None else t_fs - last), last


def row_telemetry_freeze() -> Row:
    """Telemetry stops mid-mission (HEARTBEAT goes on): the daemon must stop commanding and ask
    for hold within 0.5 s; the SITL must receive the DO_SET_MODE AUTO.LOITER and hold."""
    freeze_at = MID_MISSION_S
    f = Flight(faults=FaultConfig(freeze_at_s=freeze_at), telemetry_timeout_s=0.4).start()
    res = f.finish()
    s = f.sitl
    delay, _ = _hold_delay(res)
    hold_cmds = commands_in_window(s.commands, 176, {2: ap.MAIN_AUTO, 3: ap.SUB_LOITER}, freeze_at, math.inf)
    in_hold = s.sim.mode == ap.AUTO_LOITER and s.sim.armed and s.sim.state.p_enu_m[2] > 1.0
    ok = (
        res.exit_reason.value == "telemetry lost"
        and delay is not None
        and delay <= 0.5
        and bool(hold_cmds)
        and in_hold
    )
    facts = _result_facts(res, s) | {
        "hold_delay_s": delay,
        "hold_commands": len(hold_cmds),
        "alt_end_m": s.sim.state.p_enu_m[2],
    }
    return Row(
        "telemetry freeze mid-mission (HEARTBEAT continues)",
        "daemon stops commanding, asks for hold <= 0.5 s after the last sample; vehicle holds",
        (
            f"{res.exit_reason.value}; hold asked {delay * 1000:.0f} ms after the last sample"
            if delay is not None
            else f"{res.exit_reason.value}; no failsafe decision logged"
        )
        + f"; SITL mode {'AUTO.LOITER' if s.sim.mode == ap.AUTO_LOITER else s.sim.mode}, "
        f"alt {s.sim.state.p_enu_m[2]:.1f} m",
        ok,
        facts,
    )


def row_pilot_takeover() -> Row:
    """The pilot presses Hold (DO_SET_MODE AUTO.LOITER, as QGroundControl sends it) on the
    ground-station link mid-mission: the daemon must stop within one control period of the
    HEARTBEAT that shows it, and must not fight the mode."""
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))

    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    sent: dict[str, float | None] = {"t": None}
    holder: dict = {}

    def on_tick(t_s: float) -> None:
        if sent["t"] is None and t_s >= MID_MISSION_S:
            s = holder["f"].sitl
            sent["t"] = t_s
            hb = mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(enc)
            cmd = mavlink.MAVLink_command_long_message(
                1, 1, 176, 0, 1 | 128, ap.MAIN_AUTO, ap.SUB_LOITER, 0, 0, 0, 0
            ).pack(enc)
            gcs.sendto(hb + cmd, ("127.0.0.1", s.gcs_port))

    f = Flight(on_tick=on_tick)
    holder["f"] = f
    try:
        f.start()
        res = f.finish()
    finally:
        gcs.close()
    s = f.sitl
    changed = next((t for t, mode, _a in s.modes if mode == ap.AUTO_LOITER and t >= MID_MISSION_S), None)
    hb_t = next(
        (
            t
            for t, cm in s.heartbeats_out
            if changed is not None
            and t >= changed
            and (cm >> 16) & 0xFF == ap.MAIN_AUTO
            and (cm >> 24) & 0xFF == ap.SUB_LOITER
        ),
        None,
    )
    fought = [
        c
        for c in s.commands
        if changed is not None and c[0] >= changed and c[1] == "offboard" and c[2] == 176
    ]
    after = [t for t in s.setpoint_times if hb_t is not None and t > hb_t + 1e-9]
    late_s = (after[-1] - hb_t) if after and hb_t is not None else 0.0
    ok = (
        res.exit_reason.value == "pilot takeover"
        and hb_t is not None
        and late_s <= 0.01 + 1e-9
        and not fought
        and s.sim.mode == ap.AUTO_LOITER
    )
    return Row(
        "pilot takeover: Hold (AUTO.LOITER) from the ground-station link mid-mission",
        "daemon yields within one control period (10 ms) of the HEARTBEAT showing it; never fights the mode",
        f"{res.exit_reason.value}; {len(after)} setpoints after that HEARTBEAT "
        f"(last {late_s * 1000:.0f} ms after it); mode requests from the daemon afterwards: "
        f"{len(fought)}; SITL mode at the end: "
        f"{'AUTO.LOITER' if s.sim.mode == ap.AUTO_LOITER else s.sim.mode}",
        ok,
        _result_facts(res, s)
        | {
            "takeover_sent_s": sent["t"],
            "mode_changed_s": changed,
            "heartbeat_showing_it_s": hb_t,
            "setpoints_after_heartbeat": len(after),
            "last_setpoint_after_heartbeat_s": late_s,
            "mode_requests_after": len(fought),
        },
    )


def row_sitl_restart() -> Row:
    """The SITL is restarted mid-mission (same port): the daemon must report it and must not
    enter OFFBOARD or arm again on its own."""
    f = Flight().start()
    f.wait_sim(MID_MISSION_S, 60.0)
    port = f.sitl.offboard_port
    old_t = f.sitl.sim.t_s
    f.stop_sitl()
    first = f.sitl
    f.sitl = ObservedSitl(
        f.sitl_config(f.daemon_port, f.sink.getsockname()[1], offboard_port=port), first.zones
    )
    f.sitl.start()
    f._start_sitl_thread()
    res = f.finish(timeout_s=60.0)
    s = f.sitl
    offboard_or_arm = [
        c
        for c in s.commands
        if (c[2] == 176 and int(c[4]) == ap.MAIN_OFFBOARD) or (c[2] == 400 and c[3] > 0.5)
    ]
    ok = not res.completed and not offboard_or_arm and s.sim.mode != ap.OFFBOARD and not s.sim.armed
    return Row(
        "SITL restarted mid-mission (same port, fresh boot)",
        "daemon reports it and exits; no OFFBOARD entry or arming without a fresh start",
        f"stopped at sim t = {old_t:.1f} s; daemon: {res.exit_reason.value}: {res.detail}; "
        f"OFFBOARD/ARM requests to the new SITL: {len(offboard_or_arm)}",
        ok,
        _result_facts(res, s)
        | {
            "stopped_at_s": old_t,
            "offboard_or_arm_requests": len(offboard_or_arm),
            "commands_to_new_sitl": len(s.commands),
        },
    )


def row_daemon_killed() -> Row:
    """`offboard run` (a separate process) is SIGKILLed mid-flight: the SITL's own COM_OF_LOSS_T
    failsafe must take the vehicle out of OFFBOARD (hold/descend or land) and keep serving."""
    daemon_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    daemon_sock.bind(("127.0.0.1", 0))
    daemon_port = daemon_sock.getsockname()[1]
    daemon_sock.close()  # the port the child will bind (free a moment ago)
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    cfg = Flight().sitl_config(daemon_port, sink.getsockname()[1])
    cfg = replace(cfg, clock="realtime")
    sitl = ObservedSitl(cfg)
    sitl.start()
    th = threading.Thread(target=sitl.serve_forever, daemon=True)
    th.start()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "offboard.cli",
            "run",
            "--connect",
            f"udpin://127.0.0.1:{daemon_port}",
            "--mission",
            "default",
            "--arm",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    killed_at = None
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            if sitl.t_flying_s is not None and sitl.sim.t_s >= sitl.t_flying_s + 5.0:
                break
            time.sleep(0.05)
        flying = sitl.sim.armed and sitl.sim.mode == ap.OFFBOARD
        alt = sitl.sim.state.p_enu_m[2]
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
        killed_at = sitl.sim.t_s
        loss_t = sitl.sim.params["COM_OF_LOSS_T"]
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and sitl.sim.mode == ap.OFFBOARD:
            time.sleep(0.02)
        left = next((t for t, mode, _a in sitl.modes if t >= killed_at and mode != ap.OFFBOARD), None)
        sp = sitl.sim.last_setpoint
        last_sp_s = sp.t_s if sp is not None else None
        time.sleep(1.0)
        alive = th.is_alive()
        vz = sitl.sim.state.v_enu_m_s[2]
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5.0)
        sitl.stop()
        th.join(5.0)
        sink.close()
    mode_name = {ap.AUTO_LOITER: "AUTO.LOITER", ap.AUTO_LAND: "AUTO.LAND", (ap.MAIN_POSCTL, 0): "POSCTL"}.get(
        sitl.sim.mode, str(sitl.sim.mode)
    )
    ok = (
        flying
        and left is not None
        and left - killed_at <= loss_t + 0.1
        and sitl.sim.failsafe
        and alive
        and sitl.sim.mode != ap.OFFBOARD
        and vz < 0.5
    )
    return Row(
        "daemon process SIGKILLed mid-flight",
        "SITL's COM_OF_LOSS_T failsafe leaves OFFBOARD (holds/descends or lands); nothing crashes",
        f"killed at {alt:.1f} m; OFFBOARD left {((left or math.nan) - killed_at):.2f} s later "
        f"(COM_OF_LOSS_T {loss_t:g} s) to {mode_name}; SITL still serving: {alive}",
        ok,
        {
            "flying_when_killed": flying,
            "alt_when_killed_m": alt,
            "killed_at_s": killed_at,
            "com_of_loss_t_s": loss_t,
            "last_setpoint_s": last_sp_s,
            "left_offboard_s": left,
            "sitl_mode": sitl.sim.mode,
            "sitl_failsafe": sitl.sim.failsafe,
            "sitl_serving": alive,
            "v_up_end_m_s": vz,
        },
    )


def row_spoof_no_signing() -> Row:
    """A third process floods the daemon with LOCAL_POSITION_NED claiming to be system 1 / comp 1
    (position 40 m off): the daemon's source lock drops them (counted); the mission completes."""

    enc = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    holder: dict = {"sent": 0}

    def on_tick(t_s: float) -> None:
        if MID_MISSION_S <= t_s <= MID_MISSION_S + 3.0:
            m = mavlink.MAVLink_local_position_ned_message(int(t_s * 1000) + 5, 40.0, 40.0, -2.0, 0, 0, 0)
            spoof.sendto(m.pack(enc), ("127.0.0.1", holder["f"].daemon_port))
            holder["sent"] += 1

    f = Flight(on_tick=on_tick)
    holder["f"] = f
    try:
        f.start()
        res = f.finish()
    finally:
        spoof.close()
    s = f.sitl
    n = f.link.foreign_datagrams
    ok = res.completed and n > 100 and s.min_clearance_m > 0
    return Row(
        "spoofed LOCAL_POSITION_NED (sysid 1/comp 1) from a third process, no signing",
        "ignored: daemon locked to the autopilot's address, drops and counts them; mission completes",
        f"{res.exit_reason.value}; {n} spoofed datagrams dropped by the source lock; "
        f"min clearance {_clear(s)}",
        ok,
        _result_facts(res, s) | {"spoofed_sent": holder["sent"], "spoofed_dropped": n},
    )


def row_signing_attacks() -> Row:
    """Signing required on both ends. A third process sends, to both ends: unsigned
    LOCAL_POSITION_NED / DO_SET_MODE(AUTO.LAND), the same signed with a wrong key, and frames
    signed with the right key but an old timestamp (replays). None has an effect; both sides
    count each kind; the mission completes."""

    key = key_from_passphrase("reliability matrix key")
    wrong = SigningKey(bytes(32), "wrong")
    spoof = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    spoof.bind(("127.0.0.1", 0))
    t_unix0 = time.time()
    framers = {
        "unsigned": Framer(1, 1),
        "wrong key": Framer(1, 1, Signer(wrong, 0)),
        "replayed": Framer(1, 1, Signer(key, 0, clock=lambda: t_unix0 - 30.0)),
    }
    gcs_framers = {
        "unsigned": Framer(255, 190),
        "wrong key": Framer(255, 190, Signer(wrong, 0)),
        "replayed": Framer(254, 191, Signer(key, 0, clock=lambda: t_unix0 - 30.0)),
    }
    holder: dict = {"rounds": 0}

    def on_tick(t_s: float) -> None:
        f = holder["f"]
        if MID_MISSION_S <= t_s <= MID_MISSION_S + 2.0 and int(t_s * 100) % 5 == 0:
            holder["rounds"] += 1  # one datagram of each kind to each end
            for _kind, fr in framers.items():
                spoof.sendto(
                    fr.pack("LOCAL_POSITION_NED", int(t_s * 1000) + 5, 40.0, 40.0, -2.0, 0.0, 0.0, 0.0),
                    ("127.0.0.1", f.daemon_port),
                )
            for _kind, fr in gcs_framers.items():
                spoof.sendto(
                    fr.pack(
                        "COMMAND_LONG",
                        1.0,
                        float(ap.MAIN_AUTO),
                        float(ap.SUB_LAND),
                        0.0,
                        0.0,
                        0.0,
                        0.0,
                        176,
                        1,
                        1,
                        0,
                    ),
                    ("127.0.0.1", f.sitl.offboard_port),
                )

    f = Flight(sitl_key=key, daemon_key=key, on_tick=on_tick)
    holder["f"] = f
    try:
        f.start()
        res = f.finish()
    finally:
        spoof.close()
    s = f.sitl
    assert f.link.verifier is not None and s.offboard.verifier is not None  # signing on both ends
    dv = dict(f.link.verifier.counters)
    sv = dict(s.offboard.verifier.counters)
    # DO_SET_MODE AUTO.LAND taken by the SITL while the spoofer sent (plus 0.5 s): the
    # mission's own landing comes later
    window = (MID_MISSION_S, MID_MISSION_S + 2.5)
    land = commands_in_window(s.commands, 176, {2: ap.MAIN_AUTO, 3: ap.SUB_LAND}, *window)
    land_modes = [t for t, mode, _a in s.modes if mode == ap.AUTO_LAND and window[0] <= t <= window[1]]
    kinds = ("unsigned", "bad signature", "replayed")
    ok = (
        res.completed
        and not land
        and not land_modes
        and all(dv.get(k, 0) > 0 for k in kinds)
        and all(sv.get(k, 0) > 0 for k in kinds)
        and s.min_clearance_m > 0
    )
    fmt = lambda d: ", ".join(f"{k} {d.get(k, 0)}" for k in kinds)  # noqa: E731
    return Row(
        "signing required: unsigned, wrong-key and replayed LOCAL_POSITION_NED / DO_SET_MODE",
        "all rejected and counted on both sides; no effect; mission completes",
        f"{res.exit_reason.value}; daemon rejected: {fmt(dv)}; SITL rejected: {fmt(sv)}; "
        f"spoofed DO_SET_MODE obeyed: {len(land)}",
        ok,
        _result_facts(res, s)
        | {
            "spoof_rounds": holder["rounds"],
            "land_commands_taken": len(land),
            "land_mode_entries": len(land_modes),
        }
        | {f"daemon_rejected_{k}": dv.get(k, 0) for k in kinds}
        | {f"sitl_rejected_{k}": sv.get(k, 0) for k in kinds},
    )


ROWS: dict[str, Callable[[], Row]] = {
    "baseline": row_baseline,
    "loss_jitter": row_loss_jitter,
    "latency_dup_reorder": row_latency_dup_reorder,
    "telemetry_freeze": row_telemetry_freeze,
    "daemon_killed": row_daemon_killed,
    "pilot_takeover": row_pilot_takeover,
    "sitl_restart": row_sitl_restart,
    "gyro_bias": row_gyro_bias,
    "thrust_loss": row_thrust_loss,
    "gust": row_gust,
    "spoof": row_spoof_no_signing,
    "signing": row_signing_attacks,
}


def markdown(rows: list[Row]) -> str:
    out = ["| fault | expected behaviour | measured | pass |", "|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r.fault} | {r.expected} | {r.measured} | {'PASS' if r.passed else 'FAIL'} |")
    return "\n".join(out)
