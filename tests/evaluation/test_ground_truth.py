"""The SIH ground truth beside PX4's estimate (offboard.evaluation.ground_truth): the listener's
protocol against scripted messages, the projection against the sphere's arc length, the clock
alignment and the truth metrics against synthetic flights with known answers."""

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from offboard.evaluation.ground_truth import (
    TruthLog,
    TruthSamples,
    boot_time_fit,
    truth_local_enu,
    truth_metrics,
    truth_trace,
)
from offboard.geometry import SphereZone

LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0


def _msg(m, sysid=1):
    m._header = mavlink2.MAVLink_header(m.id, srcSystem=sysid, srcComponent=1)  # as decoded
    return m


def _heartbeat(sysid=1):
    return _msg(mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 4, 3), sysid)


def _ack(command, result=0):
    return _msg(mavlink2.MAVLink_command_ack_message(command, result))


def test_projection_north_is_the_arc_length_on_the_sphere():
    """0.001 deg of latitude north of the origin is R * pi / 180 * 0.001 = 111.195 m north (PX4's
    sphere, R = 6,371,000 m), and 0.5 m above it is +0.5 m up (ENU)."""
    rows = np.array([[0.0, LAT0 + 0.001, LON0, ALT0 + 0.5]])
    p = truth_local_enu(rows, (LAT0, LON0, ALT0))
    assert p[0, 1] == pytest.approx(6371000.0 * math.pi / 180.0 * 0.001, abs=1e-3)
    assert p[0, 0] == pytest.approx(0.0, abs=1e-6)
    assert p[0, 2] == pytest.approx(0.5)


def test_boot_time_fit_recovers_a_drifting_clock():
    """PX4's clock 2 % slow of the arrival clock with an offset: the fitted line is exact."""
    arrival = np.linspace(0.0, 90.0, 500)
    boot = 15.0 + 0.98 * arrival
    lpn = np.column_stack([arrival, boot, np.zeros((500, 6))])
    slope, icpt = boot_time_fit(lpn)
    assert (slope, icpt) == (pytest.approx(0.98), pytest.approx(15.0))


def _flight(est_offset_ned, wobble_m=0.0):
    """Synthetic samples: the truth flies east at 1 m/s from t = 10 s, the estimate is the truth
    plus a constant NED offset plus an optional north wobble; arrival = boot - 15 s."""
    t = np.arange(0.0, 30.0, 0.02)
    east = np.where(t > 10.0, t - 10.0, 0.0)
    ve = np.where(t > 10.0, 1.0, 0.0)
    lat = np.full_like(t, LAT0)
    lon = LON0 + np.degrees(east / (6371000.0 * math.cos(math.radians(LAT0))))
    truth = [
        [ti - 15.0, la, lo, ALT0 + 5.0, 0.0, v, 0.0, 1.0, 0.0, 0.0, 0.0]
        for ti, la, lo, v in zip(t, lat, lon, ve)
    ]
    wob = wobble_m * np.sin(2.0 * math.pi * 0.5 * t)
    lpn = [
        [ti - 15.0, ti, est_offset_ned[0] + w, e + est_offset_ned[1], -5.0 + est_offset_ned[2], 0.0, v, 0.0]
        for ti, e, v, w in zip(t, east, ve, wob)
    ]
    return TruthSamples(lpn=lpn, truth=truth, origin=(LAT0, LON0, ALT0)), t, east


def test_the_estimate_offset_at_rest_is_removed_and_the_rest_is_error():
    """The estimate 0.3 m north, 0.2 m east of the truth at rest: after the offset is removed, a
    reference on the estimate's track gives a truth RMSE of the north wobble alone (0.1 m peak:
    RMS 0.1 / sqrt 2), and the estimate-vs-truth RMS is that wobble too."""
    samples, t, east = _flight((0.3, 0.2, 0.0), wobble_m=0.1)
    tr = truth_trace(samples, t_takeoff_s=10.0)
    assert tr is not None
    np.testing.assert_allclose(tr.estimate_offset_enu_m, [0.2, 0.3, 0.0], atol=1e-3)
    sel = t >= 10.0
    ref = np.column_stack([east[sel] + 0.2, np.full(sel.sum(), 0.3), np.full(sel.sum(), 5.0)])
    est = ref + np.column_stack(
        [np.zeros(sel.sum()), 0.1 * np.sin(2 * math.pi * 0.5 * t[sel]), np.zeros(sel.sum())]
    )
    m = truth_metrics(tr, t[sel], ref, est, (SphereZone((100.0, 0.0, 5.0), 10.0, "far"),))
    assert m["rmse_truth_m"] == pytest.approx(0.0, abs=2e-3)
    assert m["estimate_error_rms_truth_m"] == pytest.approx(0.1 / math.sqrt(2.0), rel=0.02)
    assert m["min_clearance_truth_m"] == pytest.approx(100.0 - 20.2 - 10.0, abs=0.05)


def test_no_truth_gives_null_truth_keys():
    """Without truth samples every *_truth_m key is None (the report says so, not 0)."""
    m = truth_metrics(truth_trace(TruthSamples()), np.arange(3.0), np.zeros((3, 3)), np.zeros((3, 3)), ())
    assert m and all(v is None for v in m.values())


def test_truth_log_asks_once_heard_and_stops_when_acknowledged():
    """Before PX4 is heard only the GCS heartbeat goes out; then SET_MESSAGE_INTERVAL for the
    truth (115) and the estimate (32) and REQUEST_MESSAGE for GPS_GLOBAL_ORIGIN (49); each is
    repeated every 0.5 s until acknowledged (or answered), at most 5 times."""
    log = TruthLog(target_system=1)
    first = log.tick(0.0)
    assert [m.get_type() for m in first] == ["HEARTBEAT"]
    log.on_message(_heartbeat(), 0.1)
    out = log.tick(0.2)
    cmds = sorted((int(m.command), int(m.param1)) for m in out if m.get_type() == "COMMAND_LONG")
    assert cmds == [(511, 32), (511, 115), (512, 49)]
    assert log.tick(0.3) == []  # not due again yet
    log.on_message(_ack(511), 0.4)
    log.on_message(_ack(511), 0.41)
    log.on_message(
        _msg(mavlink2.MAVLink_gps_global_origin_message(int(LAT0 * 1e7), int(LON0 * 1e7), int(ALT0 * 1e3))),
        0.45,
    )
    assert [m for m in log.tick(0.8) if m.get_type() == "COMMAND_LONG"] == []
    assert log.samples.origin == pytest.approx((LAT0, LON0, ALT0), abs=1e-7)


def test_truth_log_gives_up_after_five_tries_and_ignores_other_systems():
    """Unanswered commands stop after 5 sends each; a second vehicle's truth is not recorded."""
    log = TruthLog(target_system=1)
    log.on_message(_heartbeat(), 0.0)
    sent = [m for k in range(40) for m in log.tick(0.5 * k) if m.get_type() == "COMMAND_LONG"]
    assert len(sent) == 15
    other = _msg(
        mavlink2.MAVLink_hil_state_quaternion_message(
            0, [1, 0, 0, 0], 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        sysid=2,
    )
    log.on_message(other, 1.0)
    assert log.samples.truth == []
