"""Target checks and tables of `offboard bench --suite` on hand-made rows."""

from __future__ import annotations

import pytest

from offboard.evaluation.campaign import RunSpec
from offboard.evaluation.suite import TARGETS, check_targets, suite_rows, suite_tables


def _rows():
    def rep(rmse, ss, us, clear=None, viol=0.0, rtf=30.0):
        return {
            "rmse_m": rmse,
            "rmse_ss_m": ss,
            "controller_step_us": {"median": us, "p99": us},
            "min_clearance_m": clear,
            "zone_violation_s": viol,
            "realtime_factor": rtf,
            "max_abs_torque_nm": [0.1, 0.2, 0.05],
            "completed": True,
        }

    specs = [
        ("helix 2 m/s", "predictive", RunSpec("helix")),
        ("helix 2 m/s", "PX4-style cascade", RunSpec("helix", controller="pid")),
        ("lemniscate 5 m/s", "predictive", RunSpec("lemniscate")),
        ("lemniscate 5 m/s", "PX4-style cascade", RunSpec("lemniscate", controller="pid")),
        ("paper scenario", "predictive", RunSpec("paper")),
        ("real-time check", "predictive", RunSpec("default")),
    ]
    reports = [
        rep(0.02, 0.004, 10.0),
        rep(0.05, 0.05, 5.0),
        rep(0.03, 0.012, 12.0),
        rep(0.04, 0.10, 6.0),
        rep(3.0, 2.0, 15.0, clear=0.5),
        rep(0.3, 0.3, 10.0, rtf=18.0),
    ]
    return suite_rows(specs, reports)


def test_cost_ratio_is_relative_to_predictive_in_the_same_scenario():
    """Cascade 5 us vs predictive 10 us on the helix -> 0.5."""
    rows = _rows()
    assert rows[("helix 2 m/s", "PX4-style cascade")]["cost_ratio"] == 0.5
    assert rows[("helix 2 m/s", "predictive")]["cost_ratio"] == 1.0


def test_targets_met_and_missed_with_the_margin():
    """RTF 18 (the run alone) misses >= 20 by 2; helix ss 4 mm meets 5 mm; lemniscate 12 mm misses 10 mm by
    2 mm; cascade/predictive helix 0.05/0.004 = 12.5 meets 10; whole-run helix 1 - 0.02/0.05 =
    0.6 meets 0.3; lemniscate 1 - 0.03/0.04 = 0.25 misses by 0.05; paper clearance 0.5 and RMSE 3
    meet."""
    t = {x["target"]: x for x in check_targets(_rows())}
    rtf = t["whole-loop lockstep real-time factor (default mission, run alone)"]
    assert rtf["value"] == 18.0 and rtf["met"] is False and rtf["miss"] == pytest.approx(2.0)
    assert t["predictive steady-state RMSE, helix [m]"]["met"] is True
    lem = t["predictive steady-state RMSE, lemniscate [m]"]
    assert lem["met"] is False and lem["miss"] == pytest.approx(0.002)
    assert t["cascade / predictive steady-state RMSE, helix"]["value"] == pytest.approx(12.5)
    assert t["predictive whole-run RMSE vs cascade, helix (1 - ratio)"]["value"] == pytest.approx(0.6)
    lw = t["predictive whole-run RMSE vs cascade, lemniscate (1 - ratio)"]
    assert lw["met"] is False and lw["miss"] == pytest.approx(0.05)
    assert t["paper scenario min clearance, predictive [m]"]["met"] is True
    assert t["paper scenario whole-run RMSE, predictive [m]"]["met"] is True
    assert t["zone violation anywhere, predictive [s]"]["met"] is True


def test_unmeasured_targets_say_not_available():
    """No rows -> every target is n/a (met None), never a silent pass."""
    assert all(x["met"] is None for x in check_targets({}))


def test_suite_tables_list_every_row_and_target():
    """Markdown: header + separator + 6 rows, blank line, header + separator + one row per
    target (TARGETS: 10 of issue 6, 7 of issue 10)."""
    rows = _rows()
    _, md = suite_tables(rows, check_targets(rows))
    metrics, targets = md.split("\n\n")
    assert len(metrics.splitlines()) == 8
    assert len(TARGETS) == 17
    assert len(targets.splitlines()) == 2 + len(TARGETS)
