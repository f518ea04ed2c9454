"""The PX4 offboard protocol state machine against exact expected messages.

Evidence: the expected messages (type, every field, order, times) are written out from the
MAVLink common message definitions and the PX4 conventions recorded in docs/DESIGN.md section 4 /
docs/PX4-WIRE-FACTS.md (DO_SET_MODE param1 = 1 + 128 when armed, custom main/sub modes, type_mask 7,
SET_MESSAGE_INTERVAL in microseconds), not computed by the code under test."""

import pytest

from offboard.link import messages, px4
from offboard.link.protocol import ExitReason, OffboardProtocol, Phase, ProtocolConfig, VehicleStatus

HB_ONBOARD = (
    "HEARTBEAT",
    {"type": 18, "autopilot": 8, "base_mode": 0, "custom_mode": 0, "system_status": 4, "mavlink_version": 3},
)


def cmd(command, confirmation, *params):
    p = list(params) + [0.0] * (7 - len(params))
    return (
        "COMMAND_LONG",
        {
            "target_system": 1,
            "target_component": 1,
            "command": command,
            "confirmation": confirmation,
            "param1": p[0],
            "param2": p[1],
            "param3": p[2],
            "param4": p[3],
            "param5": p[4],
            "param6": p[5],
            "param7": p[6],
        },
    )


def param_read(name):
    return (
        "PARAM_REQUEST_READ",
        {"target_system": 1, "target_component": 1, "param_id": name, "param_index": -1},
    )


def as_tuples(msgs):
    out = []
    for m in msgs:
        d = m.to_dict()
        d.pop("mavpackettype")
        if "param_id" in d and isinstance(d["param_id"], bytes):
            d["param_id"] = d["param_id"].decode()
        out.append((m.get_type(), d))
    return out


def status(main, sub=0, armed=False):
    return VehicleStatus(armed=armed, mode=px4.Px4Mode(main, sub), system_status=4 if armed else 3)


LOITER = status(px4.MAIN_AUTO, px4.SUB_AUTO_LOITER)


def setpoint(i=0):
    return messages.set_attitude_target(i, 1, 1, (1.0, 0.0, 0.0, 0.0), 0.5)


def through_setup(p, now=0.0):
    """Run start() and answer everything at once; returns the protocol in WAIT_STATE."""
    p.start(now)
    p.on_command_ack(px4.MAV_CMD_SET_MESSAGE_INTERVAL, 0, now)
    p.on_command_ack(px4.MAV_CMD_SET_MESSAGE_INTERVAL, 0, now)
    for name, value in (("MPC_THR_HOVER", 0.5), ("MPC_TILTMAX_AIR", 45.0), ("COM_OF_LOSS_T", 1.0)):
        p.on_param_value(name, value, now)
    assert p.phase is Phase.WAIT_STATE
    return p


def stream_until_mode_request(p, now=0.0, t0=10.0):
    """Stream 100 Hz setpoints until DO_SET_MODE OFFBOARD goes out; returns (msgs, now, t)."""
    p.on_heartbeat(LOITER, now)
    p.on_state(t0, now)
    for i in range(1000):
        t = t0 + i * 0.01
        out = p.setpoint_sent(setpoint(i), t, now + i * 0.01)
        if out:
            return out, now + i * 0.01, t
    raise AssertionError("no mode request")


def engaged_flying(arm=True):
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=arm)))
    _out, now, _ = stream_until_mode_request(p)
    p.on_command_ack(px4.MAV_CMD_DO_SET_MODE, 0, now)
    p.on_heartbeat(status(px4.MAIN_OFFBOARD), now + 0.5)
    if arm:
        p.on_command_ack(px4.MAV_CMD_COMPONENT_ARM_DISARM, 0, now + 0.51)
    p.on_heartbeat(status(px4.MAIN_OFFBOARD, armed=True), now + 1.0)
    assert p.phase is Phase.FLYING
    return p, now + 1.0


def test_start_sends_heartbeat_first_interval_and_param_reads():
    """start(): own heartbeat (onboard controller), one SET_MESSAGE_INTERVAL (100 Hz = 10000 us for
    LOCAL_POSITION_NED), then a by-name read of each parameter."""
    p = OffboardProtocol(ProtocolConfig())
    assert as_tuples(p.start(0.0)) == [
        HB_ONBOARD,
        cmd(511, 0, 32.0, 10000.0),
        param_read("MPC_THR_HOVER"),
        param_read("MPC_TILTMAX_AIR"),
        param_read("COM_OF_LOSS_T"),
    ]
    assert p.phase is Phase.SETUP


def test_second_interval_request_waits_for_first_ack():
    """The ATTITUDE_QUATERNION interval request goes out only when the first one is ACKed."""
    p = OffboardProtocol(ProtocolConfig())
    p.start(0.0)
    assert p.tick(0.5) == []
    assert as_tuples(p.on_command_ack(511, 0, 0.6)) == [cmd(511, 0, 31.0, 10000.0)]


def test_gcs_heartbeat_option():
    """With gcs_heartbeat the daemon announces itself as a ground station (type 6)."""
    p = OffboardProtocol(ProtocolConfig(gcs_heartbeat=True, params=(), stream_messages=()))
    assert as_tuples(p.start(0.0)) == [("HEARTBEAT", {**HB_ONBOARD[1], "type": 6})]


def test_heartbeat_is_exactly_1hz():
    """Ticking every 10 ms for 10 s gives heartbeats at t = 0, 1, ..., 10 exactly."""
    p = OffboardProtocol(ProtocolConfig(params=(), stream_messages=()))
    times = [0.0] if p.start(0.0) else []
    for i in range(1, 1001):
        now = i * 0.01
        if any(m.get_type() == "HEARTBEAT" for m in p.tick(now)):
            times.append(now)
    assert times == pytest.approx([float(k) for k in range(11)])


def test_param_timeout_retries_once_then_uses_config():
    """An unanswered parameter is requested again after 1 s, then given up after 2 s; setup ends."""
    p = OffboardProtocol(ProtocolConfig(params=("MPC_THR_HOVER",), stream_messages=()))
    p.start(0.0)
    assert as_tuples(p.tick(0.99)) == []
    assert as_tuples(p.tick(1.0)) == [HB_ONBOARD, param_read("MPC_THR_HOVER")]
    assert p.tick(1.5) == []
    p.tick(2.0)
    assert p.params_missing == ["MPC_THR_HOVER"]
    assert p.param_values == {}
    assert p.phase is Phase.WAIT_STATE


def test_param_answer_is_recorded():
    """A PARAM_VALUE for a requested name is stored; an unsolicited one is ignored."""
    p = OffboardProtocol(ProtocolConfig(params=("MPC_THR_HOVER",), stream_messages=()))
    p.start(0.0)
    p.on_param_value("SYS_AUTOSTART", 10040.0, 0.1)
    assert p.phase is Phase.SETUP
    p.on_param_value("MPC_THR_HOVER", 0.42, 0.2)
    assert p.param_values == {"MPC_THR_HOVER": 0.42}
    assert p.phase is Phase.WAIT_STATE


def test_no_setpoints_before_a_state():
    """Streaming starts only with the first valid state sample."""
    p = through_setup(OffboardProtocol(ProtocolConfig()))
    assert p.streaming is False
    p.on_state(3.0, 0.1)
    assert p.streaming is True and p.phase is Phase.STREAM


def test_offboard_requested_after_one_second_of_stream():
    """DO_SET_MODE(1, 6, 0) goes out with the setpoint 1.00 s (vehicle time) after the first one
    (sample 100 at 100 Hz), not before."""
    p = through_setup(OffboardProtocol(ProtocolConfig()))
    out, _, t = stream_until_mode_request(p, t0=10.0)
    assert t == pytest.approx(11.0)
    assert as_tuples(out) == [cmd(176, 0, 1.0, 6.0, 0.0)]
    assert p.stats.setpoints_sent == 101


def test_arm_after_offboard_confirmed_by_heartbeat():
    """After the ACK, ARM waits for a heartbeat showing OFFBOARD; then COMPONENT_ARM_DISARM(1)."""
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=True)))
    _, now, _ = stream_until_mode_request(p)
    assert p.on_command_ack(176, 0, now + 0.01) == []
    assert p.phase is Phase.CONFIRM_OFFBOARD
    assert p.on_heartbeat(LOITER, now + 0.3) == []
    assert as_tuples(p.on_heartbeat(status(px4.MAIN_OFFBOARD), now + 0.8)) == [cmd(400, 0, 1.0)]
    assert p.engaged is True and p.phase is Phase.ARMING


def test_without_arm_flag_waits_for_a_human():
    """Without --arm no arm command is sent; a heartbeat showing armed starts the flight."""
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=False)))
    _, now, _ = stream_until_mode_request(p)
    p.on_command_ack(176, 0, now)
    assert p.on_heartbeat(status(px4.MAIN_OFFBOARD), now + 0.5) == []
    assert p.phase is Phase.WAIT_ARMED
    assert p.tick(now + 100.0) == [] or p.phase is Phase.WAIT_ARMED
    p.on_heartbeat(status(px4.MAIN_OFFBOARD, armed=True), now + 101.0)
    assert p.phase is Phase.FLYING


def test_command_retries_on_missing_ack_then_fails():
    """No COMMAND_ACK and no HEARTBEAT showing OFFBOARD, vehicle time advancing with the wall
    clock: resent after 1, 3 and 6 s (waits 1, 2, 3 s: backoff x2 capped at 3 s) and 9 s with
    confirmation 1-4, then COMMAND_FAILED at 12 s (5 attempts) and streaming stops."""
    p = through_setup(OffboardProtocol(ProtocolConfig(heartbeat_period_s=100.0)))
    _, now, t = stream_until_mode_request(p)
    resent = {}
    for k in range(1, 1300):
        dt = k * 0.01
        p.on_state(t + dt, now + dt)
        out = [m for m in as_tuples(p.tick(now + dt)) if m[0] == "COMMAND_LONG"]
        if out:
            resent[round(dt, 2)] = out
        if p.done:
            break
    assert resent == {
        1.0: [cmd(176, 1, 1.0, 6.0, 0.0)],
        3.0: [cmd(176, 2, 1.0, 6.0, 0.0)],
        6.0: [cmd(176, 3, 1.0, 6.0, 0.0)],
        9.0: [cmd(176, 4, 1.0, 6.0, 0.0)],
    }
    assert p.exit_reason is ExitReason.COMMAND_FAILED and round(dt, 2) == 12.0
    assert p.exit_detail == (
        "DO_SET_MODE OFFBOARD: no COMMAND_ACK and no HEARTBEAT showing it after 5 attempts "
        "(12 s of vehicle time) (is the setpoint stream reaching PX4?)"
    )
    assert p.streaming is False


def test_temporarily_rejected_arm_is_retried_after_one_second():
    """ARM answered TEMPORARILY_REJECTED is sent again 1 s later with confirmation 1."""
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=True, heartbeat_period_s=100.0)))
    _, now, _ = stream_until_mode_request(p)
    p.on_command_ack(176, 0, now)
    p.on_heartbeat(status(px4.MAIN_OFFBOARD), now + 0.1)
    assert p.on_command_ack(400, 1, now + 0.2) == []

    def commands(msgs):
        return [m for m in as_tuples(msgs) if m[0] == "COMMAND_LONG"]

    assert commands(p.tick(now + 1.19)) == []
    assert commands(p.tick(now + 1.2)) == [cmd(400, 1, 1.0)]


def test_denied_arm_ends_the_run():
    """ARM answered DENIED ends the run with COMMAND_FAILED and a hint."""
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=True)))
    _, now, _ = stream_until_mode_request(p)
    p.on_command_ack(176, 0, now)
    p.on_heartbeat(status(px4.MAIN_OFFBOARD), now + 0.1)
    p.on_command_ack(400, 2, now + 0.2)
    assert p.exit_reason is ExitReason.COMMAND_FAILED
    assert p.exit_detail == "arming: DENIED (check PX4's preflight checks, e.g. in QGroundControl)"


def test_watchdog_resends_last_setpoint_at_20hz():
    """With no new sample, the last setpoint is re-sent every 50 ms (the very same message)."""
    p = through_setup(OffboardProtocol(ProtocolConfig(heartbeat_period_s=100.0)))
    p.on_state(1.0, 0.0)
    sp = setpoint(7)
    p.setpoint_sent(sp, 1.0, 0.0)
    assert p.tick(0.049) == []
    assert p.tick(0.05) == [sp]
    assert p.tick(0.099) == []
    assert p.tick(0.1) == [sp]
    assert p.stats.watchdog_resends == 2


def test_pilot_takeover_stops_at_once_and_never_fights():
    """A heartbeat with another mode while flying: streaming stops, nothing is sent (no mode
    request), exit PILOT_TAKEOVER; later ticks send nothing."""
    p, now = engaged_flying()
    out = p.on_heartbeat(status(px4.MAIN_POSCTL, armed=True), now + 1.0)
    assert out == []
    assert p.streaming is False
    assert p.exit_reason is ExitReason.PILOT_TAKEOVER
    assert p.exit_detail == "mode changed to POSCTL by someone else; stopped commanding"
    assert p.tick(now + 2.0) == []


def test_finish_hold_requests_loiter_then_completes():
    """finish('hold'): DO_SET_MODE(129, 4, 3) while still streaming; ACK -> COMPLETED, stream off."""
    p, now = engaged_flying()
    assert as_tuples(p.finish("hold", now)) == [cmd(176, 0, 129.0, 4.0, 3.0)]
    assert p.streaming is True
    p.on_command_ack(176, 0, now + 0.01)
    assert p.streaming is False
    assert p.exit_reason is ExitReason.COMPLETED and p.exit_detail == "holding (AUTO.LOITER)"


def test_finish_land_waits_for_disarm():
    """finish('land'): DO_SET_MODE(129, 4, 6); ACK -> WAIT_DISARM; the mode PX4 reverts to is
    ignored; a disarmed heartbeat completes the run."""
    p, now = engaged_flying()
    assert as_tuples(p.finish("land", now)) == [cmd(176, 0, 129.0, 4.0, 6.0)]
    p.on_command_ack(176, 0, now + 0.01)
    assert p.phase is Phase.WAIT_DISARM and p.streaming is False
    p.on_heartbeat(status(px4.MAIN_AUTO, px4.SUB_AUTO_LAND, armed=True), now + 1.0)
    assert p.phase is Phase.WAIT_DISARM
    p.on_heartbeat(status(px4.MAIN_OFFBOARD, armed=False), now + 15.0)
    assert p.exit_reason is ExitReason.COMPLETED and p.exit_detail == "landed and disarmed"


def test_failsafe_stops_stream_and_asks_for_hold():
    """failsafe(TELEMETRY_LOST, 'hold'): streaming off at once, DO_SET_MODE AUTO.LOITER; after the
    ACK the run ends with that reason."""
    p, now = engaged_flying()
    out = p.failsafe(ExitReason.TELEMETRY_LOST, "hold", "no telemetry for 0.5 s", now)
    assert p.streaming is False
    assert as_tuples(out) == [cmd(176, 0, 129.0, 4.0, 3.0)]
    p.on_command_ack(176, 0, now + 0.01)
    assert p.exit_reason is ExitReason.TELEMETRY_LOST
    assert p.exit_detail == "no telemetry for 0.5 s"


def test_failsafe_land_action():
    """A land action asks for AUTO.LAND (main 4, sub 6)."""
    p, now = engaged_flying()
    out = p.failsafe(ExitReason.LOW_BATTERY, "land", "battery 10 %", now)
    assert as_tuples(out) == [cmd(176, 0, 129.0, 4.0, 6.0)]


def test_interrupt_before_engaging_sends_nothing():
    """SIGINT before OFFBOARD was engaged: no mode request, exit INTERRUPTED (exit code 0)."""
    p = through_setup(OffboardProtocol(ProtocolConfig()))
    p.on_state(1.0, 0.0)
    assert p.interrupt(0.1) == []
    assert p.exit_reason is ExitReason.INTERRUPTED and p.exit_reason.exit_code == 0


def test_interrupt_while_flying_asks_for_hold():
    """SIGINT in flight: hold requested (DO_SET_MODE AUTO.LOITER), then exit INTERRUPTED."""
    p, now = engaged_flying()
    assert as_tuples(p.interrupt(now)) == [cmd(176, 0, 129.0, 4.0, 3.0)]
    p.on_command_ack(176, 0, now + 0.01)
    assert p.exit_reason is ExitReason.INTERRUPTED


def test_disarm_by_someone_else_ends_the_flight():
    """A disarmed heartbeat during the flight (still OFFBOARD) ends it with DISARMED."""
    p, now = engaged_flying()
    p.on_heartbeat(status(px4.MAIN_OFFBOARD, armed=False), now + 1.0)
    assert p.exit_reason is ExitReason.DISARMED


def test_exit_codes():
    """Exit codes: completed/interrupted 0, command failure 4, failsafes 5, takeover/disarm 6."""
    assert {r.name: r.exit_code for r in ExitReason} == {
        "COMPLETED": 0,
        "INTERRUPTED": 0,
        "TELEMETRY_LOST": 5,
        "PILOT_TAKEOVER": 6,
        "DISARMED": 6,
        "INFEASIBLE": 5,
        "GEOFENCE": 5,
        "LOW_BATTERY": 5,
        "CONTROLLER_ERROR": 5,
        "COMMAND_FAILED": 4,
        "AUTOPILOT_RESTARTED": 5,
        "INSIDE_ZONE": 5,
        "REROUTE_FAILED": 5,
        "FENCE_STALE": 5,
    }


def test_resume_option_pauses_then_resumes_without_commands():
    """resume_after_takeover: POSCTL -> PAUSED (nothing sent, still streaming for PX4's sake);
    OFFBOARD again -> FLYING; no COMMAND_LONG in between."""
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=True, resume_after_takeover=True)))
    _out, now, _ = stream_until_mode_request(p)
    p.on_command_ack(176, 0, now)
    p.on_heartbeat(status(px4.MAIN_OFFBOARD), now + 0.5)
    p.on_command_ack(400, 0, now + 0.51)
    p.on_heartbeat(status(px4.MAIN_OFFBOARD, armed=True), now + 1.0)
    assert p.on_heartbeat(status(px4.MAIN_POSCTL, armed=True), now + 2.0) == []
    assert p.phase is Phase.PAUSED and p.streaming is True
    msgs = []
    for k in range(1, 200):
        msgs += p.tick(now + 2.0 + k * 0.01)
    assert [m for m in msgs if m.get_type() == "COMMAND_LONG"] == []
    assert p.on_heartbeat(status(px4.MAIN_OFFBOARD, armed=True), now + 4.0) == []
    assert p.phase is Phase.FLYING
