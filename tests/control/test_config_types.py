"""`offboard run --config` keys are typed as strictly as the mission loader's: a value of the
wrong type is a ConfigError naming the dotted key (never silently converted).

Evidence: the error's field and sentence for values written out by hand in TOML, loaded with
the `--config` loader (`load_run_config`), and the exit code and stderr of `offboard run`."""

from __future__ import annotations

import pytest

from offboard.cli import main
from offboard.daemon.config import load_run_config
from offboard.errors import ConfigError


@pytest.mark.parametrize(
    "toml, field, problem",
    [
        (
            '[controller.position]\nh_s = "0.8"\n',
            "controller.position.h_s",
            "expected a number, got '0.8' (a string)",
        ),
        (
            "[controller.position]\nh_s = true\n",
            "controller.position.h_s",
            "expected a number, got True (a boolean)",
        ),
        (
            "[controller.position]\nzone_mode = 1\n",
            "controller.position.zone_mode",
            "expected a string, got 1",
        ),
        (
            '[controller.attitude]\nrho_s = "0.2"\n',
            "controller.attitude.rho_s",
            "expected a number, got '0.2' (a string)",
        ),
        (
            '[controller.attitude]\ninertia_kg_m2 = ["0.01", 0.01, 0.02]\n',
            "controller.attitude.inertia_kg_m2",
            "expected a list of 3 numbers",
        ),
        ('[failsafe]\ntelemetry_timeout_s = "0.5"\n', "failsafe.telemetry_timeout_s", "expected a number"),
        ('[takeoff]\nclimb_speed_m_s = "1"\n', "takeoff.climb_speed_m_s", "expected a number"),
    ],
)
def test_a_value_of_the_wrong_type_names_its_key(tmp_path, toml, field, problem):
    """Each wrongly typed value: ConfigError whose field is '<file>: <dotted key>' and whose
    problem says what type was expected and what was given."""
    path = tmp_path / "run.toml"
    path.write_text(toml)
    with pytest.raises(ConfigError) as err:
        load_run_config(path)
    assert err.value.field == f"{path}: {field}"
    assert err.value.problem.startswith(problem)


def test_whole_numbers_are_numbers(tmp_path):
    """An int where a float belongs is accepted as that number (h_s = 1 -> 1.0)."""
    path = tmp_path / "run.toml"
    path.write_text("[controller.position]\nh_s = 1\n[failsafe]\ntelemetry_timeout_s = 2\n")
    cfg = load_run_config(path)
    assert cfg.controller.position.h_s == 1.0 and cfg.failsafe.telemetry_timeout_s == 2.0


def test_run_with_a_quoted_number_exits_2_with_one_line(tmp_path, capsys):
    """`offboard run --config` with h_s = "0.8": exit 2 before any connection, one stderr line
    naming the key and the fix."""
    path = tmp_path / "run.toml"
    path.write_text('[controller.position]\nh_s = "0.8"\n')
    assert main(["run", "--mission", "default", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"offboard run: error: {path}: controller.position.h_s: expected a number, got '0.8' (a string) "
        "(write a number without quotes, e.g. h_s = 0.8)"
    ]
