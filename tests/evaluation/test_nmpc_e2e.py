"""`--controller nmpc` end to end: the bundled SITL (px4-sih), the daemon's loop, the report."""

from __future__ import annotations

import pytest

pytest.importorskip("casadi")

from offboard.evaluation.sim import SimConfig, run_sim


@pytest.mark.e2e
def test_nmpc_head_on_keeps_out_in_the_daemon_loop():
    """5 m/s straight at a sphere (routing off), cut at 4.5 s: the reference is inside the zone
    from 3.4 s on; the NMPC keeps the vehicle out, and the report carries its solver counts."""
    res = run_sim(SimConfig(mission="head_on", controller="nmpc", duration_s=4.5, seed=0))
    rep = res.report.to_dict()
    assert rep["completed"], rep["exit_reason"]
    assert rep["profile"] == "px4-sih"
    assert rep["min_clearance_m"] >= 0.0
    assert rep["zone_violation_s"] == 0.0
    solver = rep["solver"]
    assert solver["steps"] > 1000
    # the budget is met nearly always; fallbacks are counted, not hidden
    assert solver["failures"] <= 0.02 * solver["steps"]
    assert rep["controller_step_us"]["median"] > 0


def test_run_controller_flag_builds_the_nmpc_factory():
    from types import SimpleNamespace

    from offboard.control.baselines.nmpc import NMPCController
    from offboard.daemon.controllers import control_rate_line, run_controller_factory
    from offboard.daemon.core import Stats
    from offboard.geometry import SphereZone

    assert run_controller_factory("predictive", None, ()) is None
    ctl = run_controller_factory("nmpc", None, (SphereZone((5.0, 0.0, 5.0), 1.0),))(
        {"MPC_THR_HOVER": 0.42, "MPC_TILTMAX_AIR": 35.0}
    )
    assert isinstance(ctl, NMPCController)
    assert ctl.hover_thrust_norm == pytest.approx(0.42)
    assert ctl.position_params.tilt_max_deg == pytest.approx(35.0)
    result = SimpleNamespace(
        controller_step=Stats.of([0.004] * 100 + [0.02]), flight_time_s=2.0, setpoints_sent=101
    )
    line = control_rate_line(result, 100.0)
    assert "p50 4000 us" in line and "sustains ~250 Hz" in line and "achieved 50 Hz" in line
