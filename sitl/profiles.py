"""Plant profiles: which vehicle and autopilot the SITL emulates.

* ``px4-sih`` (the default): PX4's SIH quad-X (airframe 10040) as PX4's source defines it, with
  PX4's multicopter inner loop at its defaults (PX4 main; values noted per field):
  SIH_MASS 1.0 kg; SIH_IXX/IYY/IZZ 0.025/0.025/0.030 kg m^2; SIH_T_MAX 5 N per rotor (4 rotors,
  20 N collective: the physical hover thrust is 9.80665/20 = 0.49 while the autopilot's
  MPC_THR_HOVER stays 0.5, as in PX4); SIH_L_ROLL = SIH_L_PITCH 0.2 m; SIH_Q_MAX 0.1 N m;
  SIH_T_TAU 0.05 s rotor lag; SIH_KDV 1.0 N/(m/s) first-order drag on airspeed (world frame,
  always on); SIH_KDW 0.025 N m/(rad/s) angular damping; the quad-X allocation, the attitude and
  rate controllers, gyro filters and yaw torque filter of `sitl.px4_sih`; no paper disturbances.
  The inner loop runs at 400 Hz. PX4's SIH steps (and publishes the gyro that clocks the rate
  controller) at min(IMU_GYRO_RATEMAX, IMU_INTEG_RATE) = min(800, 250) = 250 Hz in SITL
  (rc.mc_defaults raises IMU_GYRO_RATEMAX to 800, px4-rc.simulator sets IMU_INTEG_RATE 250), but
  250 Hz does not divide the server's 10 ms lockstep period; the replay scores 250, 400 and 500 Hz
  within 0.01 deg of each other, and 400 Hz is the cheapest whole-step rate above 250. The wire carries an estimate
  (`sitl.estimator`) with the delay chosen to match the recorded PX4 (see `PX4_SIH_ESTIMATOR`).
* ``paper``: the paper's idealised plant, exactly today's defaults of `sitl.autopilot.SimConfig`
  (1.5 kg, collective thrust and a torque box, the predictive inner attitude law at 300 Hz, the
  paper's disturbances, truth on the wire).
"""

from __future__ import annotations

from dataclasses import fields

from offboard.errors import ConfigError
from sitl.ekf2_model import Ekf2Params
from sitl.estimator import EstimatorParams
from sitl.sensors import SIH_GYRO
from sitl.sim_state import SimConfig
from sitl.vehicle import VehicleModel

PROFILES = ("px4-sih", "paper")
DEFAULT_PROFILE = "px4-sih"

#: PX4's SIH quad-X (sih_params.c defaults, airframe 10040); torque_max_nm is what a torque-based
#: inner law is told: the torque at normalized command 1 (4 L T_max / sqrt(2), 4 Q_max).
PX4_SIH_MODEL = VehicleModel(
    mass_kg=1.0,
    inertia_kg_m2=(0.025, 0.025, 0.030),
    hover_thrust=0.5,
    torque_max_nm=(0.8 * 2.0**0.5, 0.8 * 2.0**0.5, 0.4),
    motor_tau_s=0.05,
    gear_height_m=0.1,
    drag_n_per_m_s=1.0,
    angular_damping_nm_per_rad_s=0.025,
    rotor_thrust_max_n=5.0,
    arm_length_m=0.2,
    rotor_yaw_torque_max_nm=0.1,
)

#: EKF2 output on the wire. PX4 does not define these numbers as such; they are chosen against
#: the recorded PX4 (sitl replay of px4-sih-response.json): an attitude delay of 0.03 s worsens
#: the attitude RMS (1.09 -> 1.19 deg), position/velocity delays of 0-0.1 s move the velocity RMS
#: by <= 0.004 m/s, so the fit supports no delay. The noise is the record's: the standard deviation
#: of LOCAL_POSITION_NED / ATTITUDE around their 0.2 s moving average in the hover segments
#: (climb_hold 21-25.7 s, hold 44.8-47.6 s, yaw+45 37.5-40.3 s): position 0.8-2.1 mm, velocity
#: 3.6-13.6 mm/s, roll/pitch/yaw 0.015-0.08 deg; taken as 1 mm, 10 mm/s and 0.001 rad (0.06 deg).
#: (The record also shows a slow horizontal drift the attitude does not explain, 0.3-0.5 m/s^2 for
#: ~10 s, most likely EKF2's tilt error: not modelled, see README "Calibration".)
PX4_SIH_ESTIMATOR = EstimatorParams(
    pos_vel_delay_s=0.0, att_delay_s=0.0, pos_noise_m=0.001, vel_noise_m_s=0.01, att_noise_rad=0.001
)

PX4_SIH_INNER_HZ = 400.0

#: EKF2 fusing SIH's sensors (sitl.ekf2_model: PX4's sensor noise and EKF2's defaults)
PX4_SIH_EKF2 = Ekf2Params()

#: offboard setpoint -> inner loop, s: chosen so that the daemon sees the dead time it sees on the
#: real PX4 (README "Calibration against the real PX4")
PX4_SIH_SETPOINT_DELAY_S = 0.012


def check_profile(name: str, flag: str = "--profile") -> str:
    """`name` if it is a known profile, else a ConfigError naming `flag`."""
    if name not in PROFILES:
        raise ConfigError(
            flag,
            f"unknown plant profile {name!r}",
            f"choose one of {', '.join(PROFILES)} (px4-sih: PX4's SIH quad-X and inner loop, "
            "the default; paper: the paper's idealised plant)",
        )
    return name


def profile_defaults(name: str) -> dict:
    """The `sitl.autopilot.SimConfig` keyword arguments a profile sets."""
    check_profile(name)
    if name == "paper":
        return {}
    return {
        "model": PX4_SIH_MODEL,
        "inner_hz": PX4_SIH_INNER_HZ,
        "attitude_controller": "px4",
        "disturbances": False,
        "estimator": PX4_SIH_EKF2,
        "gyro": SIH_GYRO,
        "setpoint_delay_s": PX4_SIH_SETPOINT_DELAY_S,
    }


def sim_config(name: str = DEFAULT_PROFILE, **overrides):
    """The `sitl.autopilot.SimConfig` of profile `name`; keyword overrides (any SimConfig field:
    dynamics, seed, wind, faults, model, ...) replace the profile's values. An override of None
    keeps the profile's value."""
    known = {f.name for f in fields(SimConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise ConfigError(bad[0], "is not a SITL setting", f"known: {', '.join(sorted(known))}")
    kwargs = profile_defaults(name)
    kwargs.update({k: v for k, v in overrides.items() if v is not None})
    return SimConfig(**kwargs)
