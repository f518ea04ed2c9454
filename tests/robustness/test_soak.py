"""Soak (offboard.robustness.soak): the looped trajectory, and the 1-hour lockstep flight (`soak` marker).

Evidence: the ping-pong loop is checked against the bundled mission's own trajectory sampled
directly (p(2D - t) on the way back, velocity negated); the soak verdict uses the process's RSS
from /proc and the daemon's measured step times."""

from __future__ import annotations

import pytest

from offboard.cli import main
from offboard.evaluation.sim import load_sim_mission
from offboard.robustness.soak import PingPong, SoakResult, run_soak


def test_a_soak_shorter_than_one_memory_sample_is_refused(capsys):
    """`offboard faults soak --sim-hours 0.02` (1.2 simulated min, a sample is every 5 min):
    exit 2 at once, one stderr line naming --sim-hours, the sample interval and the minimum."""
    assert main(["faults", "soak", "--sim-hours", "0.02"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        "offboard faults: error: --sim-hours: 0.02 h is shorter than one memory sample (5 simulated "
        "minutes), so the soak could judge nothing (give at least 0.0833 h; 1 h (the default) "
        "gives 12 samples)"
    ]


def test_a_verdict_without_samples_says_why():
    """A soak whose flight ended before the first sample: FAIL, with a line saying there was
    no memory sample and when the flight ended."""
    lines = SoakResult(sim_s=150.0, wall_s=20.0, completed=False, exit="x", min_clearance_m=1.0).lines()
    assert lines[-1] == "soak: FAIL"
    assert lines[-2].startswith("no memory sample: the flight ended after 2.5 simulated min")


def test_ping_pong_runs_the_mission_back_and_forth():
    """Forwards on [0, D], backwards on [D, 2D] (position p(2D - t), velocity -v(2D - t)),
    forwards again after 2D; clamped at the end."""
    traj = load_sim_mission("default").trajectory
    d = traj.duration_s
    loop = PingPong(traj, 5 * d)
    for t in (0.0, 0.3 * d, d - 0.01):
        assert loop.sample(t).p_enu_m == traj.sample(t).p_enu_m
    back = loop.sample(1.25 * d)
    ref = traj.sample(0.75 * d)
    assert back.p_enu_m == pytest.approx(ref.p_enu_m)
    assert back.v_enu_m_s == pytest.approx(tuple(-v for v in ref.v_enu_m_s))
    assert loop.sample(2.1 * d).p_enu_m == pytest.approx(traj.sample(0.1 * d).p_enu_m)
    assert loop.sample(6 * d).p_enu_m == loop.sample(5 * d).p_enu_m


@pytest.mark.soak
@pytest.mark.timeout(3600)
def test_one_hour_soak_no_growth():
    """1 h of simulated flight: completes, no zone entered, RSS and step cost flat after warm-up."""
    res = run_soak(3600.0)
    assert res.sim_s >= 3600.0
    assert res.ok, "\n".join(res.lines())
