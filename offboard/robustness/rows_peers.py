"""The fault-matrix rows of peer failures: the pilot takes over from the ground-station link, the
SITL restarts mid-mission, the daemon's process is SIGKILLed mid-flight."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import replace

from pymavlink.dialects.v20 import common as mavlink

from offboard.robustness.flight import MID_MISSION_S, Flight, ObservedSitl
from offboard.robustness.verdicts import Row, result_facts
from sitl import autopilot as ap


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
        result_facts(res, s)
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
        result_facts(res, s)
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
        # the kill's instant on the SITL's clock is when the signal goes, not when the kernel has
        # reaped the process: the SITL runs on meanwhile, and a reap slower than COM_OF_LOSS_T
        # would put the failsafe's mode change before a `killed_at` read after `wait`
        killed_at = sitl.sim.t_s
        t_kill = time.monotonic()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10.0)
        reap_s = time.monotonic() - t_kill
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
        f"(COM_OF_LOSS_T {loss_t:g} s) to {mode_name}; SITL still serving: {alive}; "
        f"process reaped {reap_s:.3f} s after the signal",
        ok,
        {
            "flying_when_killed": flying,
            "alt_when_killed_m": alt,
            "killed_at_s": killed_at,
            "reap_wall_s": reap_s,
            "com_of_loss_t_s": loss_t,
            "last_setpoint_s": last_sp_s,
            "left_offboard_s": left,
            "sitl_mode": sitl.sim.mode,
            "sitl_failsafe": sitl.sim.failsafe,
            "sitl_serving": alive,
            "v_up_end_m_s": vz,
        },
    )
