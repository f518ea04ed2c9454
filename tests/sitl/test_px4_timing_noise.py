"""The px4-sih profile's timing and gyro noise, as PX4 SIH has them (sitl.profiles): the offboard
setpoint reaches the inner loop `setpoint_delay_s` after it arrives (its arrival proves the
stream alive at once), and the gyro carries SIH's white noise, armed and disarmed.

Evidence: the definitions themselves (the delay, in simulated time, to one inner step; SIH's
per-250-Hz-sample deviations rescaled to the inner rate at equal noise density), checked on the
simulation's own state."""

import math

import numpy as np
import pytest

from offboard.frames import euler_zyx_to_quat, q_ned_frd_from_q_enu_flu
from sitl import autopilot as ap
from sitl.profiles import PX4_SIH_SETPOINT_DELAY_S, sim_config
from sitl.sensors import SIH_GYRO, Gyro


def _offboard(delay_s):
    sim = ap.Simulation(sim_config("px4-sih", boot_s=0.0, setpoint_delay_s=delay_s))
    level = q_ned_frd_from_q_enu_flu((1.0, 0.0, 0.0, 0.0))
    sim.setpoint(level, 0.5, 7, None)
    assert sim.set_mode(ap.BASE_CUSTOM, ap.MAIN_OFFBOARD, 0) == ap.RESULT_ACCEPTED
    sim.set_plant_state((0.0, 0.0, 20.0), (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    assert sim.arm_disarm(True, False) == ap.RESULT_ACCEPTED
    for _ in range(50):  # a steady stream, long enough for the first setpoint to be flown
        sim.setpoint(level, 0.5, 7, None)
        sim.advance(0.01)
    return sim


@pytest.mark.parametrize("delay_s", [0.0, PX4_SIH_SETPOINT_DELAY_S, 0.0375])
def test_a_new_setpoint_is_flown_delay_later_and_counts_at_once(delay_s):
    """A 10 deg roll setpoint: `last_setpoint` (what proves the stream alive) is it at once;
    the inner loop's attitude setpoint becomes it within one inner step after `delay_s`."""
    sim = _offboard(delay_s)
    roll = euler_zyx_to_quat(math.radians(10.0), 0.0, 0.0)
    t0 = sim.t_s
    sim.setpoint(q_ned_frd_from_q_enu_flu(roll), 0.5, 7, None)
    assert sim.last_setpoint is not None and sim.last_setpoint.t_s == t0
    flown_at = None
    for _ in range(40):
        sim.advance(sim.dt_s)
        if flown_at is None and sim.attitude_setpoint_q_enu_flu == pytest.approx(roll):
            flown_at = sim.t_s
    assert flown_at is not None
    assert delay_s - 1e-9 <= flown_at - t0 - sim.dt_s <= delay_s + sim.dt_s + 1e-9


def test_sih_gyro_white_noise_keeps_its_density_at_the_inner_rate():
    """At 400 Hz the per-sample deviation is SIH's 250 Hz one times sqrt(400 / 250), per axis,
    armed (0.14 / 0.07 / 0.03 rad/s) and disarmed (0.01 rad/s)."""
    dt = 1.0 / 400.0
    for armed, sigma in ((True, SIH_GYRO.white_rad_s), (False, SIH_GYRO.white_disarmed_rad_s)):
        g = Gyro(SIH_GYRO, seed=3)
        g.set_armed(armed)
        x = np.array([g.measure(0.0, 0.0, 0.0, dt) for _ in range(40000)])
        np.testing.assert_allclose(x.std(axis=0), np.array(sigma) * math.sqrt(400.0 / 250.0), rtol=0.02)
