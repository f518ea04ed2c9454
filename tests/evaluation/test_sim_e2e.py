"""`offboard sim` end to end: the bundled SITL and the daemon over loopback UDP in lockstep.

Independent evidence: the SITL's own plant (the torque its actuators applied, its state) and
the mission's reference, compared with physical bounds (torque box 0.2 N m, the mission's zones); the
determinism test compares two independent runs."""

from __future__ import annotations

import json
import math
import os
from types import SimpleNamespace

import pytest

from offboard.cli import main
from offboard.evaluation.report import REPORT_KEYS
from offboard.evaluation.sim import SIM_REPORT_KEYS, SimConfig, run_sim
from offboard.evaluation.sitl_host import PlantRecorder
from sitl.inner_loop import InnerLoop

pytestmark = pytest.mark.e2e

#: report keys that measure the machine (wall clock), not the flight (sim_time_s is not one: it
#: ends at the disarm, `offboard.evaluation.sitl_host.flight_end_s`)
TIMING_KEYS = {"wall_time_s", "realtime_factor", "controller_step_us", "latency_ms"}


def _torque_bound_nm(profile: str) -> tuple[float, float, float]:
    """The largest body torque (FLU magnitudes, N m) the profile's plant can produce."""
    from sitl.profiles import profile_defaults
    from sitl.vehicle import VehicleModel

    m = profile_defaults(profile).get("model", VehicleModel())
    if not m.has_rotors:
        return tuple(m.torque_max_nm)
    rp = 2.0 * m.arm_length_m * m.rotor_thrust_max_n
    return (rp, rp, 2.0 * m.rotor_yaw_torque_max_nm)


def test_torque_bound_comes_from_the_profile():
    """Evidence: sitl.profiles: the paper plant's 0.2 N m box; PX4 SIH (SIH_L_ROLL 0.2 m,
    SIH_T_MAX 5 N, SIH_Q_MAX 0.1 N m): 2.0 / 2.0 / 0.2 N m."""
    assert _torque_bound_nm("paper") == pytest.approx((0.2, 0.2, 0.2))
    assert _torque_bound_nm("px4-sih") == pytest.approx((2.0, 2.0, 0.2))


@pytest.fixture(scope="module")
def default_report(tmp_path_factory):
    """One short `offboard sim` of the bundled default mission (waypoints + 3 zones), 12 s."""
    out = tmp_path_factory.mktemp("sim") / "report.json"
    rc = main(["sim", "default", "--dynamics", "rigid", "--duration", "12", "--quiet", "--report", str(out)])
    return rc, json.loads(out.read_text())


def test_sim_cli_completes_the_default_mission(default_report):
    """Exit code 0 and completed = true: the daemon armed, flew the (cut) mission and landed."""
    rc, rep = default_report
    assert rc == 0
    assert rep["completed"] is True
    assert rep["exit_reason"].startswith("completed")
    assert list(rep) == list(REPORT_KEYS) + list(SIM_REPORT_KEYS)


def test_sim_report_is_within_physical_bounds(default_report):
    """Every key within its bound: tracking error small, clearance >= 0 and no time inside a
    zone, torque within what the report's plant profile can produce (the paper plant's 0.2 N m
    box; px4-sih's rotors: 2 L T_max roll/pitch, 2 Q_max yaw, two rotors full and two off), RMS
    torque <= max torque, timings positive."""
    _, r = default_report
    bound = _torque_bound_nm(r["profile"])
    assert r["mission"] == "default" and r["controller"] == "predictive"
    assert r["dynamics"] == "rigid" and r["seed"] == 0
    assert r["samples"] >= 1100  # 12 s at 100 Hz
    assert 0.0 < r["rmse_m"] < 0.5
    assert r["mse_m2"] == pytest.approx(r["rmse_m"] ** 2)
    assert 0.0 < r["mae_m"] <= r["rmse_m"] <= r["max_error_m"] < 1.5
    assert r["mae_axis_mean_m"] <= r["mae_m"]
    assert 0.0 < r["rmse_ss_m"] < 0.5
    assert r["min_clearance_m"] >= 0.0
    assert set(r["min_clearance_per_zone_m"]) == {"tower", "balloon", "building"}
    assert r["zone_violation_s"] == 0.0
    assert all(0.0 <= t <= b + 1e-9 for t, b in zip(r["max_abs_torque_nm"], bound))
    assert all(0.0 <= e <= m for e, m in zip(r["control_effort"], r["max_abs_torque_nm"]))
    assert r["sim_time_s"] > 12.0 and r["wall_time_s"] > 0.0
    assert r["realtime_factor"] == pytest.approx(r["sim_time_s"] / r["wall_time_s"])
    assert 0.0 < r["controller_step_us"]["median"] <= r["controller_step_us"]["p99"]
    assert 0.0 < r["latency_ms"]["median"] <= r["latency_ms"]["p99"]


def test_same_seed_gives_the_same_report_in_lockstep():
    """Two independent lockstep runs with seed 3: every flight metric identical, the simulated
    time flown included (only the machine's timings may differ)."""
    cfg = SimConfig(mission="hover_step", dynamics="rigid", seed=3, duration_s=4.0)
    a = run_sim(cfg).report.to_dict()
    b = run_sim(cfg).report.to_dict()
    for key in REPORT_KEYS:
        if key not in TIMING_KEYS:
            assert a[key] == b[key], key
    assert a["completed"] and math.isfinite(a["rmse_m"])


def test_plant_applied_torque_stays_within_the_airframe(monkeypatch):
    """Plant side, not the report's (which records what the SITL's inner law commanded): the
    SITL's own Simulation (its inner step watched, wherever `offboard sim` builds it) records the torque its
    actuators applied on every inner step of a short lockstep hover on the default (px4-sih)
    plant: within what the rotors can produce (2 L T_max = 2.0 N m roll/pitch, 2 Q_max =
    0.2 N m yaw, the hand-worked bound above), nothing clamped by the plant, and a flight was
    seen (armed steps, torque actually used)."""
    seen: dict[int, list] = {}  # id(sim) -> [sim, armed steps, max |applied| per FLU axis]
    inner_step = InnerLoop._inner_step

    def watched(sim, left=1):
        n = inner_step(sim, 1)  # one step a call: every step's applied torque seen
        if sim.armed:
            w = seen.setdefault(id(sim), [sim, 0, [0.0, 0.0, 0.0]])
            w[1] += 1
            w[2] = [max(m, abs(t)) for m, t in zip(w[2], sim.torque_applied_flu_nm)]
        return n

    monkeypatch.setattr(InnerLoop, "_inner_step", watched)
    r = run_sim(SimConfig(mission="hover_step", dynamics="rigid", duration_s=3.0), sitl_in="thread")
    assert r.report["completed"] is True and r.report["profile"] == "px4-sih"
    ((sim, armed_steps, max_abs_applied_nm),) = seen.values()
    bound = _torque_bound_nm("px4-sih")
    assert armed_steps > 3 * 300  # 3 s mission + take-off at 300 Hz
    assert all(0.0 < t <= b for t, b in zip(max_abs_applied_nm, bound)), max_abs_applied_nm
    assert sim.saturation.torque_clamped_steps == [0, 0, 0]
    assert sim.saturation.thrust_clamped_steps == 0


def test_smpc_baseline_flies_through_the_same_loop():
    """The SMPC controller behind the daemon: completes a short hover and stays within the
    torque box."""
    r = run_sim(
        SimConfig(mission="hover_step", controller="smpc", dynamics="rigid", duration_s=3.0)
    ).report.to_dict()
    assert r["completed"] is True
    assert r["controller"] == "smpc"
    assert r["rmse_m"] < 0.3
    assert max(r["max_abs_torque_nm"]) <= 0.2 + 1e-9


def test_unknown_override_is_a_one_line_error(capsys):
    """`--set nope=1` exits 2 naming the key and listing the known ones, no traceback."""
    rc = main(["sim", "hover_step", "--set", "nope=1", "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("offboard sim: error: --set nope: not a parameter of the predictive")
    assert "h_s" in err and "Traceback" not in err


def test_campaign_cli_runs_seeds_in_parallel_workers(tmp_path, capsys):
    """`offboard campaign` with 2 seeds on 2 workers: exit 0, one aggregated row with runs = 2 and
    done = 2, and campaign.json holding both reports (seeds 0 and 1)."""
    out = tmp_path / "camp"
    rc = main(
        [
            "campaign",
            "hover_step",
            "--seeds",
            "2",
            "--workers",
            "2",
            "--duration",
            "2",
            "--dynamics",
            "rigid",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert rc == 0
    data = json.loads((out / "campaign.json").read_text())
    assert sorted(r["seed"] for r in data["reports"]) == [0, 1]
    assert all(r["completed"] for r in data["reports"])
    row = (out / "campaign.md").read_text().splitlines()[2]
    assert row.startswith("| hover_step | predictive | default | - | 2 | 2 |")


def test_plant_recorder_records_the_applied_torque_not_the_command():
    """The report's torque columns are what the plant applied (after its own actuator clamp),
    not what the inner law asked for: a sample with a command of 9 N m and 0.1/0.2/0.3 N m
    applied records the latter (exact values), and nothing while disarmed."""
    sim = SimpleNamespace(
        model=SimpleNamespace(thrust_max_n=20.0),
        armed=False,
        t_s=1.5,
        torque_cmd=(9.0, 9.0, 9.0),
        torque_applied_flu_nm=(0.1, 0.2, 0.3),
        state=SimpleNamespace(euler_rad=(0.01, 0.02, 0.03)),
        attitude_setpoint_q_enu_flu=(1.0, 0.0, 0.0, 0.0),
        thrust_setpoint_norm=0.5,
    )
    rec = PlantRecorder(sim)
    sim.after_inner_step(sim)
    assert rec.rows == []
    sim.armed = True
    sim.after_inner_step(sim)
    assert rec.rows == [(1.5, 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, 0.0, 0.0, 0.0, 10.0)]
    # a new setpoint (the recorder converts each one to Euler once): yaw pi/2 from the next row on
    sim.attitude_setpoint_q_enu_flu = (math.sqrt(0.5), 0.0, 0.0, math.sqrt(0.5))
    sim.after_inner_step(sim)
    assert rec.rows[-1][7:10] == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-12)


def test_no_gcs_streams_flies_the_same_flight():
    """`--no-gcs-streams` (SimConfig.gcs_streams=False) changes what the SITL sends to the
    ground-station sink, not the flight: the report of a short px4-sih flight on JSBSim equals
    the default's key for key (every key but the wall-clock ones). Evidence: the same seeded
    flight flown both ways; the flag reached the SITL's config (what that does on the wire:
    tests/sitl/test_server.py)."""
    import offboard.evaluation.sitl_host as host

    seen = []
    make = host._sitl_config

    def spy(config, *a):
        cfg = make(config, *a)
        seen.append(cfg.gcs_streams)
        return cfg

    timing = ("wall", "realtime", "step_us", "latency")
    reports = []
    for gcs in (True, False):
        host_cfg = SimConfig(mission="default", duration_s=6.0, seed=3, gcs_streams=gcs)
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(host, "_sitl_config", spy)
            r = run_sim(host_cfg, sitl_in="thread").report.to_dict()
        reports.append({k: v for k, v in r.items() if not any(t in k for t in timing)})
    assert seen == [True, False]
    assert reports[0]["completed"] is True
    assert reports[0] == reports[1]


@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="pinning needs os.sched_setaffinity and at least two allowed CPUs",
)
def test_lockstep_run_keeps_both_ends_on_one_cpu_and_flies_the_same_flight():
    """A lockstep run (SITL in a thread) keeps the daemon's thread and every thread the run
    started (the SITL's) on one CPU while it flies, gives the caller its CPUs back, and flies the
    same flight as `pin_cpu=False`, key for key but the wall-clock ones. Evidence: the kernel's
    CPU list of each thread (/proc/self/task/<tid>/status), read mid-flight; the unpinned run."""
    import threading

    def kernel_cpus(tid: int) -> str:
        with open(f"/proc/self/task/{tid}/status") as f:
            return next(ln for ln in f if ln.startswith("Cpus_allowed_list:")).split(":")[1].strip()

    before_threads = {t.native_id for t in threading.enumerate()}
    before_mask = os.sched_getaffinity(0)
    masks: list[dict[str, str]] = []

    daemon_tid = threading.get_native_id()  # the daemon flies in the calling thread

    class Spy:
        """The progress bar's place: called by the SITL's recorder (in the calling thread while
        the SITL boots, then in the SITL's thread)."""

        def update(self, t_s: float) -> None:
            if not masks and threading.get_native_id() != daemon_tid:
                started = [t.native_id for t in threading.enumerate() if t.native_id not in before_threads]
                assert threading.get_native_id() in started, "the SITL runs in a thread the run started"
                masks.append({"daemon": kernel_cpus(daemon_tid)})
                masks[0].update({f"started{i}": kernel_cpus(n) for i, n in enumerate(started)})

    cfg = SimConfig(mission="hover_step", dynamics="rigid", seed=3, duration_s=4.0)
    pinned = run_sim(cfg, progress=Spy(), sitl_in="thread").report.to_dict()
    assert os.sched_getaffinity(0) == before_mask
    assert len(masks) == 1 and len(set(masks[0].values())) == 1
    assert masks[0]["daemon"].isdigit() and len(masks[0]) >= 2, masks[0]
    free = run_sim(cfg, sitl_in="thread", pin_cpu=False).report.to_dict()
    assert pinned["completed"]
    assert {k: v for k, v in pinned.items() if k not in TIMING_KEYS} == {
        k: v for k, v in free.items() if k not in TIMING_KEYS
    }
