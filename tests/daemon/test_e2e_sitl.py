"""The daemon end to end against the bundled SITL over UDP on loopback (free ports).

Evidence: the SITL is an independent PX4 emulation (its own modes, arming rules, plant and
attitude loop, written to docs/PX4-WIRE-FACTS.md); assertions are on the SITL's own plant state and
mode, and on the traffic a UDP relay between the two saw. Kept short: tens of seconds wall."""

from __future__ import annotations

import math
import select
import socket
import threading
import time
from contextlib import contextmanager

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from offboard.daemon import DaemonOptions, run_mission
from offboard.daemon.runner import open_link
from offboard.link.address import parse_connection
from offboard.link.protocol import ExitReason
from offboard.mission import loads_mission
from sitl.server import Sitl, SitlConfig

pytestmark = pytest.mark.e2e

SHORT = """
name = "e2e-short"
frame = "enu"
on_complete = "{on_complete}"
speed_m_s = 2.0
[[waypoints]]
position_m = [0.0, 0.0, 2.0]
[[waypoints]]
position_m = [3.0, 0.0, 2.0]
"""

LONG = """
name = "e2e-long"
frame = "enu"
on_complete = "hold"
speed_m_s = 1.0
[[waypoints]]
position_m = [0.0, 0.0, 2.0]
[[waypoints]]
position_m = [20.0, 0.0, 2.0]
"""


class Relay:
    """UDP relay daemon <-> SITL offboard link that can cut the SITL -> daemon direction and
    records (wall time, direction, message type, mode/command fields) of everything it passes."""

    def __init__(self) -> None:
        self.to_daemon = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.to_daemon.bind(("127.0.0.1", 0))
        self.port = self.to_daemon.getsockname()[1]  # the SITL sends here, the daemon too
        self.daemon_addr = None
        self.sitl_addr = None
        self.cut_downlink = False
        self.log: list[tuple[float, str, object]] = []
        #: with watch_heartbeats: (wall time forwarded to the daemon, custom_mode) of each
        #: HEARTBEAT from the SITL
        self.watch_heartbeats = False
        self.down_heartbeats: list[tuple[float, int]] = []
        self._parse_up = mavlink2.MAVLink(None)
        self._parse_up.robust_parsing = True
        self._parse_down = mavlink2.MAVLink(None)
        self._parse_down.robust_parsing = True
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self, daemon_port: int, sitl_port: int) -> None:
        self.daemon_addr = ("127.0.0.1", daemon_port)
        self.sitl_addr = ("127.0.0.1", sitl_port)
        self._thread.start()

    def _run(self) -> None:
        sock = self.to_daemon
        while not self._stop.is_set():
            r, _, _ = select.select([sock], [], [], 0.05)
            if not r:
                continue
            try:
                data, addr = sock.recvfrom(65535)
            except OSError:
                return
            if addr == self.sitl_addr:
                if not self.cut_downlink:
                    sock.sendto(data, self.daemon_addr)
                    if self.watch_heartbeats:
                        now = time.monotonic()
                        for m in self._parse_down.parse_buffer(data) or []:
                            if m.get_type() == "HEARTBEAT":
                                self.down_heartbeats.append((now, m.custom_mode))
            else:
                now = time.monotonic()
                for m in self._parse_up.parse_buffer(data) or []:
                    self.log.append((now, m.get_type(), m))
                sock.sendto(data, self.sitl_addr)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.to_daemon.close()


@contextmanager
def sitl_and_link(clock: str, relay: Relay | None = None):
    """A SITL on free ports sending to the daemon's link (directly or through `relay`)."""
    options = DaemonOptions(arm=True, heartbeat_timeout_s=5.0, keep_records=True)
    link = open_link(parse_connection("udpin://127.0.0.1:0"), options, None)
    daemon_port = link.local_address[1]
    remote = relay.port if relay else daemon_port
    sitl = Sitl(
        SitlConfig(offboard_port=0, offboard_remote_port=remote, gcs_port=0, gcs_remote_port=0, clock=clock)
    )
    try:
        sitl.start()
        if relay:
            relay.start(daemon_port, sitl.offboard_port)
        sitl.start_thread()
        yield sitl, link, options
    finally:
        sitl.stop()
        if relay:
            relay.stop()
        link.close()


def _fly(link, mission, options, **kw):
    return run_mission(link, mission, options=options, **kw)


def _wait_for(cond, timeout_s: float = 30.0) -> bool:
    """Poll `cond` every 20 ms (wall) until it holds or `timeout_s` passes; whether it held."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _along_leg_m(sitl) -> float:
    """How far east the SITL's own plant is (the LONG mission's leg runs east at 2 m altitude)."""
    p = sitl.sim.state.p_enu_m
    return p[0] if p[2] > 1.5 else 0.0


@pytest.mark.timeout(90)
def test_short_mission_realtime_holds_at_end():
    """Real time: take-off, a 3 m leg, hold. Completed; the SITL's estimate (what PX4 holds on)
    is within 0.3 m of the last waypoint, its plant within 1 m (px4-sih's EKF2 is decimetres from
    the truth, as PX4's is), and the SITL is in AUTO.LOITER, armed."""
    mission = loads_mission(SHORT.format(on_complete="hold"))
    with sitl_and_link("realtime") as (sitl, link, options):
        r = _fly(link, mission, options)
        p_est = sitl.sim.wire_state.p_enu_m
        p = sitl.sim.state.p_enu_m
        mode, armed = sitl.sim.mode, sitl.sim.armed
    assert r.exit_reason is ExitReason.COMPLETED, r.detail
    assert math.dist(p_est, (3.0, 0.0, 2.0)) < 0.3
    assert math.dist(p, (3.0, 0.0, 2.0)) < 1.0
    assert mode == (4, 3) and armed
    assert r.watchdog_resends < 0.2 * r.setpoints_sent  # one setpoint per sample, mostly


@pytest.mark.timeout(90)
def test_short_mission_lockstep_lands():
    """Lockstep: the same mission ending with a landing: completed after the disarm; the SITL's
    plant is on the ground near the last waypoint, not home 3 m away: its estimate within 1 m
    and its truth within 1.5 m (AUTO.LAND holds x/y with PX4's slow position P loop, MPC_XY_P
    0.95 /s, on EKF2's estimate, which wanders decimetres during the descent and on the ground:
    0.3-0.7 m seen in lockstep); tracking error during the mission < 0.2 m."""
    mission = loads_mission(SHORT.format(on_complete="land"))
    with sitl_and_link("lockstep") as (sitl, link, options):
        r = _fly(link, mission, options)
        p = sitl.sim.state.p_enu_m
        p_est = sitl.sim.wire_state.p_enu_m
        armed = sitl.sim.armed
    assert r.exit_reason is ExitReason.COMPLETED and r.detail == "landed and disarmed"
    assert not armed and p[2] < 0.1
    assert math.dist(p_est[:2], (3.0, 0.0)) < 1.0
    assert math.dist(p[:2], (3.0, 0.0)) < 1.5
    errs = [rec.err_m for rec in r.records if rec.plan == "mission"]
    assert errs and max(errs) < 0.2


@pytest.mark.timeout(90)
def test_pilot_takeover_against_sitl():
    """A ground station switches the SITL to Hold (AUTO.LOITER; the SITL has no RC, so manual
    modes are refused in flight) mid-mission, in lockstep: the daemon exits PILOT_TAKEOVER within
    about one heartbeat, sends at most the one setpoint already in flight after the relay passed
    it the HEARTBEAT showing the mode, and never asked for any mode but OFFBOARD."""
    relay = Relay()
    relay.watch_heartbeats = True
    mission = loads_mission(LONG)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    with sitl_and_link("lockstep", relay) as (sitl, link, options):
        holder = {}

        def watch(daemon):
            holder["d"] = daemon

        def pilot():
            if not _wait_for(lambda: _along_leg_m(sitl) >= 1.5):
                return  # the test fails on the exit reason
            holder["t"] = time.monotonic()
            gcs.sendto(
                mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 129, 4, 3, 0, 0, 0, 0).pack(enc),
                ("127.0.0.1", sitl.gcs_port),
            )

        th = threading.Thread(target=pilot, daemon=True)
        th.start()
        r = _fly(link, mission, options, on_daemon=watch)
        t_end = time.monotonic()
        mode = sitl.sim.mode
    gcs.close()
    assert r.exit_reason is ExitReason.PILOT_TAKEOVER and r.exit_code == 6
    assert r.detail == "mode changed to AUTO.LOITER by someone else; stopped commanding"
    assert mode == (4, 3)
    assert t_end - holder["t"] < 2.5
    # the first HEARTBEAT showing AUTO.LOITER (custom_mode: main mode in byte 2, sub mode in 3)
    t_hb = next(
        t for t, cm in relay.down_heartbeats if t >= holder["t"] and (cm >> 16) & 0xFFFF == (3 << 8) | 4
    )
    after = [kind for t, kind, m in relay.log if t > t_hb and kind == "SET_ATTITUDE_TARGET"]
    assert len(after) <= 1  # the reply to a sample it read before that HEARTBEAT
    assert not any(
        kind == "COMMAND_LONG" and m.command == 176 and m.param2 != 6.0 for _, kind, m in relay.log
    )


@pytest.mark.timeout(90)
def test_telemetry_loss_against_sitl():
    """The SITL -> daemon direction is cut mid-mission (real time): the daemon stops streaming
    after 0.5 s, asks for AUTO.LOITER (which reaches the SITL: it holds), exits TELEMETRY_LOST."""
    relay = Relay()
    mission = loads_mission(LONG)
    with sitl_and_link("realtime", relay) as (sitl, link, options):
        holder = {}

        def cut():
            if not _wait_for(lambda: _along_leg_m(sitl) >= 0.5):
                return  # the test fails on the exit reason
            holder["t"] = time.monotonic()
            relay.cut_downlink = True

        threading.Thread(target=cut, daemon=True).start()
        r = _fly(link, mission, options, on_daemon=lambda d: holder.__setitem__("d", d))
        mode = sitl.sim.mode
    assert r.exit_reason is ExitReason.TELEMETRY_LOST and r.exit_code == 5
    assert mode == (4, 3)
    t_cut = holder["t"]
    hold = [
        t
        for t, kind, m in relay.log
        if kind == "COMMAND_LONG" and m.command == 176 and (m.param2, m.param3) == (4.0, 3.0)
    ]
    assert hold and 0.45 <= hold[0] - t_cut <= 1.0  # before PX4's own COM_OF_LOSS_T = 1 s
    last_sp = max(t for t, kind, _ in relay.log if kind == "SET_ATTITUDE_TARGET")
    assert last_sp <= hold[0] + 0.001


@pytest.mark.timeout(90)
def test_resume_after_takeover_against_sitl():
    """With resume_after_takeover (lockstep): a ground station selects Hold mid-mission, then
    OFFBOARD again; the daemon pauses without sending any command, resumes, and completes the
    mission at the last waypoint (the SITL's estimate within 0.3 m, its truth within 1 m)."""
    from dataclasses import replace

    mission = loads_mission(LONG)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    enc = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    relay = Relay()
    relay.watch_heartbeats = True
    with sitl_and_link("lockstep", relay) as (sitl, link, options):
        holder = {}

        def pilot():
            if not _wait_for(lambda: _along_leg_m(sitl) >= 2.0):
                return  # the test fails: no "resuming" event
            holder["takeover_at"] = time.monotonic()
            gcs.sendto(
                mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 129, 4, 3, 0, 0, 0, 0).pack(enc),
                ("127.0.0.1", sitl.gcs_port),
            )
            # the daemon has been passed the HEARTBEAT showing Hold (it pauses on it), and 0.5 s more
            if not _wait_for(
                lambda: any(
                    t >= holder["takeover_at"] and (cm >> 16) & 0xFFFF == (3 << 8) | 4
                    for t, cm in relay.down_heartbeats
                )
            ):
                return
            holder["paused_at"] = time.monotonic()
            time.sleep(0.5)
            holder["resume_at"] = time.monotonic()
            gcs.sendto(
                mavlink2.MAVLink_command_long_message(1, 1, 176, 0, 129, 6, 0, 0, 0, 0, 0).pack(enc),
                ("127.0.0.1", sitl.gcs_port),
            )

        threading.Thread(target=pilot, daemon=True).start()
        r = run_mission(
            link,
            mission,
            options=replace(options, resume_after_takeover=True),
            on_daemon=lambda d: holder.__setitem__("d", d),
        )
        p = sitl.sim.state.p_enu_m
        p_est = sitl.sim.wire_state.p_enu_m
    gcs.close()
    assert r.exit_reason is ExitReason.COMPLETED, r.detail
    # the end of the leg on the estimate the daemon flies (0.3 m), and in truth within px4-sih's
    # EKF2 error (1 m: decimetres, as PX4's; 0.33-0.5 m seen against a 0.3 m bound before)
    assert math.dist(p_est, (20.0, 0.0, 2.0)) < 0.3
    assert math.dist(p, (20.0, 0.0, 2.0)) < 1.0
    commands = [
        m
        for t, kind, m in relay.log
        if kind == "COMMAND_LONG" and holder["takeover_at"] <= t <= holder["resume_at"]
    ]
    assert [(m.command, m.param2, m.param3) for m in commands] == []
    assert any("resuming at mission time" in e for e in r.events)
