"""Headings at +-180 deg on the default mission (the reported "yaw chattering at +-180 deg" with
position-error peaks of 0.4 m and 1.3 m).

Diagnosis (see the report): the loop handles the wrap correctly (the mission's yaw reference,
the SITL's finite-difference setpoint derivatives and the inner law's yaw error all wrap); the
chattering was the plot drawing the wrapped Euler yaw setpoint, which flips between +180 and
-180 deg from one sample to the next while the heading is 180 deg; the error peaks are where the
zone barrier holds the vehicle back on the detours around 'tower' and 'balloon'.

Independent evidence: hand-unwrapped angles for the plot data; the daemon's own per-step
records (reference yaw, active constraints, position error) of a real lockstep flight."""

from __future__ import annotations

import math

import numpy as np
import pytest

from offboard.evaluation.report import FlightTrace
from offboard.evaluation.sim import SimConfig, SimReport, SimResult, run_sim


def test_plot_gets_a_yaw_setpoint_without_360_degree_flips(monkeypatch, tmp_path):
    """`SimResult.plot` hands the plot a yaw setpoint flipping +pi/-pi sample to sample (as
    recorded at a 180 deg heading) unwrapped: [pi-0.001, pi+0.001, pi-0.0005, pi+0.002] by
    hand, the measured yaw on the same branch (pi+0.0015 for -pi+0.0015), roll/pitch as they
    were."""
    import offboard.evaluation.plots as plots

    pi = math.pi
    ysp = np.array([pi - 0.001, -pi + 0.001, pi - 0.0005, -pi + 0.002])
    ymeas = np.array([pi - 0.002, -pi + 0.0015, -pi + 0.0001, pi - 0.0001])
    eul = lambda y: np.column_stack([np.full(4, 0.01), np.full(4, -0.02), y])  # noqa: E731
    trace = FlightTrace(
        t_s=np.arange(4) * 0.01,
        p_enu_m=np.zeros((4, 3)),
        p_ref_enu_m=np.zeros((4, 3)),
        t_plant_s=np.arange(4) * 0.01,
        torque_flu_nm=np.zeros((4, 3)),
        euler_rad=eul(ymeas),
        euler_sp_rad=eul(ysp),
        thrust_n=np.full(4, 14.7),
    )
    report = SimReport(
        values={"mission": "m", "controller": "predictive", "dynamics": "rigid", "seed": 0, "rmse_m": 0.0}
    )
    seen = {}

    def fake_plot_flight(traces, path, **kw):
        seen.update(traces)
        return path

    monkeypatch.setattr(plots, "plot_flight", fake_plot_flight)
    SimResult(report, trace, (), (0.2, 0.2, 0.2), 30.0).plot(tmp_path / "p.png")
    got = seen["predictive"]
    np.testing.assert_allclose(
        got.euler_sp_rad[:, 2], [pi - 0.001, pi + 0.001, pi - 0.0005, pi + 0.002], atol=1e-12
    )
    np.testing.assert_allclose(
        got.euler_rad[:, 2], [pi - 0.002, pi + 0.0015, pi + 0.0001, pi - 0.0001], atol=1e-12
    )
    np.testing.assert_array_equal(got.euler_sp_rad[:, :2], trace.euler_sp_rad[:, :2])
    np.testing.assert_array_equal(got.euler_rad[:, :2], trace.euler_rad[:, :2])


@pytest.fixture(scope="module")
def default_flight():
    """The whole default mission, lockstep, rigid plant, seed 0, on the paper's plant with the law
    tuned for it (profile paper, preset idealised: the flight these tests were written on; on
    px4-sih the default law has no barrier hold-back to find): the daemon's mission records."""
    res = run_sim(SimConfig(mission="default", dynamics="rigid", seed=0, profile="paper"))
    assert res.report["profile"] == "paper" and res.report["controller"] == "predictive/idealised"
    assert res.report["completed"]
    return [r for r in res.daemon_result.records if r.plan == "mission"]


@pytest.mark.e2e
def test_yaw_reference_crossing_180_deg_carries_no_tracking_error(default_flight):
    """Where the reference yaw crosses +-pi (twice on the default mission: the west leg over the
    balloon and the turn to face north at the end), the position error from 0.1 s before to 1 s
    after stays under 7 cm (at the first crossing it is the decaying tail of the balloon
    detour's lag, 5 cm; at the second, mm): the wrap reaches neither the position nor the
    attitude loop."""
    recs = default_flight
    yaw = np.array([r.ref_yaw_rad for r in recs])
    t = np.array([r.t_s for r in recs])
    err = np.array([r.err_m for r in recs])
    crossings = np.where((np.abs(np.diff(yaw)) > math.pi) & (np.abs(yaw[1:]) > 3.0))[0]
    assert len(crossings) >= 2
    for i in crossings:
        near = (t >= t[i] - 0.1) & (t <= t[i] + 1.0)
        assert err[near].max() < 0.07, (t[i] - t[0], err[near].max())


@pytest.mark.e2e
def test_default_mission_error_peak_is_held_back_by_a_zone_constraint(default_flight):
    """The largest position error of the default mission (> 0.3 m) is on a step where a zone
    constraint is active ('zone:...' in the daemon's active set), and every step with more than
    0.3 m of error is within 1.5 s of a zone-constrained step: the error peaks are the zone
    barrier, not the heading changes."""
    recs = default_flight
    err = np.array([r.err_m for r in recs])
    t = np.array([r.t_s for r in recs])
    zone = np.array(["zone:" in (r.active or "") for r in recs])
    assert err.max() > 0.3
    assert zone[int(np.argmax(err))]
    t_zone = t[zone]
    for ti in t[err > 0.3]:
        assert np.min(np.abs(t_zone - ti)) <= 1.5, ti
