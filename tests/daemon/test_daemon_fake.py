"""The daemon end to end against a scripted fake PX4 in simulated time (tests/daemon/fake_px4.py).

Evidence: the fake implements PX4's documented rules (docs/DESIGN.md section 4, docs/PX4-WIRE-FACTS.md) and
its own point-mass physics independently of the daemon; assertions are on the exact messages the
fake received (with the simulated times they arrived) and on where the fake's vehicle ended up."""

import csv
import itertools
import math
from typing import Any, ClassVar

import pytest

from offboard.daemon import Daemon, DaemonOptions
from offboard.errors import HeartbeatTimeout
from offboard.link.protocol import ExitReason
from offboard.mission.model import Geofence
from tests.daemon.fake_px4 import LOITER, OFFBOARD, POSCTL, FakeLink, FakePx4
from tests.daemon.helpers import waypoint_mission

LINE = [(0.0, 0.0, 3.0), (4.0, 0.0, 3.0)]


def fly(px=None, mission=None, **opts):
    px = px or FakePx4()
    mission = mission or waypoint_mission(LINE)
    options = DaemonOptions(**{"arm": True, "heartbeat_timeout_s": 3.0, **opts})
    daemon = Daemon(FakeLink(px), mission, options=options)
    return daemon, daemon.run(), px


def sent(px, kind=None):
    return [(t, m) for t, m in px.sent if kind is None or m.get_type() == kind]


def test_hold_mission_completes_at_the_end_point():
    """A two-waypoint hold mission: exit COMPLETED (code 0), the fake's vehicle is within 5 cm of
    the last waypoint, and PX4 was left in AUTO.LOITER."""
    _, r, px = fly()
    assert (r.exit_reason, r.exit_code, r.completed) == (ExitReason.COMPLETED, 0, True)
    assert math.dist(px.p, LINE[-1]) < 0.05
    assert px.mode == LOITER and px.armed


def test_message_order_at_start():
    """First messages: HEARTBEAT, SET_MESSAGE_INTERVAL(LOCAL_POSITION_NED), the three parameter
    reads, SET_MESSAGE_INTERVAL(ATTITUDE_QUATERNION) (after the first ACK), then setpoints."""
    _, _, px = fly()
    head = [
        m.get_type() + (f"({int(m.param1)})" if m.get_type() == "COMMAND_LONG" else "")
        for _, m in px.sent[:7]
    ]
    assert head == [
        "HEARTBEAT",
        "COMMAND_LONG(32)",
        "PARAM_REQUEST_READ",
        "PARAM_REQUEST_READ",
        "PARAM_REQUEST_READ",
        "COMMAND_LONG(31)",
        "SET_ATTITUDE_TARGET",
    ]


def test_commands_in_order_with_px4_fields():
    """The COMMAND_LONGs are exactly: 511 x2, DO_SET_MODE(1, 6, 0), ARM(1), DO_SET_MODE(129, 4, 3),
    all to system 1 / component 1."""
    _, _, px = fly()
    cmds = [
        (m.command, m.param1, m.param2, m.param3, m.target_system, m.target_component)
        for _, m in sent(px, "COMMAND_LONG")
    ]
    assert cmds == [
        (511, 32.0, 10000.0, 0.0, 1, 1),
        (511, 31.0, 10000.0, 0.0, 1, 1),
        (176, 1.0, 6.0, 0.0, 1, 1),
        (400, 1.0, 0.0, 0.0, 1, 1),
        (176, 129.0, 4.0, 3.0, 1, 1),
    ]


def test_offboard_requested_after_one_second_of_streaming():
    """DO_SET_MODE OFFBOARD goes out only after >= 1 s of setpoints (>= 100 at 100 Hz)."""
    _, _, px = fly()
    first_sp = sent(px, "SET_ATTITUDE_TARGET")[0][0]
    t_mode = next(t for t, m in sent(px, "COMMAND_LONG") if m.command == 176)
    n_before = sum(1 for t, _ in sent(px, "SET_ATTITUDE_TARGET") if t <= t_mode)
    assert t_mode - first_sp >= 1.0 and n_before >= 100


def test_setpoint_fields():
    """Every SET_ATTITUDE_TARGET: type_mask 7 (body rates ignored), target 1/1, unit quaternion,
    thrust in [0, 1]; before arming the level ground-idle setpoint with thrust 0.1."""
    _, _, px = fly()
    sps = [m for _, m in sent(px, "SET_ATTITUDE_TARGET")]
    assert {(m.type_mask, m.target_system, m.target_component) for m in sps} == {(7, 1, 1)}
    assert all(abs(math.sqrt(sum(c * c for c in m.q)) - 1.0) < 1e-6 for m in sps)
    assert all(0.0 <= m.thrust <= 1.0 for m in sps)
    assert sps[0].thrust == pytest.approx(0.1) and list(sps[0].q) == pytest.approx(
        [1.0, 0.0, 0.0, 0.0], abs=1e-6
    )


def test_one_setpoint_per_position_sample():
    """At 100 Hz telemetry the daemon sends one setpoint per accepted LOCAL_POSITION_NED and no
    watchdog re-sends."""
    _, r, _ = fly()
    assert r.watchdog_resends == 0
    assert r.setpoints_sent == r.telemetry_accepted


def test_heartbeat_at_1hz():
    """The daemon's own HEARTBEATs arrive 1.00 s apart (simulated time)."""
    _, _, px = fly()
    times = [t for t, _ in sent(px, "HEARTBEAT")]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert len(times) >= 10 and all(g == pytest.approx(1.0, abs=0.011) for g in gaps)


def test_slow_telemetry_watchdog_keeps_20hz():
    """With 10 Hz telemetry (the daemon's rate request ignored) setpoints are never more than
    50 ms apart while streaming."""
    px = FakePx4(telemetry_hz=10.0)
    px.rates = {31: 10.0, 32: 10.0}
    orig = px._handle

    def ignore_rate(msg):
        if msg.get_type() == "COMMAND_LONG" and msg.command == 511:
            px._ack(511, 0, msg)  # accepted but not applied
            return
        orig(msg)

    px._handle = ignore_rate
    _, r, px = fly(px)
    times = [t for t, _ in sent(px, "SET_ATTITUDE_TARGET")]
    gaps = [b - a for a, b in itertools.pairwise(times)]
    assert r.watchdog_resends > 0 and max(gaps) <= 0.05 + 1e-9


def test_land_mission_waits_for_disarm():
    """on_complete = land: AUTO.LAND (129, 4, 6) asked, the run ends when the fake disarms on the
    ground: COMPLETED, 'landed and disarmed'."""
    _, r, px = fly(mission=waypoint_mission(LINE, on_complete="land"))
    assert r.exit_reason is ExitReason.COMPLETED and r.detail == "landed and disarmed"
    assert not px.armed and px.p[2] == 0.0
    last = sent(px, "COMMAND_LONG")[-1][1]
    assert (last.command, last.param1, last.param2, last.param3) == (176, 129.0, 4.0, 6.0)


def test_pilot_takeover_stops_commanding():
    """The fake switches to POSCTL at t = 6 s: the daemon exits PILOT_TAKEOVER (code 6) and sends
    no setpoint and no command after the heartbeat that showed POSCTL."""
    px = FakePx4()
    px.at(6.0, lambda f: setattr(f, "mode", POSCTL))
    _, r, px = fly(px)
    assert r.exit_reason is ExitReason.PILOT_TAKEOVER and r.exit_code == 6
    assert r.detail == "mode changed to POSCTL by someone else; stopped commanding"
    after = [m.get_type() for t, m in px.sent if t >= 6.0 and m.get_type() != "HEARTBEAT"]
    assert after == []
    assert px.mode == POSCTL


def test_telemetry_loss_asks_for_hold():
    """Telemetry stops at t = 6 s: within 0.5 s + one check the daemon stops streaming and asks
    for AUTO.LOITER; exit TELEMETRY_LOST (code 5)."""
    px = FakePx4()
    px.at(6.0, lambda f: setattr(f, "telemetry_on", False))
    _, r, px = fly(px)
    assert r.exit_reason is ExitReason.TELEMETRY_LOST and r.exit_code == 5
    t_cmd, cmd = sent(px, "COMMAND_LONG")[-1]
    assert (cmd.command, cmd.param2, cmd.param3) == (176, 4.0, 3.0)
    assert 6.5 <= t_cmd <= 6.56
    assert all(t <= t_cmd for t, _ in sent(px, "SET_ATTITUDE_TARGET"))
    assert px.mode == LOITER


def test_without_arm_waits_for_a_human():
    """Without --arm no ARM command is sent; when the fake is armed by 'a pilot' at t = 5 s in
    OFFBOARD the mission is flown and completes."""
    px = FakePx4()
    px.at(5.0, lambda f: setattr(f, "armed", True))
    _, r, px = fly(px, arm=False)
    assert [m.command for _, m in sent(px, "COMMAND_LONG")] == [511, 511, 176, 176]
    assert r.exit_reason is ExitReason.COMPLETED


def test_autopilot_hover_thrust_is_used():
    """The fake's airframe hovers at 0.6 (MPC_THR_HOVER = 0.6): the daemon reads it and tracks
    (ends within 5 cm); the mean thrust in the last second is 0.6 within 1 %."""
    px = FakePx4(hover_thrust=0.6)
    _, r, px = fly(px, keep_records=True)
    assert r.autopilot_params["MPC_THR_HOVER"] == pytest.approx(0.6)
    assert math.dist(px.p, LINE[-1]) < 0.05
    tail = [rec.cmd_thrust_norm for rec in r.records if rec.t_s > r.records[-1].t_s - 1.0]
    assert sum(tail) / len(tail) == pytest.approx(0.6, rel=0.01)


def test_missing_params_fall_back_to_config():
    """A fake that answers no parameter: the run still completes with the config's values and
    says which parameters were not read."""
    _, r, _ = fly(FakePx4(params={}))
    assert r.params_missing == ("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "COM_OF_LOSS_T")
    assert r.exit_reason is ExitReason.COMPLETED
    assert any("MPC_THR_HOVER not read from the autopilot; the config value is used" in e for e in r.events)


def test_geofence_breach_holds():
    """A geofence of 2 m radius on a 4 m line: exit GEOFENCE with the fence's sentence, hold asked."""
    mission = waypoint_mission(LINE, geofence=Geofence(max_distance_m=2.0))
    _, r, px = fly(mission=mission)
    assert r.exit_reason is ExitReason.GEOFENCE
    assert r.detail.startswith("geofence breached: 2.0 m from the origin, beyond geofence.max_distance_m = 2")
    assert px.mode == LOITER


def test_low_battery_lands():
    """Battery drops to 10 % at t = 5 s: after the 2 s debounce AUTO.LAND is asked, exit
    LOW_BATTERY (code 5)."""
    px = FakePx4()
    px.at(5.0, lambda f: setattr(f, "battery_percent", 10))
    _, r, px = fly(px)
    assert r.exit_reason is ExitReason.LOW_BATTERY
    assert r.detail == "battery at 10 % (below 20 %)"
    cmd = sent(px, "COMMAND_LONG")[-1][1]
    assert (cmd.command, cmd.param2, cmd.param3) == (176, 4.0, 6.0)


def test_stop_request_holds_and_exits_zero():
    """request_stop() in flight (as SIGINT does): hold asked, exit INTERRUPTED with code 0."""
    px = FakePx4()
    holder = {}
    px.at(6.0, lambda f: holder["d"].request_stop())
    daemon = Daemon(
        FakeLink(px), waypoint_mission(LINE), options=DaemonOptions(arm=True, heartbeat_timeout_s=3.0)
    )
    holder["d"] = daemon
    r = daemon.run()
    assert (r.exit_reason, r.exit_code) == (ExitReason.INTERRUPTED, 0)
    assert px.mode == LOITER


def test_nan_samples_are_counted_not_fatal():
    """NaN positions from t = 6.0 to 6.2 s are rejected and counted; the mission still completes."""
    px = FakePx4()
    px.at(6.0, lambda f: setattr(f, "nan_positions", True))
    px.at(6.2, lambda f: setattr(f, "nan_positions", False))
    _, r, _ = fly(px)
    assert 18 <= r.telemetry_rejected["nan"] <= 21
    assert r.exit_reason is ExitReason.COMPLETED


def test_heartbeat_timeout_message():
    """No autopilot: HeartbeatTimeout naming the wait and the likely cause."""
    px = FakePx4()
    px.next_hb = math.inf
    px.telemetry_on = False
    with pytest.raises(HeartbeatTimeout) as info:
        Daemon(FakeLink(px), waypoint_mission(LINE), options=DaemonOptions(heartbeat_timeout_s=2.0)).run()
    assert str(info.value) == (
        "no autopilot HEARTBEAT (compid 1, autopilot != INVALID) within 2 s (is PX4 running and "
        "sending to this address? PX4 SITL sends its offboard link to UDP 14540; `sitl` does too)"
    )


def test_other_systems_are_ignored_and_counted():
    """With --sysid 1 a second autopilot (sysid 2) on the link is ignored and counted, and never
    targeted."""
    from pymavlink.dialects.v20 import common as mavlink2

    from tests.daemon.fake_px4 import _Buf

    px = FakePx4()
    buf = _Buf()
    other = mavlink2.MAVLink(buf, srcSystem=2, srcComponent=1)

    def intruder(f):
        other.send(mavlink2.MAVLink_heartbeat_message(2, 12, 1, OFFBOARD, 3, 3))
        f.extra_out.append(bytes(buf.data))
        buf.data = bytearray()
        f.at(f.t + 0.5, intruder)

    px.at(0.0, intruder)
    _, r, px = fly(px, sysid=1)
    assert r.exit_reason is ExitReason.COMPLETED
    assert r.other_systems.get(2, 0) >= 10
    assert {m.target_system for _, m in sent(px, "COMMAND_LONG")} == {1}


def test_flight_log_columns_and_rows(tmp_path):
    """flight.csv: header = StepRecord fields, one row per setpoint from a state sample, numeric
    columns parse as floats, and the last row's position matches the final state."""
    from offboard.daemon.flightlog import COLUMNS

    _, r, _ = fly(log_dir=tmp_path)
    with open(tmp_path / "flight.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert tuple(rows[0].keys()) == COLUMNS
    assert len(rows) == r.setpoints_sent
    assert float(rows[-1]["p_e_m"]) == pytest.approx(r.final_state.p_enu_m[0], abs=1e-6)
    assert [row["plan"] for row in rows][:1] == ["prearm"]
    assert {"prearm", "takeoff", "mission"} <= {row["plan"] for row in rows}
    assert (
        (tmp_path / "events.log")
        .read_text()
        .splitlines()[0]
        .endswith("autopilot heartbeat from system 1 (autopilot type 12)")
    )


def test_flight_log_has_the_observer_columns(tmp_path):
    """The old columns stay first, in order, and the offset-free law's observer follows them:
    dist_e/n/u_m_s2 (its modelled disturbance D) and drag_per_s (its drag estimate), empty before
    the controller runs (prearm, disarmed) and numbers once it flies; the drag estimate starts
    at the default preset's prior (0.5 /s) at the flight's start (the daemon resets it then)."""
    from offboard.control.params import DEFAULT
    from offboard.daemon.flightlog import COLUMNS

    fly(log_dir=tmp_path)
    with open(tmp_path / "flight.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert COLUMNS[-4:] == ("dist_e_m_s2", "dist_n_m_s2", "dist_u_m_s2", "drag_per_s")
    assert COLUMNS[:5] == ("t_s", "wall_s", "phase", "plan", "waypoint")
    flying = [r for r in rows if r["plan"] in ("takeoff", "mission")]
    assert flying and all(r["drag_per_s"] != "" and r["dist_u_m_s2"] != "" for r in flying)
    assert float(flying[0]["drag_per_s"]) == pytest.approx(DEFAULT.position.drag_per_s, abs=1e-3)
    assert all(
        r["drag_per_s"] == ""
        for r in rows
        if r["plan"] == "prearm" and r["phase"] != "flying" and float(r["cmd_thrust_norm"]) < 0.2
    )


def test_setup_end_and_first_sample_in_one_batch():
    """The last setup reply and the first telemetry sample arrive in the same read (PX4 packs
    several messages per datagram): the controller is still built and the mission completes."""
    px = FakePx4()
    px.hold_replies = True
    _, r, px = fly(px)
    assert r.exit_reason is ExitReason.COMPLETED
    assert math.dist(px.p, LINE[-1]) < 0.05


def test_resume_after_takeover_option():
    """With resume_after_takeover: a switch to POSCTL at t = 6 s pauses the daemon (no command
    while paused), OFFBOARD selected again at t = 9 s resumes; the mission then completes at the
    last waypoint."""
    px = FakePx4()
    px.at(6.0, lambda f: setattr(f, "mode", POSCTL))
    px.at(9.0, lambda f: setattr(f, "mode", OFFBOARD))
    _, r, px = fly(px, resume_after_takeover=True)
    assert r.exit_reason is ExitReason.COMPLETED
    assert math.dist(px.p, LINE[-1]) < 0.05
    assert [t for t, m in sent(px, "COMMAND_LONG") if 6.0 <= t < 10.0] == []
    assert any("paused, no commands; select OFFBOARD to resume" in e for e in r.events)
    assert any("resuming at mission time" in e for e in r.events)


def test_interrupt_while_paused_sends_no_mode():
    """Paused after a takeover, a stop request ends the run (exit 0) without any mode request."""
    px = FakePx4()
    holder = {}
    px.at(6.0, lambda f: setattr(f, "mode", POSCTL))
    px.at(8.0, lambda f: holder["d"].request_stop())
    daemon = Daemon(
        FakeLink(px),
        waypoint_mission(LINE),
        options=DaemonOptions(arm=True, heartbeat_timeout_s=3.0, resume_after_takeover=True),
    )
    holder["d"] = daemon
    r = daemon.run()
    assert r.exit_reason is ExitReason.INTERRUPTED
    assert r.detail == "stopped while paused (the vehicle stays in POSCTL)"
    assert [t for t, m in sent(px, "COMMAND_LONG") if t >= 6.0] == []
    assert px.mode == POSCTL


def test_odometry_state_source():
    """--state-source odometry: the daemon asks for ODOMETRY (331) at 100 Hz, builds the state
    from it (velocity rotated from body FRD) and flies the mission to the end point."""
    _, r, px = fly(state_source="odometry")
    assert [int(m.param1) for _, m in sent(px, "COMMAND_LONG") if m.command == 511] == [331]
    assert r.exit_reason is ExitReason.COMPLETED
    assert math.dist(px.p, LINE[-1]) < 0.05


class _FilteringLink(FakeLink):
    """A FakeLink that decodes only what `set_message_filter` asks for, as MavlinkTransport
    does (the other frames are dropped)."""

    accepted: frozenset[int] | None = None

    def set_message_filter(self, ids):
        self.accepted = None if ids is None else frozenset(ids)

    def poll(self, timeout_s: float):
        got = super().poll(timeout_s)
        ok = self.accepted
        return got if ok is None else [(m, t) for m, t in got if m.get_msgId() in ok]


@pytest.mark.parametrize("source, unread", [("local", {331}), ("odometry", {31, 32})])
def test_the_transport_decodes_only_the_state_stream_the_daemon_flies_on(source, unread):
    """The message filter leaves out the state stream `state_source` does not read (ODOMETRY
    on the local stream, ATTITUDE_QUATERNION + LOCAL_POSITION_NED on odometry) and keeps the
    one it does: the flight still completes at the end point on the filtered link."""
    px = FakePx4()
    link = _FilteringLink(px)
    options = DaemonOptions(arm=True, heartbeat_timeout_s=3.0, state_source=source)
    r = Daemon(link, waypoint_mission(LINE), options=options).run()
    assert link.accepted is not None and not (link.accepted & unread)
    assert {0, 1, 77, 147, 253} <= link.accepted
    assert r.exit_reason is ExitReason.COMPLETED
    assert math.dist(px.p, LINE[-1]) < 0.05


def test_status_line_only_on_a_tty():
    """The live status line writes to a tty (rewritten in place, at most every 0.2 s) and
    nothing otherwise."""
    import io

    from offboard.daemon.flightlog import StatusLine

    class Tty(io.StringIO):
        def isatty(self):
            return True

    tty, pipe = Tty(), io.StringIO()
    on, off = StatusLine(tty), StatusLine(pipe)
    for i, now in enumerate((0.0, 0.1, 0.2)):
        on.update(now, f"OFFBOARD flying {i}")
        off.update(now, f"OFFBOARD flying {i}")
    assert tty.getvalue() == "\rOFFBOARD flying 0\rOFFBOARD flying 2"
    assert pipe.getvalue() == ""


def test_malformed_message_does_not_stop_the_loop():
    """A handler that fails on a message (here: every SYS_STATUS raises ValueError) is counted
    and logged once; the control loop goes on and the mission completes."""

    def broken(self, msg, t_recv):
        raise ValueError("bad field")

    class Fragile(Daemon):
        _handlers: ClassVar[dict[str, Any]] = {**Daemon._handlers, "SYS_STATUS": broken}

    px = FakePx4()
    daemon = Fragile(
        FakeLink(px), waypoint_mission(LINE), options=DaemonOptions(arm=True, heartbeat_timeout_s=3.0)
    )
    r = daemon.run()
    assert r.exit_reason is ExitReason.COMPLETED
    assert daemon.handler_errors >= 10
    assert sum("ignored a malformed SYS_STATUS: ValueError: bad field" in e for e in r.events) == 1


def test_stop_before_any_heartbeat():
    """A stop requested while waiting for the autopilot ends the wait at once: INTERRUPTED,
    exit code 0, nothing sent but the daemon's own HEARTBEAT announcing it (at t = 0)."""
    px = FakePx4()
    px.next_hb = math.inf
    px.telemetry_on = False
    daemon = Daemon(FakeLink(px), waypoint_mission(LINE), options=DaemonOptions(heartbeat_timeout_s=30.0))
    px.at(0.5, lambda f: daemon.request_stop())
    r = daemon.run()
    assert (r.exit_reason, r.exit_code, r.detail) == (
        ExitReason.INTERRUPTED,
        0,
        "stopped before an autopilot was heard",
    )
    assert [(t, m.get_type()) for t, m in px.sent] == [(0.0, "HEARTBEAT")] and px.t < 1.0
