"""`sitl replay` of the real PX4 SIH record (tests/sitl/data/px4-sih-response.json)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from offboard.errors import ConfigError
from sitl.replay import PX4_YAW_STEP_DEG, load_record, main, replay

RECORD = Path(__file__).parent / "data" / "px4-sih-response.json"
SHARED = Path("/work/shared/px4-sih-response.json")


@pytest.fixture(scope="module")
def record():
    return load_record(RECORD)


@pytest.fixture(scope="module")
def px4(record):
    return replay(record, "px4-sih")


@pytest.fixture(scope="module")
def paper(record):
    return replay(record, "paper")


@pytest.mark.skipif(not SHARED.exists(), reason="no shared original on this machine")
def test_copy_equals_shared_original():
    """Evidence: the shared original the real PX4 wrote; the repo keeps a byte-equal copy."""
    assert RECORD.read_bytes() == SHARED.read_bytes()


def test_px4_sih_yaw_overshoot_matches_px4(px4):
    """Evidence: the real PX4's yaw step in the record (45 deg -> peak ~56 deg): the simulated
    overshoot is within +-10 % of PX4's (PX4's yaw weight, yaw-gain compensation and 2 Hz yaw
    torque filter produce it)."""
    assert 55.0 < px4.px4_yaw_peak_deg < 58.0
    assert px4.yaw_overshoot_ratio == pytest.approx(1.0, abs=0.10)


def test_px4_sih_tracks_the_record(px4):
    """Evidence: the record's att_q / lpn. Regression bounds of what the profile achieves now
    (1.09 deg / 0.284 m/s measured with PX4 752ecd3d's MC_ROLL_P/MC_PITCH_P 4.0, IMU_DGYRO_CUTOFF
    20 Hz)."""
    assert px4.att_rms_deg < 1.25
    assert px4.vel_rms_m_s < 0.31
    assert len(px4.segments) == 11 and all(s.n_att > 50 and s.n_vel > 40 for s in px4.segments)


def test_px4_sih_meets_the_attitude_target(px4):
    """Evidence: the record; the brief's attitude target: overall <= 1.5 deg."""
    assert px4.att_rms_deg <= 1.5


@pytest.mark.xfail(
    reason="not met: the record's velocity carries an unexplained horizontal acceleration of "
    "~0.3-0.5 m/s^2 that wanders over seconds (EKF2's tilt/velocity error; 0.284 m/s measured, "
    "0.105 if it were known per segment, 0.217 with --bias-window-s 1)",
    strict=False,
)
def test_px4_sih_meets_the_velocity_target(px4):
    """Evidence: the record; the brief's velocity target: overall <= 0.15 m/s."""
    assert px4.vel_rms_m_s <= 0.15


def test_yaw0_does_not_depend_on_the_inner_rate(record):
    """Evidence: the record's clock offsets (yaw+45 -0.023 s, yaw0 -0.128 s): rows of yaw+45 that
    land after yaw0's start are superseded, not interleaved; yaw0 scored 2.28 deg at 400 Hz and
    0.2 at 500 Hz before."""
    a = {s.label: s for s in replay(record, "px4-sih", inner_hz=400.0).segments}
    b = {s.label: s for s in replay(record, "px4-sih", inner_hz=500.0).segments}
    assert a["yaw0"].att_rms_deg < 0.4 and b["yaw0"].att_rms_deg < 0.4
    assert abs(a["yaw0"].att_rms_deg - b["yaw0"].att_rms_deg) < 0.1


def test_bias_window_is_causal_and_helps(record, px4):
    """Evidence: the record: the unexplained acceleration estimated from the second before each
    segment (nothing from the segment) lowers the velocity error; attitude is untouched."""
    r = replay(record, "px4-sih", bias_window_s=1.0)
    assert r.vel_rms_m_s < px4.vel_rms_m_s - 0.03
    assert r.att_rms_deg == pytest.approx(px4.att_rms_deg, abs=0.02)


def test_bias_window_out_of_range_is_a_config_error(capsys):
    assert main([str(RECORD), "--bias-window-s", "-1"]) == 2
    assert "--bias-window-s" in capsys.readouterr().err


def test_paper_plant_is_far(px4, paper):
    """Evidence: the record: the idealised plant (no drag, 1.5 kg, predictive inner law) misses
    PX4's velocity by several times more and its yaw overshoot by far more than 10 %."""
    assert paper.vel_rms_m_s > 2.5 * px4.vel_rms_m_s
    assert paper.att_rms_deg > px4.att_rms_deg
    assert abs(paper.yaw_overshoot_ratio - 1.0) > 0.25
    assert paper.yaw_peak_deg > PX4_YAW_STEP_DEG


def test_cli_last_line_and_exit_code(capsys):
    """Evidence: the brief's output contract: exit 0, last line exactly
    'attitude RMS error X deg, velocity RMS error Y m/s'."""
    assert main([str(RECORD), "--profile", "px4-sih"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    words = last.split()
    assert words[:3] == ["attitude", "RMS", "error"] and words[4:9] == [
        "deg,",
        "velocity",
        "RMS",
        "error",
        words[8],
    ]
    assert (
        last == f"attitude RMS error {float(words[3]):.3f} deg, velocity RMS error {float(words[8]):.3f} m/s"
    )


@pytest.mark.parametrize(
    "content,msg",
    [
        (None, "not found"),
        ("{not json", "is not JSON"),
        (json.dumps({"sent": []}), "'sent' is missing or empty"),
        (
            json.dumps(
                {"sent": [[0.0, "roll+10", 1, 0, 0, 0, 0.5]], "att_q": [[0.0, 1, 0, 0]], "lpn": [[0] * 7]}
            ),
            "att_q[0] must be a list of at least 8 values",
        ),
    ],
)
def test_bad_record_is_a_config_error(tmp_path, capsys, content, msg):
    """Evidence: the brief's error contract: ConfigError naming RECORD, exit 2, no traceback."""
    f = tmp_path / "r.json"
    if content is not None:
        f.write_text(content)
    with pytest.raises(ConfigError, match="RECORD"):
        load_record(f)
    assert main([str(f)]) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err
