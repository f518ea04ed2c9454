"""The emulated PX4 as a pure state machine (`sitl.autopilot.Simulation`, no sockets): rules
from docs/PX4-WIRE-FACTS.md (the recorded PX4 is the evidence) and the inner-loop choices."""

from __future__ import annotations

import math

import pytest

from offboard.frames import euler_zyx_to_quat, q_ned_frd_from_q_enu_flu
from sitl import autopilot as ap
from sitl.autopilot import SimConfig, Simulation
from sitl.bench import derivative_effect
from sitl.sensors import NO_NOISE

LEVEL = (1.0, 0.0, 0.0, 0.0)


def flying_offboard(**cfg) -> Simulation:
    """Armed in OFFBOARD, climbed to ~2 m on a 50 Hz stream (rigid plant: fast)."""
    cfg.setdefault("dynamics", "rigid")
    cfg.setdefault("boot_s", 0.0)
    sim = Simulation(SimConfig(**cfg))
    sim.set_mode(1, 6, 0)
    for k in range(150):
        if k % 2 == 0:
            sim.setpoint(LEVEL, 0.6 if k > 20 else 0.1, 7, None)
        if k == 20:
            assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
        sim.advance(0.01)
    return sim


def test_arming_refused_during_boot():
    """Boot: arming before the preflight checks pass (boot_s) is TEMPORARILY_REJECTED."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=3.0))
    sim.advance(1.0)
    assert sim.arm_disarm(True, False) == ap.RESULT_TEMPORARILY_REJECTED
    assert sim.statustexts == [(2, "Arming denied: Resolve system health failures first")]
    sim.advance(2.1)
    assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED


def test_switch_to_offboard_in_flight_needs_stream():
    """Armed in Hold without a stream, OFFBOARD is TEMPORARILY_REJECTED with PX4's text;
    after streaming it is accepted."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=0.0))
    sim.arm_disarm(True, False)
    sim.statustexts.clear()
    assert sim.set_mode(1 | 128, 6, 0) == ap.RESULT_TEMPORARILY_REJECTED
    assert sim.statustexts == [(2, "Switching to Offboard is currently not available")]
    sim.setpoint(LEVEL, 0.5, 7, None)
    assert sim.set_mode(1 | 128, 6, 0) == ap.RESULT_ACCEPTED
    assert sim.mode == ap.OFFBOARD


@pytest.mark.parametrize("action,mode", [(0, ap.POSCTL), (4, ap.AUTO_LAND), (5, ap.AUTO_LOITER)])
def test_offboard_loss_action_parameter(action, mode):
    """COM_OBL_RC_ACT selects the failsafe mode (0 Position, 4 Land, 5 Hold) after COM_OF_LOSS_T."""
    sim = flying_offboard(params={"COM_OBL_RC_ACT": action})
    t_last = sim.last_setpoint.t_s
    while sim.mode == ap.OFFBOARD and sim.t_s < t_last + 2.0:
        sim.advance(0.01)
    assert sim.mode == mode and sim.failsafe
    assert sim.t_s - t_last == pytest.approx(1.0, abs=0.011)
    assert (2, "Failsafe activated") in sim.statustexts


def test_offboard_loss_timeout_parameter():
    """COM_OF_LOSS_T = 0.5 s: the failsafe comes 0.5 s after the last setpoint."""
    sim = flying_offboard(params={"COM_OF_LOSS_T": 0.5})
    t_last = sim.last_setpoint.t_s
    while sim.mode == ap.OFFBOARD:
        sim.advance(0.01)
    assert sim.t_s - t_last == pytest.approx(0.5, abs=0.011)


def test_force_disarm_in_air_accepted():
    """Disarm with param2 = 21196 (force) is accepted in the air; the motors stop and the
    vehicle is in free fall (analytic: v_z drops by g t)."""
    sim = flying_offboard()
    assert sim.arm_disarm(False, True) == ap.RESULT_ACCEPTED
    assert not sim.armed
    vz0 = sim.state.v_enu_m_s[2]
    sim.advance(0.3)
    assert sim.state.v_enu_m_s[2] == pytest.approx(vz0 - 9.80665 * 0.3, abs=1e-6)


def test_takeoff_then_hold_at_takeoff_altitude():
    """AUTO.TAKEOFF climbs to MIS_TAKEOFF_ALT (2.5 m) and switches to AUTO.LOITER (Hold)."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=0.0))
    sim.arm_disarm(True, False)
    assert sim.takeoff(float("nan"), 488.0) == ap.RESULT_ACCEPTED
    sim.advance(10.0)
    assert sim.mode == ap.AUTO_LOITER
    assert sim.state.p_enu_m[2] == pytest.approx(2.5, abs=0.1)


def test_mode_encoding_of_every_supported_mode():
    """HEARTBEAT custom_mode = main << 16 | sub << 24 and base_mode bits for each mode (disarmed)."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=0.0))
    sim.setpoint(LEVEL, 0.1, 7, None)
    expect = {
        (3, 0): (0x00030000, 81),
        (4, 3): (0x03040000, 29),
        (4, 2): (0x02040000, 29),
        (4, 6): (0x06040000, 29),
        (6, 0): (0x00060000, 17),
        (1, 0): (0x00010000, 81),
        (2, 0): (0x00020000, 81),
    }
    for (main, sub), (custom, base) in expect.items():
        assert sim.set_mode(1, main, sub) == ap.RESULT_ACCEPTED
        assert (sim.custom_mode(), sim.base_mode()) == (custom, base)


def test_unsupported_mode_denied():
    """AUTO.MISSION (no mission in the SITL) is DENIED with PX4's 'not available' text."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=0.0))
    assert sim.set_mode(1, 4, 4) == ap.RESULT_DENIED
    assert sim.statustexts == [(2, "Switching to Mission is currently not available")]


def test_type_mask_rate_mode_and_nothing_mode():
    """type_mask: ATTITUDE_IGNORE with rates -> body-rate control (FRD rates turned to FLU);
    attitude and all rates ignored -> the setpoint is ignored."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=0.0))
    assert sim.setpoint(LEVEL, 0.5, ap.TM_ATTITUDE_IGNORE, (0.1, 0.2, 0.3)) is None
    assert sim.last_setpoint.q_enu_flu is None and sim.last_setpoint.rates_flu_rad_s == (0.1, -0.2, -0.3)
    why = sim.setpoint(LEVEL, 0.5, ap.TM_ATTITUDE_IGNORE | ap.TM_ALL_RATES_IGNORE, None)
    assert why == "nothing to control (attitude and rates ignored)"


def test_rate_mode_tracks_body_rate():
    """Rate setpoints (attitude ignored) are flown by the PX4 rate loop: yaw rate 0.5 rad/s NED
    (clockwise) is reached within 5 % after 2 s."""
    sim = flying_offboard(gyro=NO_NOISE, disturbances=False)
    for _ in range(200):
        sim.setpoint(LEVEL, 0.5, ap.TM_ATTITUDE_IGNORE, (0.0, 0.0, 0.5))
        sim.advance(0.01)
    assert -sim.state.omega_flu_rad_s[2] == pytest.approx(0.5, rel=0.05)


def test_finite_difference_derivatives_cut_tracking_error():
    """Setpoint derivatives (measured, not assumed): finite differences of the received stream,
    extrapolated across the hold, cut the RMS attitude error of the predictive law at least
    10x against zero derivatives (measured 47x at 100 Hz setpoints)."""
    e = derivative_effect(100.0, seconds=6.0)
    assert e["fd"] * 10.0 < e["zero"]


def test_predictive_and_px4_inner_loops_both_hold_attitude():
    """Both inner loops track a 10 deg roll setpoint to within 1 deg after 1.5 s (rigid, no noise)."""
    q = q_ned_frd_from_q_enu_flu(euler_zyx_to_quat(math.radians(10.0), 0.0, math.pi / 2))
    for ctl in ("predictive", "px4"):
        sim = flying_offboard(attitude_controller=ctl, gyro=NO_NOISE, disturbances=False)
        for _ in range(150):
            sim.setpoint(q, 0.55, 7, None)
            sim.advance(0.01)
        assert math.degrees(sim.state.euler_rad[0]) == pytest.approx(10.0, abs=1.0), ctl


def test_wind_drag_matches_first_order_solution():
    """Wind (2 m/s east, linear drag c = 0.25 N s/m) on a level hovering vehicle: analytic
    v_east(t) = w (1 - exp(-c t / m)) after 1 s (attitude held level by the inner loop)."""
    from sitl.disturbances import WindParams

    sim = flying_offboard(gyro=NO_NOISE, disturbances=False, wind=WindParams(mean_enu_m_s=(2.0, 0.0, 0.0)))
    # flying_offboard ran 1.5 s in the wind already: measure from here on the current velocity
    v0 = sim.state.v_enu_m_s[0]
    for _ in range(100):
        sim.setpoint(LEVEL, 0.5, 7, None)
        sim.advance(0.01)
    k = 0.25 / 1.5
    expected = 2.0 - (2.0 - v0) * math.exp(-k * 1.0)
    assert sim.state.v_enu_m_s[0] == pytest.approx(expected, rel=0.03)


def test_type_mask_throttle_ignore_keeps_previous_thrust():
    """type_mask THROTTLE_IGNORE (64): the thrust field is ignored and the last thrust kept."""
    sim = Simulation(SimConfig(dynamics="rigid", boot_s=0.0))
    sim.setpoint(LEVEL, 0.42, 7, None)
    sim.setpoint(LEVEL, 0.9, 7 | ap.TM_THROTTLE_IGNORE, None)
    assert sim.last_setpoint.thrust_norm == 0.42


def test_forced_disarm_in_air_ends_on_ground():
    """After a forced disarm in the air the vehicle falls and the landed state ends ON_GROUND."""
    sim = flying_offboard()
    sim.arm_disarm(False, True)
    sim.advance(3.0)
    assert sim.state.on_ground and sim.landed_state == ap.LANDED_ON_GROUND


def test_hold_failsafe_then_land_reverts_to_user_mode():
    """COM_OBL_RC_ACT = 5 (Hold) failsafe, then a user AUTO.LAND: after 'Disarmed by landing'
    the mode is the last user-selected one (OFFBOARD), as recorded."""
    sim = flying_offboard(params={"COM_OBL_RC_ACT": 5})
    sim.advance(1.5)
    assert sim.mode == ap.AUTO_LOITER
    sim.land()
    for _ in range(60):
        sim.advance(0.5)
        if not sim.armed:
            break
    assert not sim.armed and sim.mode == ap.OFFBOARD
    assert [t for _, t in sim.statustexts][-2:] == ["Landing detected", "Disarmed by landing"]


class _Overdriven(Simulation):
    """An inner law gone wrong: it asks 2.5x the paper airframe's 0.2 N m torque box on every
    axis and 3x full thrust, whatever the setpoint."""

    def _attitude_control(self, s, om, dt):
        return (0.5, -0.5, 0.5)

    def _outer_step(self, dt):
        super()._outer_step(dt)
        self._thrust_sp = 3.0


def test_plant_clamps_torque_and_thrust_to_the_airframe_and_counts_it():
    """Plant-side evidence, not the law's word: the paper airframe (m 1.5 kg, hover 0.5: thrust
    max 2 m g = 29.42 N; box 0.2 N m; Jz 0.055 kg m^2; no damping, disturbances off) applies at
    most its limits. 0.3 s armed at 300 Hz = 90 steps: every step clamped on each axis and in
    thrust; the applied torque is (0.2, -0.2, 0.2) N m, and the plant's own yaw rate is
    tau t / Jz = 0.2 * 0.3 / 0.055 = 1.0909 rad/s (Jx = Jy: no gyroscopic term on z), not the
    2.727 rad/s the asked 0.5 N m would give."""
    sim = _Overdriven(SimConfig(dynamics="rigid", boot_s=0.0, disturbances=False, gyro=NO_NOISE))
    applied = []
    sim.after_inner_step = lambda s: applied.append((s.torque_applied_flu_nm, s.thrust_applied_n))
    assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
    sim.advance(0.3)
    assert len(applied) == 90
    assert sim.saturation.torque_clamped_steps == [90, 90, 90]
    assert sim.saturation.thrust_clamped_steps == 90
    assert all(tau == (0.2, -0.2, 0.2) for tau, _ in applied)
    assert all(f == pytest.approx(2.0 * 1.5 * 9.80665) for _, f in applied)
    assert sim.state.omega_flu_rad_s[2] == pytest.approx(0.2 * 0.3 / 0.055, rel=1e-9)


def test_plant_counts_no_saturation_when_the_law_stays_inside_the_box():
    """A normal offboard climb and hover (the predictive law's own box is the airframe's): no
    step clamped, and the applied torque equals the commanded one."""
    sim = flying_offboard(gyro=NO_NOISE)
    assert sim.saturation.torque_clamped_steps == [0, 0, 0]
    assert sim.saturation.thrust_clamped_steps == 0
    assert sim.torque_applied_flu_nm == sim.torque_cmd
