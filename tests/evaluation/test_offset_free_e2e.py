"""The offset-free law over the whole loop on the PX4-faithful plant (px4-sih, lockstep).

Independent evidence: the plant's own truth (the SITL's mass and wind, which the controller is
not told) and the flight record's reference; the zone clearance is recomputed from the flown
positions by the report (signed distance to the zone surface), not taken from the controller.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from offboard.evaluation.sim import SimConfig, run_sim

pytestmark = pytest.mark.e2e

DATA = Path(__file__).parent / "data"
OBSERVER_OFF = {"observer_bandwidth_rad_s": 0.0, "drag_adapt": 0.0}


def _final_offset(result) -> tuple[float, float]:
    """(east, up) position error of the last mission sample, m."""
    recs = [r for r in result.daemon_result.records if r.plan == "mission"]
    last = recs[-1]
    return last.p_e_m - last.ref_p_e_m, last.p_u_m - last.ref_p_u_m


@pytest.fixture(scope="module")
def heavy_windy():
    """The hover mission on px4-sih with the vehicle 30 % heavier than everyone believes and a
    steady 3 m/s east wind, flown with the observer on (default) and off."""
    cfg = dict(mission=str(DATA / "hover.toml"), mass_scale=1.3, wind_enu_m_s=(3.0, 0.0, 0.0))
    return run_sim(SimConfig(**cfg)), run_sim(SimConfig(**cfg, overrides=OBSERVER_OFF))


def _mean_offset(result) -> np.ndarray:
    """Mean (east, north, up) position error over the steady hold (from 5 s), m."""
    recs = [r for r in result.daemon_result.records if r.plan == "mission"]
    t0 = recs[0].t_s
    e = [
        (r.p_e_m - r.ref_p_e_m, r.p_n_m - r.ref_p_n_m, r.p_u_m - r.ref_p_u_m)
        for r in recs
        if r.t_s >= t0 + 5.0
    ]
    return np.mean(np.array(e), axis=0)


def test_observer_removes_the_offset_of_mass_and_wind(heavy_windy):
    """With the observer (default) the steady hold has no offset (mean error within 5 mm per
    axis) despite +30 % mass and 3 m/s wind; what remains is the estimate's own wander (RMSE
    < 50 mm: px4-sih's EKF2 moves by centimetres, as PX4's does); its disturbance estimate has
    the sign the physics gives (wind drag pushes east, the missing thrust pulls down)."""
    on, _ = heavy_windy
    r = on.report.to_dict()
    assert r["completed"]
    assert np.all(np.abs(_mean_offset(on)) < 0.005)
    assert r["rmse_ss_m"] < 0.05
    last = [x for x in on.daemon_result.records if x.plan == "mission"][-1]
    assert last.dist_e_m_s2 > 1.0 and last.dist_u_m_s2 < -1.0


def test_without_the_observer_the_offset_is_there(heavy_windy):
    """The same flight with the observer off holds > 0.1 m downwind (east) and > 0.1 m low: the
    offset the observer removes is real."""
    _, off = heavy_windy
    r = off.report.to_dict()
    assert r["completed"]
    east, up = _final_offset(off)
    assert east > 0.1 and up < -0.1
    assert r["rmse_ss_m"] > 0.1


def test_head_on_approach_keeps_out_of_the_zone():
    """Head-on into a sphere at 5 m/s with routing off (the reference runs through its centre):
    the speed-aware barrier stops the vehicle outside: clearance >= 0 over the whole flight."""
    r = run_sim(SimConfig(mission="head_on")).report.to_dict()
    assert r["min_clearance_m"] >= 0.0
    assert r["zone_violation_s"] == 0.0
