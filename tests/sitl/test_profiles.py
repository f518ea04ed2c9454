"""Plant profiles (sitl.profiles): the paper profile is today's plant, px4-sih is PX4's SIH."""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest

from offboard.errors import ConfigError
from offboard.frames import GRAVITY_M_S2, euler_zyx_to_quat, q_ned_frd_from_q_enu_flu
from sitl import autopilot as ap
from sitl.profiles import DEFAULT_PROFILE, PROFILES, PX4_SIH_MODEL, sim_config
from sitl.sensors import NO_NOISE

RECORD = Path(__file__).parent / "data" / "px4-sih-response.json"


def _armed_offboard(profile: str, dynamics: str, z_m: float = 50.0, **over) -> ap.Simulation:
    # the physics alone: SIH's gyro noise (the rate loop's jitter) would perturb the analytic
    # steady states these tests check, and the setpoint delay would fly 12 ms without a
    # setpoint after this instant arming (PX4 has been streamed to long before it arms)
    over.setdefault("gyro", NO_NOISE)
    over.setdefault("setpoint_delay_s", 0.0)
    sim = ap.Simulation(sim_config(profile, dynamics=dynamics, boot_s=0.0, **over))
    sim.setpoint((1.0, 0.0, 0.0, 0.0), 0.5, 7, None)
    assert sim.set_mode(ap.BASE_CUSTOM, ap.MAIN_OFFBOARD, 0) == ap.RESULT_ACCEPTED
    sim.set_plant_state((0.0, 0.0, z_m), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
    return sim


def _fly(sim: ap.Simulation, q_enu_flu, thrust: float, seconds: float) -> None:
    q_ned = q_ned_frd_from_q_enu_flu(q_enu_flu)
    for _ in range(int(round(seconds / 0.01))):
        sim.setpoint(q_ned, thrust, 7, None)
        sim.advance(0.01)


def test_names_and_default():
    """The brief's interface: two profiles, px4-sih the default."""
    assert PROFILES == ("px4-sih", "paper") and DEFAULT_PROFILE == "px4-sih"


def test_paper_profile_is_todays_plant():
    """Evidence: the SimConfig defaults as they were before profiles existed (the paper's plant)."""
    assert sim_config("paper") == ap.SimConfig()
    assert sim_config("paper", dynamics="rigid", seed=3) == ap.SimConfig(dynamics="rigid", seed=3)


def test_px4_sih_values_are_px4s():
    """Evidence: the record's own meta line, written from PX4's sih_params.c defaults when the
    real PX4 was recorded (independent of this code)."""
    meta = json.loads(RECORD.read_text())["meta"]["px4"]
    num = {k: float(v) for k, v in re.findall(r"(SIH_\w+) ([0-9.]+)", meta)}
    m = PX4_SIH_MODEL
    assert m.mass_kg == num["SIH_MASS"] and m.drag_n_per_m_s == num["SIH_KDV"]
    assert m.angular_damping_nm_per_rad_s == num["SIH_KDW"] and m.rotor_thrust_max_n == num["SIH_T_MAX"]
    assert m.arm_length_m == num["SIH_L_ROLL"]
    assert m.hover_thrust == 0.5  # MPC_THR_HOVER stays PX4's default...
    assert m.physical_hover_thrust == pytest.approx(GRAVITY_M_S2 / 20.0)  # ...while physics hovers at 0.49
    cfg = sim_config("px4-sih")
    assert cfg.attitude_controller == "px4" and cfg.disturbances is False and cfg.estimator is not None


@pytest.mark.parametrize("dynamics", ["rigid", "jsbsim"])
def test_hover_thrust_and_climb_rate_vs_analytic(dynamics):
    """Evidence: Newton with SIH's linear rotor map and first-order drag: at thrust t the steady
    climb rate is (20 t - m g) / KDV; the physical hover m g / 20 holds altitude."""
    sim = _armed_offboard("px4-sih", dynamics)
    _fly(sim, (1.0, 0.0, 0.0, 0.0), GRAVITY_M_S2 / 20.0, 4.0)
    assert abs(sim.state.v_enu_m_s[2]) < 0.01
    _fly(sim, (1.0, 0.0, 0.0, 0.0), 0.5, 6.0)
    assert sim.state.v_enu_m_s[2] == pytest.approx((20.0 * 0.5 - GRAVITY_M_S2) / 1.0, abs=0.01)


@pytest.mark.parametrize("dynamics", ["rigid", "jsbsim"])
def test_terminal_speed_of_a_steady_tilt_vs_analytic(dynamics):
    """Evidence: balance of thrust and drag D = -KDV v: with roll phi and thrust m g / cos(phi)
    the vertical speed is 0 and the horizontal terminal speed is m g tan(phi) / KDV."""
    phi = math.radians(10.0)
    sim = _armed_offboard("px4-sih", dynamics)
    _fly(sim, euler_zyx_to_quat(phi, 0.0, 0.0), GRAVITY_M_S2 / (20.0 * math.cos(phi)), 9.0)
    v = sim.state.v_enu_m_s
    assert math.hypot(v[0], v[1]) == pytest.approx(GRAVITY_M_S2 * math.tan(phi) / 1.0, rel=0.01)
    assert abs(v[2]) < 0.02


def test_angular_damping_vs_analytic():
    """Evidence: I w' = -KDW w with no rotor torque (disarmed) decays as exp(-KDW t / I)."""
    sim = ap.Simulation(sim_config("px4-sih", dynamics="rigid", boot_s=0.0))
    sim.set_plant_state((0.0, 0.0, 200.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (2.0, 0.0, 0.0))
    sim.advance(0.4)
    assert sim.state.omega_flu_rad_s[0] == pytest.approx(2.0 * math.exp(-0.025 / 0.025 * 0.4), rel=0.005)


def test_drag_acts_on_airspeed_with_wind():
    """Evidence: drag on airspeed: hovering level in a steady 2 m/s wind, the vehicle drifts to
    the wind's speed (no relative air, no drag)."""
    from sitl.disturbances import WindParams

    sim = _armed_offboard("px4-sih", "rigid", wind=WindParams(mean_enu_m_s=(2.0, 0.0, 0.0)))
    _fly(sim, (1.0, 0.0, 0.0, 0.0), GRAVITY_M_S2 / 20.0, 8.0)
    assert sim.state.v_enu_m_s[0] == pytest.approx(2.0, abs=0.02)


def test_profile_errors_name_the_flag():
    """Evidence: the brief's error contract (ConfigError naming --profile, exit 2, one line)."""
    from offboard.evaluation.sim import SimConfig

    with pytest.raises(ConfigError, match="--profile"):
        sim_config("px4")
    with pytest.raises(ConfigError, match="--profile"):
        SimConfig(profile="nope")
    assert SimConfig().plant_profile == "px4-sih"
    assert SimConfig(preset="paper").plant_profile == "paper"  # Table 1 stays reproducible
    assert SimConfig(preset="paper", profile="px4-sih").plant_profile == "px4-sih"
    out = subprocess.run(
        [sys.executable, "-m", "sitl.cli", "--profile", "bogus"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 2 and out.stderr.startswith("sitl: error: --profile: unknown plant profile")
    assert "Traceback" not in out.stderr
