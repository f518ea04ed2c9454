"""The real-PX4 suite's bookkeeping (offboard.evaluation.px4_suite) on synthetic rows with known
answers: the comparison table pairs each real row with its px4-sih counterpart (PX4's own
controller with the PX4-style cascade), the targets read the right rows, bad selections and a
missing PX4 build are one-line errors. Flying it is `pytest -m px4` and the README's command."""

import pytest

from offboard.cli import main
from offboard.errors import ConfigError
from offboard.evaluation.px4_suite import (
    comparison_rows,
    px4_commit,
    px4_targets,
    select_controllers,
    select_scenarios,
)
from offboard.evaluation.suite import check_targets

C3, C4, DM = "circle r 3 m, 2 m/s", "circle r 4 m, 4 m/s", "waypoints + zones"


def _rows():
    real = {
        (C3, "predictive"): {"rmse_ss_m": 0.030, "max_error_m": 0.07, "min_clearance_m": None},
        (C3, "PX4 (own controller)"): {"rmse_ss_m": 1.00, "max_error_m": 1.5, "min_clearance_m": None},
        (C4, "predictive"): {"rmse_ss_m": 0.070, "max_error_m": 0.2, "min_clearance_m": None},
        (C4, "PX4 (own controller)"): {"rmse_ss_m": 1.40, "max_error_m": 2.0, "min_clearance_m": None},
        (DM, "predictive"): {
            "completed": True,
            "rmse_ss_m": 0.05,
            "max_error_m": 0.2,
            "min_clearance_m": 1.4,
        },
    }
    sim = {
        (C3, "predictive"): {"rmse_ss_m": 0.027, "max_error_m": 0.06, "min_clearance_m": None},
        (C3, "PX4-style cascade"): {"rmse_ss_m": 0.95, "max_error_m": 1.3, "min_clearance_m": None},
        (C4, "predictive"): {"rmse_ss_m": 0.030, "max_error_m": 0.1, "min_clearance_m": None},
        (DM, "predictive"): {"rmse_ss_m": 0.03, "max_error_m": 0.1, "min_clearance_m": 1.5},
    }
    return real, sim


def test_comparison_pairs_px4s_own_controller_with_the_cascade():
    """PX4 (own controller) on the real PX4 is compared with the PX4-style cascade on px4-sih,
    ratio px4-sih / real; rows without a counterpart are left out."""
    real, sim = _rows()
    rows = {(r[0], r[1], r[2]): r[3:] for r in comparison_rows(real, sim)}
    assert rows[(C3, "PX4 (own controller) vs PX4-style cascade", "RMSE>5s")] == [
        1.00,
        0.95,
        pytest.approx(0.95),
    ]
    assert rows[(C3, "predictive", "RMSE>5s")] == [0.030, 0.027, pytest.approx(0.9)]
    assert not any(k[0] == C4 and k[1].startswith("PX4") for k in rows)


def test_targets_read_the_real_rows_and_the_ratios():
    """r 3 m: 30 mm <= 40 mm met, PX4 own / predictive 33x >= 20 met, px4-sih / real 0.9 met;
    r 4 m: 70 mm > 60 mm missed by 10 mm, px4-sih / real 0.43 < 0.7 missed; the default
    mission's max error ratio 0.5 missed; rows never flown are n/a, not met."""
    real, sim = _rows()
    got = {t["target"]: t for t in check_targets(real, px4_targets(real, sim))}
    assert got[f"{C3}: predictive RMSE>5s [m]"]["met"] is True
    assert got[f"{C3}: PX4 own / predictive RMSE>5s"]["value"] == pytest.approx(1.0 / 0.03)
    assert got[f"{C3}: predictive, px4-sih / real (lower)"]["met"] is True
    r4 = got[f"{C4}: predictive RMSE>5s [m]"]
    assert r4["met"] is False and r4["miss"] == pytest.approx(0.010)
    assert got[f"{C4}: predictive, px4-sih / real (lower)"]["met"] is False
    assert got[f"{DM}: predictive max error, px4-sih / real (lower)"]["value"] == pytest.approx(0.5)
    assert got["head-on 5 m/s: predictive min clearance [m]"]["met"] is None


def test_selections_name_the_unknown_item():
    """--suite-scenarios / --suite-controllers: the first unknown name and the choices."""
    assert [m for _, m in select_scenarios("circle,default")] == ["circle", "default"]
    with pytest.raises(ConfigError, match="--suite-scenarios: unknown scenario 'circel'"):
        select_scenarios("circle,circel")
    with pytest.raises(ConfigError, match="--suite-controllers: unknown controller 'nmpc'"):
        select_controllers("predictive,nmpc")


def test_px4_commit_is_read_from_the_build(tmp_path):
    """The commit comes from PX4's generated build_git_version.h; none without it."""
    h = tmp_path / "src" / "lib" / "version"
    h.mkdir(parents=True)
    (h / "build_git_version.h").write_text('#define PX4_GIT_VERSION_STR "752ecd3d1baddf7f"\\n')
    assert px4_commit(tmp_path) == "752ecd3d1baddf7f"
    assert px4_commit(tmp_path / "nope") is None


def test_cli_without_a_px4_build_is_a_one_line_error(tmp_path, capsys):
    """`offboard bench --suite --px4-sitl FOLDER` with no PX4 in it: exit 2, the flag named;
    `--px4-sitl` without `--suite`: exit 2, says to add it."""
    assert main(["bench", "--suite", "--px4-sitl", str(tmp_path), "--suite-out", str(tmp_path / "o")]) == 2
    assert "--px4-sitl" in capsys.readouterr().err
    assert main(["bench", "--px4-sitl", str(tmp_path)]) == 2
    assert "add --suite" in capsys.readouterr().err
