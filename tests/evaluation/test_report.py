"""Metric definitions of `offboard.evaluation.report` against values computed by hand."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from offboard.evaluation.report import (
    REPORT_KEYS,
    FlightTrace,
    build_report,
    hold_durations_s,
    percentiles,
    summary_table,
)


def _trace(**kw):
    base = dict(
        t_s=np.array([0.0, 1.0, 2.0, 3.0]),
        p_enu_m=np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 0.0]]),
        p_ref_enu_m=np.zeros((4, 3)),
    )
    base.update(kw)
    return FlightTrace(**base)


def _report(trace, **kw):
    args = dict(
        completed=True,
        exit_reason="completed",
        mission="m",
        controller="c",
        dynamics="rigid",
        seed=7,
        wall_time_s=0.5,
    )
    args.update(kw)
    return build_report(trace, **args)


def test_error_metrics_match_hand_computation():
    """Errors 5, 1, 0, 1 m (3-4-5 triangle): MSE = 27/4, RMSE = sqrt(6.75), MAE = 7/4, max 5."""
    r = _report(_trace())
    assert r["mse_m2"] == pytest.approx(27.0 / 4.0, abs=1e-15)
    assert r["rmse_m"] == pytest.approx(math.sqrt(6.75), abs=1e-15)
    assert r["mae_m"] == pytest.approx(1.75, abs=1e-15)
    assert r["max_error_m"] == 5.0


def test_per_axis_mae_is_mean_absolute_component():
    """|e_x| = 3,0,0,1 -> 1; |e_y| = 4,0,0,0 -> 1; |e_z| = 0,1,0,0 -> 0.25; mean 0.75."""
    r = _report(_trace())
    assert r["mae_axis_m"] == pytest.approx([1.0, 1.0, 0.25], abs=1e-15)
    assert r["mae_axis_mean_m"] == pytest.approx(0.75, abs=1e-15)


def test_steady_state_rmse_uses_only_samples_after_start_window():
    """With ss_start_s = 2 only the samples at t = 2, 3 (errors 0, 1) count: sqrt(1/2)."""
    r = build_report(
        _trace(),
        completed=True,
        exit_reason="completed",
        mission="m",
        controller="c",
        dynamics="rigid",
        seed=1,
        wall_time_s=1.0,
        ss_start_s=2.0,
    )
    assert r["rmse_ss_m"] == pytest.approx(math.sqrt(0.5), abs=1e-15)


def test_steady_state_rmse_is_null_for_short_runs():
    """A 3 s run has no sample after the default 5 s window: rmse_ss_m is None (JSON null)."""
    assert _report(_trace())["rmse_ss_m"] is None


def test_clearance_and_violation_time_zero_order_hold():
    """Zone A clearance 2, -1, -0.5, 3; zone B 1, 1, 1, -2 (t = 0, 1, 2, 3 s).

    Inside some zone at samples 1, 2, 3; holds 1, 1 and the median step 1 -> 3 s; min -2 (B)."""
    c = np.array([[2.0, 1.0], [-1.0, 1.0], [-0.5, 1.0], [3.0, -2.0]])
    r = _report(_trace(clearance_m=c, zone_names=("A", "B")))
    assert r["min_clearance_m"] == -2.0
    assert r["min_clearance_per_zone_m"] == {"A": -1.0, "B": -2.0}
    assert r["zone_violation_s"] == 3.0


def test_no_zones_gives_null_clearance_and_zero_violation():
    """Without zones min clearance is undefined (None) and no time is spent inside any."""
    r = _report(_trace())
    assert r["min_clearance_m"] is None
    assert r["zone_violation_s"] == 0.0


def test_hold_durations_with_uneven_steps():
    """t = 0, 0.1, 0.3: holds 0.1, 0.2 and the median step 0.15 for the last."""
    assert hold_durations_s(np.array([0.0, 0.1, 0.3])) == pytest.approx([0.1, 0.2, 0.15])


def test_torque_max_and_rms_per_axis():
    """tau_x = 0.1, -0.2 -> max 0.2, RMS sqrt(0.025); tau_y = 0 -> 0; tau_z = 0.3, 0.4 -> RMS
    sqrt(0.125)."""
    tau = np.array([[0.1, 0.0, 0.3], [-0.2, 0.0, 0.4]])
    r = _report(_trace(t_plant_s=np.array([0.0, 0.004]), torque_flu_nm=tau))
    assert r["max_abs_torque_nm"] == pytest.approx([0.2, 0.0, 0.4], abs=1e-15)
    assert r["control_effort"] == pytest.approx([math.sqrt(0.025), 0.0, math.sqrt(0.125)], abs=1e-15)


def test_percentiles_median_and_p99_linear_interpolation():
    """0..100: median 50, p99 = 99 (numpy linear interpolation, rank 0.99 * 100)."""
    assert percentiles(np.arange(101.0)) == {"median": 50.0, "p99": 99.0}
    assert percentiles([]) == {"median": None, "p99": None}


def test_realtime_factor_is_sim_over_wall_time():
    """Samples span 3 s, wall time 0.5 s -> real-time factor 6."""
    r = _report(_trace())
    assert r["sim_time_s"] == 3.0
    assert r["realtime_factor"] == 6.0


def test_report_json_has_every_key_and_round_trips(tmp_path):
    """The written JSON holds exactly REPORT_KEYS in order and loads back equal."""
    r = _report(_trace(controller_step_us=[10.0, 20.0], latency_ms=[0.1]))
    path = r.write(tmp_path / "r.json")
    loaded = json.loads(path.read_text())
    assert list(loaded) == list(REPORT_KEYS)
    assert loaded == r.to_dict()
    assert loaded["latency_ms"] == {"median": 0.1, "p99": 0.1}


def test_mismatched_rows_raise_naming_the_array():
    """A reference with fewer rows than t_s is refused, naming p_ref_enu_m."""
    with pytest.raises(ValueError, match=r"p_ref_enu_m: 3 rows, expected 4"):
        _trace(p_ref_enu_m=np.zeros((3, 3)))


def test_nan_samples_are_refused():
    """A NaN position cannot produce a report silently."""
    p = np.zeros((4, 3))
    p[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"p_enu_m: contains NaN"):
        _trace(p_enu_m=p)


def test_summary_table_lists_values():
    """The printed table carries the label and formatted value of each row."""
    text = summary_table(_report(_trace()).to_dict())
    assert "RMSE [m]" in text and "2.598" in text
    assert "real-time factor" in text and "  6" in text
