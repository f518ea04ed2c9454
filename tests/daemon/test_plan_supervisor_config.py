"""Pure parts of the daemon: the take-off plan, the supervisor's decisions, the run config.

Evidence: the quintic's closed forms (s(1/2) = 1/2, peak speed 1.875 d / T, s'' = 0 at the ends),
hand-computed times for the debounces, and exact error messages of the documented contract."""

import math

import pytest

from offboard.daemon.config import run_config_from_dict
from offboard.daemon.plan import FlightPlan, TakeoffSettings, quintic
from offboard.daemon.supervisor import Supervisor, SupervisorConfig
from offboard.errors import ConfigError
from offboard.link.protocol import ExitReason
from tests.daemon.helpers import waypoint_mission


def test_quintic_closed_form():
    """s(0)=0, s(1/2)=1/2, s(1)=1; s'(1/2)=1.875; s''(0)=s''(1)=0."""
    assert quintic(0.0) == (0.0, 0.0, 0.0) and quintic(1.0) == (1.0, 0.0, 0.0)
    s, s1, s2 = quintic(0.5)
    assert (s, s1, s2) == pytest.approx((0.5, 1.875, 0.0))


def test_takeoff_climbs_then_translates():
    """From (5, 0, 0) to a start at (0, 0, 3): a 3 m climb at 1 m/s (T = 5.625 s) then a 5 m
    translation at 2 m/s (T = 4.6875 s); midway through the climb the reference is at 1.5 m going
    up at 1.875 * 3 / 5.625 = 1 m/s."""
    plan = FlightPlan(
        waypoint_mission([(0, 0, 3), (2, 0, 3)]).trajectory, (5.0, 0.0, 0.0), 0.0, 10.0, TakeoffSettings()
    )
    assert plan.takeoff_end_s == pytest.approx(10.0 + 5.625 + 4.6875)
    mid = plan.reference(10.0 + 5.625 / 2)
    assert mid.p_enu_m == pytest.approx((5.0, 0.0, 1.5))
    assert mid.v_enu_m_s == pytest.approx((0.0, 0.0, 1.0))
    assert plan.reference(10.0 + 5.625).p_enu_m == pytest.approx((5.0, 0.0, 3.0))
    assert plan.reference(plan.takeoff_end_s).p_enu_m == pytest.approx((0.0, 0.0, 3.0))
    assert plan.waypoint_index(11.0) == 0


def test_no_takeoff_when_already_at_start():
    """Starting at the mission's start point: no take-off segment, the mission starts at t0."""
    mission = waypoint_mission([(0, 0, 3), (2, 0, 3)])
    plan = FlightPlan(mission.trajectory, (0.0, 0.0, 3.0), 0.0, 4.0)
    assert plan.takeoff_end_s == 4.0
    assert plan.end_s == pytest.approx(4.0 + mission.trajectory.duration_s)


def test_takeoff_turns_heading_during_climb():
    """Heading turns from the current yaw to the mission's start yaw during the climb, the short
    way round: from +170 deg to -170 deg passes +180 deg, at the middle."""
    mission = waypoint_mission([(0, 0, 2), (-2, -0.35, 2)])
    yaw_start = mission.trajectory.sample(0.0).yaw_enu_rad
    yaw0 = yaw_start + math.radians(20.0)
    plan = FlightPlan(mission.trajectory, (0.0, 0.0, 0.0), yaw0, 0.0)
    seg = plan.segments[0]
    mid = plan.reference(seg.duration_s / 2).yaw_enu_rad
    assert math.cos(mid - (yaw_start + math.radians(10.0))) == pytest.approx(1.0)


def test_telemetry_loss_after_half_a_second():
    """Last state at 1.0 s: no failsafe at 1.5 s, TELEMETRY_LOST/hold at 1.51 s."""
    sup = Supervisor(SupervisorConfig())
    sup.heartbeat_received(1.0)
    sup.state_received(1.0)
    assert sup.check_link(1.5, streaming=True) is None
    fs = sup.check_link(1.51, streaming=True)
    assert (fs.reason, fs.action) == (ExitReason.TELEMETRY_LOST, "hold")
    assert fs.detail == "no valid state sample for 0.51 s (limit 0.5 s)"


def test_no_telemetry_failsafe_when_not_streaming():
    """While not streaming (landing, setup) a telemetry gap is not a failsafe."""
    sup = Supervisor(SupervisorConfig())
    sup.heartbeat_received(1.0)
    sup.state_received(1.0)
    assert sup.check_link(2.0, streaming=False) is None


def test_infeasible_needs_to_persist():
    """Infeasible at 10.00 s, feasible at 10.05 s (reset); infeasible again from 10.06 s: nothing
    at 10.15 s, INFEASIBLE/hold at 10.17 s (more than 0.1 s persisted)."""
    sup = Supervisor(SupervisorConfig(infeasible_hold_s=0.1))
    assert sup.check_control(10.0, True, None) is None
    assert sup.check_control(10.05, False, None) is None
    assert sup.check_control(10.06, True, None) is None
    assert sup.check_control(10.15, True, None) is None
    fs = sup.check_control(10.17, True, None)
    assert fs.reason is ExitReason.INFEASIBLE and fs.action == "hold"


def test_battery_debounce_and_action():
    """Below 20 % from 5.0 s: nothing at 6.9 s, the configured action ('return') at 7.0 s; an
    unknown reading (-1) is ignored."""
    sup = Supervisor(SupervisorConfig(battery_action="return"))
    assert sup.battery(-1, 4.0, True) is None
    assert sup.battery(15, 5.0, True) is None
    assert sup.battery(15, 6.9, True) is None
    fs = sup.battery(15, 7.0, True)
    assert (fs.reason, fs.action, fs.detail) == (
        ExitReason.LOW_BATTERY,
        "return",
        "battery at 15 % (below 20 %)",
    )


def test_supervisor_config_errors():
    """Bad failsafe settings name the field and the fix."""
    with pytest.raises(ConfigError) as info:
        SupervisorConfig(battery_action="explode")
    assert str(info.value) == ("battery_action: 'explode' is not known (use one of hold, land, return, none)")


def test_run_config_tables():
    """[failsafe], [takeoff] and [controller] tables are read into their dataclasses."""
    cfg = run_config_from_dict(
        {
            "failsafe": {"battery_min_percent": 30.0},
            "takeoff": {"climb_speed_m_s": 0.5},
            "controller": {"preset": "default", "position": {"h_s": 0.6}},
        }
    )
    assert cfg.failsafe.battery_min_percent == 30.0
    assert cfg.takeoff.climb_speed_m_s == 0.5
    assert cfg.controller.position.h_s == 0.6


def test_run_config_accepts_a_control_only_file():
    """A file with top-level preset/[position] (the control core's format) is the controller."""
    cfg = run_config_from_dict({"preset": "paper"})
    assert cfg.controller.position.h_s == 0.1


def test_run_config_unknown_key():
    """An unknown top-level key is named with the known ones."""
    with pytest.raises(ConfigError) as info:
        run_config_from_dict({"failsafes": {}}, "c.toml")
    assert str(info.value) == (
        "c.toml: failsafes: unknown key (known keys: controller, "
        "failsafe, takeoff, preset, position, attitude)"
    )


def test_run_config_nested_error_names_the_dotted_key():
    """A bad value inside [takeoff] names c.toml: takeoff.<field>."""
    with pytest.raises(ConfigError) as info:
        run_config_from_dict({"takeoff": {"climb_speed_m_s": -1.0}}, "c.toml")
    assert str(info.value) == (
        "c.toml: takeoff.climb_speed_m_s: -1.0 is not a positive number (give a value > 0)"
    )
