"""The EKF2 error model on the px4-sih wire (sitl.ekf2_model) against the real PX4's EKF2.

Evidence: 13 real flights of PX4 SITL with SIH (PX4 main 752ecd3d), EKF2 against the SIH ground
truth recorded on MAVLink (tests/sitl/data/px4-ekf2-errors.json). The model has no fitted
parameter: SIH's sensor noise, sensor_gps_sim's and EKF2's defaults, from PX4's source."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sitl.dynamics.base import PlantState
from sitl.ekf2_model import Ekf2Estimator, Ekf2Params, ekf2_gains

REAL = json.loads((Path(__file__).parent / "data" / "px4-ekf2-errors.json").read_text())["mean"]
#: hovering facing north (ENU yaw 90 deg): body x = north, so roll error = tilt about north
_Q_NORTH = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))


def _fly(seed, seconds=80.0, dt=0.0025, armed=True):
    est = Ekf2Estimator(Ekf2Params(), dt, seed)
    s0 = PlantState(
        0.0, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), _Q_NORTH, (0.0, 0.0, math.pi / 2), (0.0, 0.0, 0.0), False
    )
    est.reset(s0)
    est.set_armed(armed)
    p, v, th, wire = [], [], [], []
    for k in range(int(seconds / dt)):
        s = PlantState(
            (k + 1) * dt, s0.p_enu_m, s0.v_enu_m_s, _Q_NORTH, s0.euler_rad, s0.omega_flu_rad_s, False
        )
        est.push(s)
        if k % 4 == 0:  # 100 Hz, as LOCAL_POSITION_NED
            e = est.errors_enu
            p.append(e[0])
            v.append(e[1])
            th.append(e[2])
            wire.append(est.estimate())
    cut = 1000  # the first 10 s: the errors build up from zero
    return np.array(p)[cut:], np.array(v)[cut:], np.array(th)[cut:], wire[cut:]


def _band(x, lo, hi, dt=0.01):
    spec = np.fft.rfft(x - x.mean())
    f = np.fft.rfftfreq(len(x), dt)
    spec[(f < lo) | (f > hi)] = 0.0
    return float(np.fft.irfft(spec, len(x)).std())


@pytest.fixture(scope="module")
def flights():
    return [_fly(seed) for seed in range(4)]


def test_tilt_and_velocity_errors_are_the_real_ekf2s(flights):
    """Roll/pitch error and horizontal velocity error standard deviations within 30 % of the
    real EKF2's (roll 0.95 deg, pitch 0.51 deg, v_N 0.15 m/s, v_E 0.31 m/s): SIH's roll gyro
    and y accelerometer are the noisiest, so east (under roll) is the worse axis, as on PX4."""
    roll = np.mean([math.degrees(th[:, 1].std()) for _, _, th, _ in flights])
    pitch = np.mean([math.degrees(th[:, 0].std()) for _, _, th, _ in flights])
    vn = np.mean([v[:, 1].std() for _, v, _, _ in flights])
    ve = np.mean([v[:, 0].std() for _, v, _, _ in flights])
    assert roll == pytest.approx(REAL["tilt_roll_deg"], rel=0.3)
    assert pitch == pytest.approx(REAL["tilt_pitch_deg"], rel=0.3)
    assert vn == pytest.approx(REAL["vel_n_m_s"], rel=0.3)
    assert ve == pytest.approx(REAL["vel_e_m_s"], rel=0.3)


def test_position_error_in_the_laws_band_is_the_real_ekf2s(flights):
    """Position error in 0.05-0.3 Hz within a factor 2 of the real EKF2's (north 0.05 m, east
    0.13 m, down 0.10 m; the model's north is the furthest off, +70 %)."""
    for axis, key in ((1, "pos_n_band_m"), (0, "pos_e_band_m"), (2, "pos_d_band_m")):
        model = np.mean([_band(p[:, axis], 0.05, 0.3) for p, _, _, _ in flights])
        assert REAL[key] / 2.0 <= model <= REAL[key] * 2.0, (key, model)


def test_the_wires_velocity_is_not_its_positions_derivative(flights):
    """d/dt(wire position) - wire velocity, 0.5 s average: 0.1-0.3 m/s as on the real PX4 (east
    0.24, north 0.14, up 0.14 m/s; within a factor 1.6): the output predictor corrects position
    and velocity separately. A law that trusts the velocity tracks the wrong position by
    h times this."""
    for axis, key in ((0, "nu_e_m_s"), (1, "nu_n_m_s"), (2, "nu_u_m_s")):
        vals = []
        for _, _, _, wire in flights:
            pos = np.array([w.p_enu_m[axis] for w in wire])
            vel = np.array([w.v_enu_m_s[axis] for w in wire])
            nu = np.gradient(pos, 0.01) - vel
            vals.append(np.convolve(nu, np.ones(50) / 50, "valid").std())
        model = float(np.mean(vals))
        assert REAL[key] / 1.6 <= model <= REAL[key] * 1.6, (key, model)


def test_disarmed_the_errors_are_small():
    """SIH's disarmed sensor noise is 5-17x lower: on the ground the estimate stays within a few
    centimetres and a few tenths of a degree of the truth."""
    p, _v, th, _ = _fly(0, seconds=40.0, armed=False)
    assert np.abs(p[:, :2]).max() < 0.15 and np.degrees(np.abs(th)).max() < 0.5


def test_gains_are_a_fixed_point_of_ekf2s_covariance_cycle():
    """The horizontal gain is stationary: one more prediction/fusion cycle from the covariance it
    implies changes it by < 1e-6 (computed independently here with the textbook equations)."""
    p = Ekf2Params()
    k = np.array(ekf2_gains(p)[0]).reshape(3, 2)
    dt, g = p.ekf_dt_s, 9.80665
    F = np.array([[1.0, dt, 0.5 * g * dt * dt], [0.0, 1.0, g * dt], [0.0, 0.0, 1.0]])
    Q = np.diag([0.0, (p.ekf_acc_noise * dt) ** 2, (p.ekf_gyr_noise * dt) ** 2])
    H = np.eye(3)[:2]
    R = np.diag([p.ekf_gps_pos_noise_m**2, p.ekf_gps_vel_noise_m_s**2])
    P = np.eye(3)
    for _ in range(6000):
        for _ in range(round(p.gps_period_s / dt)):
            P = F @ P @ F.T + Q
        K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
        P = (np.eye(3) - K @ H) @ P
    np.testing.assert_allclose(k, K, atol=1e-6)
