"""`offboard sim` command-line parsing (no flight)."""

from __future__ import annotations

import pytest

from offboard.commands.sim import parse_compare, parse_overrides, table1
from offboard.errors import ConfigError


def test_compare_specs_default_the_preset():
    """'predictive/paper,smpc' -> [(predictive, paper), (smpc, None)]: a spec without a preset
    leaves it to the plant profile (default on px4-sih, idealised on paper)."""
    assert parse_compare("predictive/paper, smpc") == [("predictive", "paper"), ("smpc", None)]


def test_compare_rejects_unknown_controller_naming_the_option():
    """An unknown controller is a ConfigError on --compare listing the choices."""
    with pytest.raises(ConfigError, match=r"^--compare: 'lqr' is not CONTROLLER\[/PRESET\]"):
        parse_compare("lqr")


def test_overrides_parse_numbers_and_reject_text():
    """--set h_s=0.7 -> {'h_s': 0.7}; a non-number names --set."""
    assert parse_overrides(["h_s=0.7", "rho_s=0.25"]) == {"h_s": 0.7, "rho_s": 0.25}
    with pytest.raises(ConfigError, match=r"^--set: 'h_s=fast': value must be a number"):
        parse_overrides(["h_s=fast"])


def test_table1_has_a_column_per_run():
    """Table 1 layout: header + separator + 9 metric rows, run labels as columns."""
    rep = {
        "controller": "smpc",
        "mse_m2": 4.0,
        "rmse_m": 2.0,
        "mae_m": 1.0,
        "mae_axis_mean_m": 0.5,
        "control_effort": [0.1, 0.2, 0.3],
        "controller_step_us": {"median": 10.0, "p99": 20.0},
        "min_clearance_m": 0.5,
        "max_abs_torque_nm": [0.2, 0.1, 0.0],
        "completed": True,
    }
    text = table1([rep, dict(rep, controller="predictive")])
    lines = text.splitlines()
    assert len(lines) == 11
    assert lines[0].split() == ["metric", "smpc", "predictive"]
    assert "[0.1000, 0.2000, 0.3000]" in text and "10.0 / 20.0" in text


def test_table1_markdown_puts_the_papers_values_beside_ours():
    """For the paper mission the Markdown table has the paper's two columns (its published
    RMSE 1.4927 / 1.8301) before ours, one row per metric."""
    from offboard.commands.sim import table1_markdown

    rep = {
        "controller": "predictive",
        "mse_m2": 2.25,
        "rmse_m": 1.5,
        "mae_m": 0.5,
        "mae_axis_mean_m": 0.25,
        "control_effort": [0.1, 0.2, 0.3],
        "rmse_ss_m": 1.4,
        "controller_step_us": {"median": 10.0, "p99": 20.0},
        "min_clearance_m": 0.35,
        "max_abs_torque_nm": [0.2, 0.1, 0.0],
    }
    md = table1_markdown([rep], with_paper=True).splitlines()
    assert md[0] == "| Controller | Proposed (paper) | SMPC (paper) | predictive (ours) |"
    assert md[3] == "| RMSE [m] | 1.4927 | 1.8301 | 1.5000 |"
    assert len(md) == 2 + 9


def test_campaign_rejects_unknown_controller(capsys):
    """`offboard campaign --controller lqr` exits 2 with one line naming --controller."""
    from offboard.cli import main

    rc = main(["campaign", "default", "--controller", "predictive,lqr", "--seeds", "1"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.strip() == (
        "offboard campaign: error: --controller: unknown controller 'lqr' "
        "(choose from predictive, pid, smpc, linear_mpc, nmpc)"
    )
