"""Behaviour under faults and hostile traffic: rows of the fault matrix (`offboard faults`), each
a whole flight of the daemon against the bundled SITL over loopback UDP (lockstep).

Evidence: verdicts come from the SITL's side of the wire (what it received and when, in
simulated time; its modes; its true plant state against the zones via
offboard.geometry.signed_distance), i.e. from an independent PX4 emulation, not from the
daemon's own account; the telemetry-freeze delay is the daemon's decision time on its own clock
(that is what the requirement is about)."""

from __future__ import annotations

import pytest

from offboard.robustness import reliability

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(180)]


def _check(row):
    assert row.passed, f"{row.fault}: expected {row.expected}; measured {row.measured}"


def test_loss_and_jitter_both_ways_mission_completes_without_zone_violation():
    """10 % loss + 20 ms jitter each way: the default mission completes, clearance > 0."""
    _check(reliability.row_loss_jitter())


def test_telemetry_freeze_daemon_asks_for_hold_within_half_a_second():
    """Telemetry freeze (HEARTBEAT continues): DO_SET_MODE AUTO.LOITER reaches the SITL, asked
    <= 0.5 s after the daemon's last state sample; the vehicle holds in the air."""
    _check(reliability.row_telemetry_freeze())


def test_daemon_killed_sitl_failsafe_takes_over():
    """SIGKILL of `offboard run` mid-flight: the SITL leaves OFFBOARD after COM_OF_LOSS_T and
    keeps serving."""
    _check(reliability.row_daemon_killed())


def test_pilot_takeover_daemon_yields_within_one_period():
    """Hold from the ground-station link: no setpoint reaches the SITL more than one control
    period after the HEARTBEAT showing the new mode; the daemon never asks for a mode again."""
    _check(reliability.row_pilot_takeover())


def test_sitl_restart_is_reported_and_never_resumed():
    """The SITL restarted mid-mission: the daemon exits 'autopilot restarted' and sends the new
    SITL no OFFBOARD request and no ARM."""
    row = reliability.row_sitl_restart()
    _check(row)
    assert "autopilot restarted" in row.measured


def test_spoofed_position_from_a_third_process_is_ignored():
    """Spoofed LOCAL_POSITION_NED claiming system 1 from another address: dropped by the source
    lock (counted), the mission completes."""
    _check(reliability.row_spoof_no_signing())


def test_signing_rejects_unsigned_wrong_key_and_replayed_on_both_sides():
    """Signing required: unsigned, wrong-key and replayed LOCAL_POSITION_NED and DO_SET_MODE
    from a third process are rejected and counted by both ends; no spoofed mode change."""
    _check(reliability.row_signing_attacks())
