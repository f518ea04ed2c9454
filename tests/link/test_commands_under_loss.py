"""Mode and arm commands under loss: confirmed by the vehicle's HEARTBEAT as well as by its
COMMAND_ACK, retried on the vehicle's clock, failed only when the vehicle neither answers nor
changes state (`offboard.link.protocol`, a pure state machine driven with exact times).

Evidence: the messages out (written out from MAVLink's COMMAND_LONG fields, as in
test_protocol.py), the phases and exit reasons, for HEARTBEATs and samples whose times the test
chooses; the vehicle's clock is the samples' time, the wall clock the `now_s` passed in."""

from offboard.link import px4
from offboard.link.protocol import ExitReason, OffboardProtocol, Phase, ProtocolConfig
from tests.link.test_protocol import (
    LOITER,
    as_tuples,
    cmd,
    engaged_flying,
    status,
    stream_until_mode_request,
    through_setup,
)

OFFBOARD = status(px4.MAIN_OFFBOARD)
OFFBOARD_ARMED = status(px4.MAIN_OFFBOARD, armed=True)


def commands(msgs):
    return [m for m in as_tuples(msgs) if m[0] == "COMMAND_LONG"]


def requested(arm=True):
    """Streaming, DO_SET_MODE OFFBOARD just sent: (protocol, wall now, vehicle t)."""
    p = through_setup(OffboardProtocol(ProtocolConfig(arm=arm, heartbeat_period_s=100.0)))
    _, now, t = stream_until_mode_request(p)
    return p, now, t


def test_lost_offboard_ack_with_the_mode_changed_is_success():
    """The ACK of DO_SET_MODE OFFBOARD never comes; a HEARTBEAT showing OFFBOARD engages it
    and the ARM goes out at once (as after an ACK and a confirming HEARTBEAT)."""
    p, now, _t = requested()
    assert commands(p.on_heartbeat(OFFBOARD, now + 0.4)) == [cmd(400, 0, 1.0)]
    assert p.engaged and p.phase is Phase.ARMING


def test_lost_arm_ack_with_the_vehicle_armed_is_success():
    """The ARM's ACK is lost; a HEARTBEAT showing armed in OFFBOARD starts the flight, and no
    ARM is resent afterwards."""
    p, now, t = requested()
    p.on_heartbeat(OFFBOARD, now + 0.4)
    p.on_heartbeat(OFFBOARD_ARMED, now + 1.4)
    assert p.phase is Phase.FLYING
    for k in range(1, 400):
        p.on_state(t + k * 0.01, now + 1.4 + k * 0.01)
        assert commands(p.tick(now + 1.4 + k * 0.01)) == []


def test_lost_hold_ack_with_the_vehicle_holding_completes():
    """finish('hold') whose ACK is lost: a HEARTBEAT showing AUTO.LOITER completes the run
    ('holding (AUTO.LOITER)', exit 0) and streaming stops."""
    p, now = engaged_flying()
    p.finish("hold", now)
    p.on_heartbeat(status(px4.MAIN_AUTO, px4.SUB_AUTO_LOITER, armed=True), now + 0.9)
    assert p.exit_reason is ExitReason.COMPLETED and p.exit_detail == "holding (AUTO.LOITER)"
    assert p.streaming is False


def test_lost_land_ack_with_the_vehicle_landing_waits_for_the_disarm():
    """finish('land') whose ACK is lost: a HEARTBEAT showing AUTO.LAND moves on to waiting
    for the disarm; the disarmed HEARTBEAT completes the run."""
    p, now = engaged_flying()
    p.finish("land", now)
    p.on_heartbeat(status(px4.MAIN_AUTO, px4.SUB_AUTO_LAND, armed=True), now + 0.9)
    assert p.phase is Phase.WAIT_DISARM
    p.on_heartbeat(status(px4.MAIN_AUTO, px4.SUB_AUTO_LOITER, armed=False), now + 9.0)
    assert p.exit_reason is ExitReason.COMPLETED and p.exit_detail == "landed and disarmed"


def test_failsafe_hold_confirmed_by_heartbeat_keeps_its_reason():
    """A telemetry-loss failsafe's DO_SET_MODE AUTO.LOITER whose ACK is lost: the HEARTBEAT
    showing the hold ends the run with TELEMETRY_LOST and no 'not accepted' remark."""
    p, now = engaged_flying()
    p.failsafe(ExitReason.TELEMETRY_LOST, "hold", "no telemetry for 0.5 s", now)
    p.on_heartbeat(status(px4.MAIN_AUTO, px4.SUB_AUTO_LOITER, armed=True), now + 0.7)
    assert (p.exit_reason, p.exit_detail) == (ExitReason.TELEMETRY_LOST, "no telemetry for 0.5 s")


def test_retries_wait_on_the_vehicle_clock_not_the_wall_clock():
    """Lockstep: the vehicle's time moves only with the setpoints. 3 s of wall time with the
    vehicle 0.5 s further: no resend (a wall-clock timer would have resent 3 times); the
    vehicle 1.0 s further: the resend goes out, on the same wall second."""
    p, now, t = requested()
    p.on_state(t + 0.5, now + 3.0)
    assert commands(p.tick(now + 3.0)) == []
    p.on_state(t + 1.0, now + 3.0)
    assert commands(p.tick(now + 3.0)) == [cmd(176, 1, 1.0, 6.0, 0.0)]


def test_a_stalled_vehicle_clock_falls_back_to_the_wall_clock():
    """No sample at all after the request (telemetry gone): the resend comes after 4 x 1 s of
    wall time (vehicle_clock_stall_factor), not never."""
    p, now, _t = requested()
    assert commands(p.tick(now + 3.99)) == []
    assert commands(p.tick(now + 4.0)) == [cmd(176, 1, 1.0, 6.0, 0.0)]


def test_offboard_confirmation_needs_heartbeats_showing_the_old_mode():
    """After an ACCEPTED, 5 s of vehicle time with no HEARTBEAT (all lost) is no failure; two
    HEARTBEATs still showing AUTO.LOITER 3 s after the ACK are: COMMAND_FAILED."""
    p, now, t = requested()
    p.on_command_ack(176, 0, now + 0.01)
    for k in range(1, 500):
        p.on_state(t + k * 0.01, now + k * 0.01)
        p.tick(now + k * 0.01)
    assert p.phase is Phase.CONFIRM_OFFBOARD and not p.done
    p.on_heartbeat(LOITER, now + 5.0)
    p.on_heartbeat(LOITER, now + 5.1)
    p.tick(now + 5.1)
    assert p.exit_reason is ExitReason.COMMAND_FAILED
    assert p.exit_detail.startswith("DO_SET_MODE OFFBOARD was accepted but the heartbeat still shows")


def test_after_telemetry_loss_the_hold_request_gives_up_on_the_wall_clock_in_6_s():
    """Telemetry lost (the vehicle's clock stands still) and the autopilot gone: DO_SET_MODE
    hold is sent 3 times on the wall clock (at 0, 1 and 3 s) and the run ends at 6 s with
    TELEMETRY_LOST, not after the stalled-clock rule's 4 x 12 s (a killed SITL kept the daemon
    waiting 48 s). Any other failsafe keeps the vehicle-clock schedule: still pending at 6 s."""
    p, now = engaged_flying()
    out = p.failsafe(ExitReason.TELEMETRY_LOST, "hold", "no telemetry for 0.5 s", now)
    sent = [0.0] if commands(out) else []
    for k in range(1, 700):
        if commands(p.tick(now + k * 0.01)):
            sent.append(round(k * 0.01, 2))
        if p.phase is Phase.DONE:
            break
    assert sent == [0.0, 1.0, 3.0]
    assert p.phase is Phase.DONE and p.exit_reason is ExitReason.TELEMETRY_LOST
    assert round(k * 0.01, 2) == 6.0
    q, now = engaged_flying()
    q.failsafe(ExitReason.LOW_BATTERY, "hold", "battery 10 %", now)
    for k in range(1, 601):
        q.tick(now + k * 0.01)
    assert q.phase is Phase.FAILSAFE
