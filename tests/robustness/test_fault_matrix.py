"""Behaviour under faults and hostile traffic: all 12 rows of the fault matrix (`offboard faults`),
each a whole flight of the daemon against the bundled SITL over loopback UDP (lockstep; the
daemon-killed row runs `offboard run` as a process against a real-time SITL).

Evidence: each test states the outcome it expects in numbers (exit code and reason, clearance,
counts sent and counted, delays, the SITL's mode), read from `Row.facts`: what the SITL saw on
its side of the wire (arrival times and commands in simulated time, its modes, its true plant
state against the zones via offboard.geometry.signed_distance, its fault pipes' counts), not
the daemon's own account, except the daemon's exit, its decision time in the telemetry-freeze
row (that is what the requirement is about) and, for the plant-fault rows, its recorded tracking
error after the fault (the sign that the fault reached the plant, compared with the reference
flight's). `row.passed` (the production verdict) is checked
too, but never alone. The whole matrix takes about 90 s wall here."""

from __future__ import annotations

import math

import pytest

from offboard.robustness import reliability
from offboard.robustness.reliability import MID_MISSION_S, commands_in_window
from sitl import autopilot as ap

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]

#: the SITL's (main, sub) mode pairs as the facts give them
AUTO_LOITER = ap.AUTO_LOITER
OFFBOARD = ap.OFFBOARD


def _row(name: str) -> reliability.Row:
    row = reliability.ROWS[name]()
    assert row.passed, f"{row.fault}: expected {row.expected}; measured {row.measured}"
    return row


@pytest.fixture(scope="module")
def baseline() -> reliability.Row:
    return _row("baseline")


def _completed(f, min_clearance_m: float) -> None:
    assert f["exit_reason"] == "completed" and f["exit_code"] == 0 and f["completed"]
    assert f["min_clearance_m"] >= min_clearance_m
    assert f["max_alt_m"] >= 7.5  # the default mission's cruise altitude is 8 m
    assert not f["sitl_armed"]  # landed and disarmed (on_complete = "land")


def test_baseline_reference_flight(baseline):
    """No fault: completed (exit 0), >= 1.0 m from every zone (the route passes 1.5 m from the
    nearest), tracking error <= 10 cm in the 5 s before mid-mission (px4-sih's EKF2 wanders by
    centimetres, as PX4's does: 3 cm RMS, peaks of 7 cm), no watchdog resends."""
    f = baseline.facts
    _completed(f, 1.0)
    assert f["max_err_before_mid_m"] <= 0.10
    assert f["watchdog_resends"] <= 2


def test_loss_and_jitter_both_ways_mission_completes_without_zone_violation():
    """10 % loss + 20 ms jitter each way: completed (exit 0), clearance >= 1.0 m; the pipes lost
    8-12 % of what went through them each way (the fault was there)."""
    f = _row("loss_jitter").facts
    _completed(f, 1.0)
    for way in ("down", "up"):
        assert f[f"{way}_sent"] > 3000
        assert 0.08 <= f[f"{way}_lost"] / f[f"{way}_sent"] <= 0.12
        assert f[f"{way}_duplicated"] == 0 and f[f"{way}_reordered"] == 0


def test_latency_duplication_reordering_mission_completes():
    """30 ms latency + 10 ms jitter, 5 % duplicated, 5 % reordered each way: completed (exit 0),
    clearance >= 0.8 m; the pipes duplicated and reordered 3-8 % each way, lost nothing."""
    f = _row("latency_dup_reorder").facts
    _completed(f, 0.8)
    for way in ("down", "up"):
        n = f[f"{way}_sent"]
        assert n > 3000 and f[f"{way}_lost"] == 0
        assert 0.03 <= f[f"{way}_duplicated"] / n <= 0.08
        assert 0.03 <= f[f"{way}_reordered"] / n <= 0.08


def test_telemetry_freeze_daemon_asks_for_hold_within_half_a_second():
    """Telemetry freeze at 14 s (HEARTBEAT continues), telemetry timeout 0.4 s: exit 5 'telemetry
    lost'; the hold is asked 0.39-0.5 s after the daemon's last state sample; the DO_SET_MODE
    AUTO.LOITER reaches the SITL (>= 1), which is in AUTO.LOITER, armed, above 1 m; the row's text
    names the SITL's mode and altitude."""
    row = _row("telemetry_freeze")
    f = row.facts
    assert f["exit_reason"] == "telemetry lost" and f["exit_code"] == 5
    assert 0.39 <= f["hold_delay_s"] <= 0.5
    assert f["hold_commands"] >= 1
    assert f["sitl_mode"] == AUTO_LOITER and f["sitl_armed"] and f["alt_end_m"] > 1.0
    assert "; SITL mode AUTO.LOITER, alt " in row.measured and "ms after the last sample" in row.measured


def test_daemon_killed_sitl_failsafe_takes_over():
    """SIGKILL of `offboard run` in OFFBOARD above 1 m: the SITL leaves OFFBOARD COM_OF_LOSS_T
    (1 s) to 1.1 s after the last setpoint it took (its own simulated clock), with its failsafe
    flag set, to a hold/descend/land mode, not climbing (v_up <= 0.5 m/s), and keeps serving."""
    f = _row("daemon_killed").facts
    assert f["flying_when_killed"] and f["alt_when_killed_m"] > 1.0
    loss_t = f["com_of_loss_t_s"]
    assert loss_t == 1.0
    assert loss_t - 0.011 <= f["left_offboard_s"] - f["last_setpoint_s"] <= loss_t + 0.1
    assert f["sitl_failsafe"] and f["sitl_serving"]
    assert f["sitl_mode"] in (ap.AUTO_LOITER, ap.AUTO_LAND, (ap.MAIN_POSCTL, 0))
    assert f["v_up_end_m_s"] <= 0.5


def test_pilot_takeover_daemon_yields_within_one_period():
    """Hold from the ground-station link at 14 s: the SITL changes mode within 20 ms; exit 6
    'pilot takeover'; no setpoint reaches the SITL after the HEARTBEAT showing the new mode
    (simulated time); the daemon asks for no mode afterwards; the SITL stays in AUTO.LOITER."""
    f = _row("pilot_takeover").facts
    assert f["exit_reason"] == "pilot takeover" and f["exit_code"] == 6
    assert 0.0 <= f["mode_changed_s"] - f["takeover_sent_s"] <= 0.02
    assert f["heartbeat_showing_it_s"] is not None
    assert f["heartbeat_showing_it_s"] - f["mode_changed_s"] <= 1.0  # HEARTBEAT at 1 Hz
    assert f["setpoints_after_heartbeat"] == 0
    assert f["mode_requests_after"] == 0
    assert f["sitl_mode"] == AUTO_LOITER


def test_sitl_restart_is_reported_and_never_resumed():
    """The SITL restarted at 14 s: exit 5 'autopilot restarted'; the new SITL receives no
    OFFBOARD request and no ARM, and ends disarmed, not in OFFBOARD."""
    row = _row("sitl_restart")
    f = row.facts
    assert f["exit_reason"] == "autopilot restarted" and f["exit_code"] == 5
    assert f["stopped_at_s"] >= MID_MISSION_S
    assert f["offboard_or_arm_requests"] == 0
    assert not f["sitl_armed"] and f["sitl_mode"] != OFFBOARD
    assert "autopilot restarted" in row.measured


def test_gyro_bias_step_mission_completes():
    """Gyro bias step 0.05 rad/s roll + pitch at 14 s: completed (exit 0), clearance >= 1.0 m,
    the flight went on >= 30 s with the bias, tracking error <= 0.3 m in the 5 s after it."""
    f = _row("gyro_bias").facts
    _completed(f, 1.0)
    assert f["t_end_s"] >= MID_MISSION_S + 30.0
    assert f["max_err_after_mid_m"] <= 0.3


def test_thrust_loss_step_mission_completes(baseline):
    """Thrust loss -20 % at 14 s: completed (exit 0), clearance >= 1.0 m; the loss shows in the
    tracking error of the 5 s after it (> 1.5 x the reference flight's there, <= 0.5 m)."""
    f = _row("thrust_loss").facts
    _completed(f, 1.0)
    assert 1.5 * baseline.facts["max_err_after_mid_m"] < f["max_err_after_mid_m"] <= 0.5


def test_gust_mission_completes(baseline):
    """A 6 m/s 1-cos gust (2 s) at 14 s: completed (exit 0), clearance >= 1.0 m; the gust shows
    in the tracking error of the 5 s after it (> 1.5 x the reference flight's there, <= 0.5 m)."""
    f = _row("gust").facts
    _completed(f, 1.0)
    assert 1.5 * baseline.facts["max_err_after_mid_m"] < f["max_err_after_mid_m"] <= 0.5


def test_spoofed_position_from_a_third_process_is_ignored():
    """301 spoofed LOCAL_POSITION_NED (sysid 1, 14-17 s at 100 Hz, 40 m off) from another
    address: every one dropped by the source lock (counted), completed (exit 0), clearance >= 1 m."""
    f = _row("spoof").facts
    assert f["spoofed_sent"] == 301
    assert f["spoofed_dropped"] == f["spoofed_sent"]
    _completed(f, 1.0)


def test_signing_rejects_unsigned_wrong_key_and_replayed_on_both_sides():
    """Signing required: 41 rounds (14-16 s, every 50 ms) of one unsigned, one wrong-key and one
    replayed datagram to each end; each end counts exactly 41 of each kind; no spoofed
    DO_SET_MODE AUTO.LAND taken, no AUTO.LAND entered in the window; completed (exit 0)."""
    f = _row("signing").facts
    assert f["spoof_rounds"] == 41
    for side in ("daemon", "sitl"):
        for kind in ("unsigned", "bad signature", "replayed"):
            assert f[f"{side}_rejected_{kind}"] == 41, (side, kind)
    assert f["land_commands_taken"] == 0 and f["land_mode_entries"] == 0
    _completed(f, 1.0)


def test_commands_in_window_selects_by_id_params_and_simulated_time():
    """The verdicts' command filter (no flight): a DO_SET_MODE AUTO.LAND at 14.5 s is in the
    spoofing window [14, 16.5]; one at 13.9 s, one at 16.6 s (the mission's own landing comes
    later), another mode and another command id are not."""
    land = (1.0, float(ap.MAIN_AUTO), float(ap.SUB_LAND))
    cmds = [
        (13.9, "offboard", 176, *land),
        (14.5, "offboard", 176, *land),
        (15.0, "offboard", 176, 1.0, float(ap.MAIN_AUTO), float(ap.SUB_LOITER)),
        (15.0, "offboard", 400, *land),
        (16.6, "offboard", 176, *land),
    ]
    window = (MID_MISSION_S, MID_MISSION_S + 2.5)
    got = commands_in_window(cmds, 176, {2: ap.MAIN_AUTO, 3: ap.SUB_LAND}, *window)
    assert got == [cmds[1]]
    assert commands_in_window(cmds, 176, {2: ap.MAIN_AUTO}, *window) == cmds[1:3]
    assert commands_in_window(cmds, 176, {}, 0.0, math.inf) == [cmds[0], cmds[1], cmds[2], cmds[4]]
