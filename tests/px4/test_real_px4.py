"""The daemon on the real PX4: PX4's own SITL with its SIH plant (`pytest -m px4`, with
PX4_SITL_DIR = the build/px4_sitl_default folder of a PX4 checkout built for SITL).

CI has no PX4: these are skipped, with the reason, when PX4_SITL_DIR is unset, and the default
suite deselects them (pyproject's addopts). Each test starts a fresh PX4 (one process per
flight, real time, ~1-2 minutes) and stops it.

Evidence: the real autopilot. Tracking is judged on PX4's own estimate (LOCAL_POSITION_NED, what
PX4 flies on and reports) and on the SIH ground truth (HIL_STATE_QUATERNION on PX4's
ground-station link), never on the daemon's word alone."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offboard.evaluation.campaign import RunSpec
from offboard.evaluation.ground_truth import GroundTruthRecorder, truth_metrics, truth_trace
from offboard.evaluation.px4_run import fly_px4
from offboard.evaluation.px4_sitl import Px4Sitl
from offboard.link.address import parse_connection
from offboard.link.transport import MavlinkTransport
from offboard.mission import load_mission

pytestmark = [pytest.mark.px4, pytest.mark.timeout(600)]

PX4_DIR = os.environ.get("PX4_SITL_DIR")
#: instance 0 unless told: the one PX4's defaults and QGroundControl expect
INSTANCE = int(os.environ.get("PX4_SITL_INSTANCE", "0"))


@pytest.fixture
def px4_dir():
    if not PX4_DIR:
        pytest.skip("PX4_SITL_DIR is not set (the build/px4_sitl_default folder of a PX4 SITL build)")
    return PX4_DIR


def test_circle_tracking_on_the_real_px4(px4_dir, tmp_path):
    """The r 3 m / 2 m/s circle with the default law: completed, steady RMSE against PX4's
    estimate <= 60 mm (the issue's target is 40 mm; the bound leaves room for a loaded machine),
    and the truth keys filled from the SIH ground truth (the truth is within 1 m RMS: EKF2's own
    error is decimetres)."""
    rep = fly_px4(RunSpec(mission="circle"), px4_dir, INSTANCE, log_dir=tmp_path / "run")
    assert rep["completed"], rep["exit_reason"]
    assert rep["rmse_ss_m"] <= 0.060
    assert rep["rmse_ss_truth_m"] is not None and rep["rmse_ss_truth_m"] < 1.0
    assert rep["px4"]["truth_samples"] > 1000


def test_default_mission_completes_with_clearance_on_the_real_px4(px4_dir, tmp_path):
    """The bundled waypoint mission past three no-fly zones: completed, max error <= 0.3 m,
    clearance >= 1.0 m against PX4's estimate, and no zone entered by the true vehicle."""
    rep = fly_px4(RunSpec(mission="default"), px4_dir, INSTANCE, log_dir=tmp_path / "run")
    assert rep["completed"], rep["exit_reason"]
    assert rep["max_error_m"] <= 0.3
    assert rep["min_clearance_m"] >= 1.0
    assert rep["min_clearance_truth_m"] is not None and rep["min_clearance_truth_m"] > 0.0


def test_a_fence_uploaded_to_px4_is_honoured(px4_dir, tmp_path):
    """`offboard upload` puts the default mission and its three zones (as exclusion fences) on
    PX4; `offboard run --mission autopilot` downloads and flies them: exit 0 (landed and
    disarmed), every logged step outside the downloaded fences, and the true vehicle outside
    every zone of the mission file (the fences PX4 holds contain those zones). The mission's
    geofence (an inclusion circle) is left out: with it beside the exclusions PX4 752ecd3d
    reports a geofence violation from take-off and its failsafe holds instead of landing
    (README, "Missions and fences on the autopilot")."""
    text = (
        Path(__file__).resolve().parents[2] / "offboard" / "mission" / "bundled" / "default.toml"
    ).read_text()
    plan = tmp_path / "default-zones.toml"
    plan.write_text(text.split("[geofence]")[0])
    px4 = Px4Sitl(px4_dir, INSTANCE, workdir=tmp_path / "px4")
    px4.start()
    gcs = MavlinkTransport(parse_connection(px4.ports.gcs_url), source_system=250, source_component=190)
    recorder = GroundTruthRecorder(gcs, px4.ports.sysid).start()
    try:
        cli = [sys.executable, "-m", "offboard.cli"]
        up = subprocess.run(
            [*cli, "upload", str(plan), "--connect", px4.ports.offboard_url],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert up.returncode == 0, up.stderr
        run = subprocess.run(
            [
                *cli,
                "run",
                "--connect",
                px4.ports.offboard_url,
                "--mission",
                "autopilot",
                "--arm",
                "--log-dir",
                str(tmp_path / "logs"),
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert run.returncode == 0, run.stderr
    finally:
        samples = recorder.stop()
        gcs.close()
        px4.stop()
    flight = next(Path(tmp_path / "logs").glob("*/flight.csv"))
    rows = list(csv.DictReader(flight.open()))
    mission_rows = [r for r in rows if r["plan"] == "mission"]
    assert mission_rows and min(float(r["clearance_m"]) for r in mission_rows) > 0.0
    zones = tuple(load_mission(str(plan)).zones)
    t = np.array([float(r["t_s"]) for r in mission_rows])
    p = np.array([[float(r[k]) for k in ("p_e_m", "p_n_m", "p_u_m")] for r in mission_rows])
    ref = np.array([[float(r[k]) for k in ("ref_p_e_m", "ref_p_n_m", "ref_p_u_m")] for r in mission_rows])
    takeoff = next(float(r["t_s"]) for r in rows if r["plan"] == "takeoff")
    m = truth_metrics(truth_trace(samples, takeoff), t, ref, p, zones)
    assert m["min_clearance_truth_m"] is not None and m["min_clearance_truth_m"] > 0.0
