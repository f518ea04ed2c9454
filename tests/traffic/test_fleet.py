"""`offboard fleet`: the fleet file loader and whole fleets in the bundled SITL.

Evidence: the loader against hand-written files (each error names the key); the fleets' outcome
from the plants' truth (the SITLs' rigid-body state, not what the daemons believe) and from an
independent recount of fleet.csv; the same flight with deconfliction off, where the conflicts
are real (the required distance is lost)."""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from pathlib import Path

import pytest

from offboard.cli import main
from offboard.errors import MissionError
from offboard.evaluation.fleet import FleetRun, run_fleet
from offboard.mission.fleet import load_fleet, loads_fleet

REPO = Path(__file__).resolve().parents[2]
FLEETS = REPO / "examples" / "fleets"

MISSION = """
name = "{name}"
frame = "enu"
on_complete = "hold"
speed_m_s = {speed}
[[waypoints]]
position_m = [{x0}, {y0}, 4.0]
[[waypoints]]
position_m = [{x1}, {y1}, 4.0]
"""


def _swap(tmp_path: Path) -> Path:
    """Two vehicles 16 m apart swapping ends of one line at 2.5 m/s, 4 m up."""
    (tmp_path / "a.toml").write_text(MISSION.format(name="a", speed=2.5, x0=-8.0, y0=0.0, x1=8.0, y1=0.0))
    (tmp_path / "b.toml").write_text(MISSION.format(name="b", speed=2.5, x0=8.0, y0=0.0, x1=-8.0, y1=0.0))
    f = tmp_path / "swap.toml"
    f.write_text(
        "separation_m = 3.0\n"
        '[[vehicles]]\nstart_m = [-8.0, 0.0, 0.0]\nmission = "a.toml"\n'
        '[[vehicles]]\nstart_m = [8.0, 0.0, 0.0]\nmission = "b.toml"\n'
    )
    return f


def test_missions_are_moved_into_each_vehicles_frame(tmp_path):
    """Vehicle b stands at (8, 0): its mission's first waypoint (8, 0, 4) in the fleet frame is
    (0, 0, 4) in its own frame, its last (-8, 0, 4) is (-16, 0, 4)."""
    fleet = load_fleet(_swap(tmp_path))
    b = fleet.vehicles[1]
    wps = [w.position_enu_m for w in b.mission.waypoints]
    assert wps[0] == pytest.approx((0.0, 0.0, 4.0)) and wps[-1] == pytest.approx((-16.0, 0.0, 4.0))
    assert [v.name for v in fleet.vehicles] == ["a", "b"]


@pytest.mark.parametrize(
    "text, key",
    [
        ("separation_m = 3.0\nspeed = 2\n[[vehicles]]\nstart_m = [0,0,0]\nmission = 'a.toml'\n", "speed"),
        ("[[vehicles]]\nstart_m = [0,0,0]\nmission = 'a.toml'\n", "separation_m"),
        ("separation_m = -1\n[[vehicles]]\nstart_m = [0,0,0]\nmission = 'a.toml'\n", "separation_m"),
        ("separation_m = 3\n[[vehicles]]\nstart_m = [0,0]\nmission = 'a.toml'\n", "vehicles[0].start_m"),
        ("separation_m = 3\n[[vehicles]]\nstart_m = [0,0,0]\nmission = 'nope.toml'\n", "vehicles[0].mission"),
        (
            "separation_m = 3\n[[vehicles]]\nstart_m = [0,0,0]\nmission = 'a.toml'\n"
            "[[intruders]]\nstart_m = [0,0,5]\nvelocity_m_s = [0,1,0]\nradius = 1\n",
            "intruders[0].radius",
        ),
    ],
)
def test_a_bad_fleet_file_names_the_key(tmp_path, text, key):
    """Unknown keys, missing keys, bad values, a missing mission file: a MissionError naming the
    key (the mission loader's treatment)."""
    (tmp_path / "a.toml").write_text(MISSION.format(name="a", speed=2.0, x0=0, y0=0, x1=5, y1=0))
    with pytest.raises(MissionError) as exc:
        loads_fleet(text, "f.toml", tmp_path)
    assert f": {key}: " in str(exc.value) or str(exc.value).startswith(f"f.toml: {key}")


def test_the_cli_refuses_a_bad_fleet_file_with_one_line_and_exit_2(tmp_path, capsys):
    """`offboard fleet` on a file with an unknown key: exit 2, one line on stderr naming it."""
    f = tmp_path / "bad.toml"
    f.write_text("separation_m = 3\nvehicle = 1\n")
    assert main(["fleet", str(f), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "vehicle: unknown key" in err[0]


def _recount(csv_path: Path, required_m: float) -> tuple[float, int]:
    """(min distance - required, pair-episodes below it) recomputed from fleet.csv alone."""
    at: dict[str, dict[str, tuple[float, float, float]]] = defaultdict(dict)
    with csv_path.open() as f:
        for row in csv.DictReader(f):
            at[row["t_s"]][row["vehicle"]] = (float(row["e_m"]), float(row["n_m"]), float(row["u_m"]))
    worst, episodes, below = math.inf, 0, False
    for t in sorted(at, key=float):
        ps = list(at[t].values())
        d = min(math.dist(ps[i], ps[j]) for i in range(len(ps)) for j in range(i + 1, len(ps)))
        worst = min(worst, d - required_m)
        if d < required_m and not below:
            episodes += 1
        below = d < required_m
    return worst, episodes


@pytest.mark.e2e
@pytest.mark.timeout(240)
def test_the_symmetric_swap_keeps_separation_and_completes(tmp_path):
    """The head-on swap of two cooperative vehicles (px4-sih): both complete (no deadlock),
    separation_losses 0 and min_margin_m >= 0 from the plants' truth; fleet.csv holds both
    tracks (t_s, vehicle, e_m, n_m, u_m) and recounting it gives the same margin and losses;
    the record and the closest approach end with the flight (sim_time_s: the clock runs on for a
    load-dependent while until the daemons are seen to have stopped, and that tail is not the
    seed's); each delay against its mission flown alone is stated (finite, >= -0.5 s)."""
    fleet = load_fleet(_swap(tmp_path))
    res = run_fleet(fleet, FleetRun(seed=1, log_dir=tmp_path / "logs"))
    rep = res.report
    assert rep["completed"], rep["vehicles"]
    assert rep["separation_losses"] == 0 and rep["min_margin_m"] >= 0.0
    csv_path = tmp_path / "logs" / "fleet.csv"
    with csv_path.open() as f:
        assert next(csv.reader(f)) == ["t_s", "vehicle", "e_m", "n_m", "u_m"]
    worst, episodes = _recount(csv_path, 3.0)
    assert episodes == 0 and worst == pytest.approx(rep["min_margin_m"], abs=1e-3)
    with csv_path.open() as f:
        last_t = max(float(r["t_s"]) for r in csv.DictReader(f))
    assert rep["sim_time_s"] - 0.02 <= last_t <= rep["sim_time_s"] + 1e-6
    assert rep["closest"]["t_s"] <= rep["sim_time_s"]
    for name in ("a", "b"):
        v = rep["vehicles"][name]
        assert v["completed"] and v["delay_s"] is not None and v["delay_s"] > -0.5
        assert (tmp_path / "logs" / name / "flight.csv").exists()


@pytest.mark.e2e
@pytest.mark.timeout(240)
def test_without_deconfliction_the_swap_loses_separation(tmp_path):
    """The same swap with --no-deconfliction (traffic ignored by both daemons): the vehicles fly
    through each other's required distance (at least one loss, margin < 0): the conflict the
    law resolves is real. Through the CLI: exit 1 and the report file."""
    out = tmp_path / "rep.json"
    rc = main(
        ["fleet", str(_swap(tmp_path)), "--no-deconfliction", "--no-solo", "--quiet", "--report", str(out)]
    )
    rep = json.loads(out.read_text())
    assert rc == 1
    assert rep["separation_losses"] >= 1 and rep["min_margin_m"] < 0.0


@pytest.mark.e2e
@pytest.mark.timeout(240)
def test_a_non_cooperative_intruder_head_on_is_avoided(tmp_path):
    """examples/fleets/intruder.toml: an ADS-B intruder (radius 1 m) flying at 4 m/s down the
    vehicle's own line: the vehicle completes, with no loss of separation + radius (truth)."""
    fleet = load_fleet(FLEETS / "intruder.toml")
    rep = run_fleet(fleet, FleetRun(seed=0, solo=False)).report
    assert rep["completed"] and rep["separation_losses"] == 0 and rep["min_margin_m"] >= 0.0
    assert rep["closest"]["pair"] == ["v", "adsb"]


@pytest.mark.e2e
@pytest.mark.timeout(240)
def test_the_same_seed_gives_the_same_fleet_flight(tmp_path):
    """Two runs of the swap with seed 3: identical reports but for the wall-clock fields (one
    lockstep clock for all vehicles, started the same way). The first runs the daemons in
    threads of this process, the second in forked processes of their own and with the SITLs'
    ground links (which nothing reads) silent but for HEARTBEAT: neither changes the flight."""
    f = load_fleet(_swap(tmp_path))
    a = run_fleet(f, FleetRun(seed=3, solo=False, daemons_in="thread")).report
    b = run_fleet(f, FleetRun(seed=3, solo=False, daemons_in="process", gcs_streams=False)).report
    assert a["lockstep_stalls"] == 0  # every period waited for every daemon's setpoint
    for k in ("wall_time_s", "realtime_factor"):
        a.pop(k)
        b.pop(k)
    assert a == b


def test_fleet_cli_passes_its_flags_to_the_run(tmp_path, monkeypatch):
    """`offboard fleet --no-gcs-streams --no-solo --seed 4` reaches `run_fleet` as those
    FleetRun settings (the flight itself is the test above's)."""
    import offboard.commands.fleet as cmd

    seen = []

    def fake(fleet, run, progress=None):
        seen.append(run)
        raise SystemExit(9)

    monkeypatch.setattr(cmd, "run_fleet", fake)
    with pytest.raises(SystemExit):
        main(["fleet", str(_swap(tmp_path)), "--no-gcs-streams", "--no-solo", "--seed", "4", "--quiet"])
    (run,) = seen
    assert (run.gcs_streams, run.solo, run.seed, run.daemons_in) == (False, False, 4, "auto")


@pytest.mark.timeout(120)
@pytest.mark.parametrize("daemons_in", ["thread", "process"])
def test_a_daemon_that_fails_is_reported_not_waited_for(tmp_path, monkeypatch, daemons_in):
    """A daemon that raises (here every run_mission: ValueError) ends the fleet at once with
    each vehicle not completed and the error as its exit reason, from a thread or from a
    forked process (whose error comes back through its pipe)."""
    import offboard.evaluation.fleet as fleet_mod

    def boom(*a, **k):
        raise ValueError("boom")

    monkeypatch.setattr(fleet_mod, "run_mission", boom)
    rep = run_fleet(load_fleet(_swap(tmp_path)), FleetRun(seed=0, solo=False, daemons_in=daemons_in)).report
    assert rep["completed"] is False
    assert {v["exit_reason"] for v in rep["vehicles"].values()} == {"daemon failed: ValueError: boom"}
    assert rep["wall_time_s"] < 30.0


@pytest.mark.timeout(120)
def test_a_daemon_process_that_dies_without_a_word_is_not_waited_for(tmp_path, monkeypatch):
    """A forked daemon that ends without sending anything back (here `os._exit(3)`, as a crash
    of the interpreter would) ends the fleet at once: its pipe's end-of-file is the end the
    clock sees, and the exit code is its exit reason."""
    import os

    import offboard.evaluation.fleet as fleet_mod

    monkeypatch.setattr(fleet_mod, "run_mission", lambda *a, **k: os._exit(3))
    rep = run_fleet(load_fleet(_swap(tmp_path)), FleetRun(seed=0, solo=False, daemons_in="process")).report
    assert rep["completed"] is False
    assert {v["exit_reason"] for v in rep["vehicles"].values()} == {
        "daemon failed: the daemon's process ended without a result (exit code 3)"
    }
    assert rep["wall_time_s"] < 30.0


@pytest.mark.timeout(120)
def test_periods_stepped_on_a_wall_clock_stall_are_counted(tmp_path, monkeypatch):
    """The report's lockstep_stalls counts the periods the clock stepped without every
    daemon's setpoint (it does so after stall_s of wall time, so that a hung daemon does not
    stop the others; those periods depend on the machine, not the seed). Forced here with
    stall_s = 0: the clock no longer waits, and the count is large; a healthy flight's is 0
    (test above)."""
    import offboard.evaluation.fleet as fleet_mod

    serve = fleet_mod.serve_fleet_lockstep
    monkeypatch.setattr(fleet_mod, "serve_fleet_lockstep", lambda *a, **k: serve(*a, stall_s=0.0, **k))
    rep = run_fleet(load_fleet(_swap(tmp_path)), FleetRun(seed=0, solo=False, daemons_in="thread")).report
    assert rep["lockstep_stalls"] > 10


def test_an_encounter_is_drawn_from_its_seed_and_conflicts_by_construction(tmp_path):
    """`encounters`: the same seed gives the same fleet, another seed another; 2-4 vehicles
    whose straight lines (flown alone, at their speeds) come closer than the separation
    somewhere (checked by sampling each line in time: a real conflict for the law)."""
    from offboard.mission.encounters import encounter_fleet, encounter_fleet_text

    assert encounter_fleet_text(5) == encounter_fleet_text(5) != encounter_fleet_text(6)
    for seed in range(5):
        f = encounter_fleet(seed, tmp_path / str(seed))
        assert 2 <= len(f.vehicles) <= 4
        paths = []
        for v in f.vehicles:
            a, b = (w.position_enu_m for w in v.mission.waypoints[-2:])
            s = v.start_m
            a, b = [x + y for x, y in zip(a, s)], [x + y for x, y in zip(b, s)]
            speed = v.mission.waypoints[-1].speed_m_s or 2.0
            paths.append((a, b, math.dist(a, b) / speed))
        closest = min(
            math.dist(
                [p + (q - p) * min(t / ti, 1.0) for p, q in zip(ai, bi)],
                [p + (q - p) * min(t / tj, 1.0) for p, q in zip(aj, bj)],
            )
            for i, (ai, bi, ti) in enumerate(paths)
            for (aj, bj, tj) in paths[i + 1 :]
            for t in [k * 0.1 for k in range(400)]
        )
        assert closest < f.separation_m


@pytest.mark.e2e
@pytest.mark.timeout(300)
def test_a_campaign_takes_fleet_files(tmp_path):
    """`offboard campaign` with a fleet file: the run flies the fleet (both vehicles complete,
    no loss of separation), the table gets the fleet columns, campaign-delays.png is written."""
    out = tmp_path / "camp"
    rc = main(
        ["campaign", str(_swap(tmp_path)), "--seeds", "1", "--workers", "1", "--quiet", "--out", str(out)]
    )
    data = json.loads((out / "campaign.json").read_text())
    assert rc == 0
    (r,) = data["reports"]
    assert r["completed"] and r["separation_losses"] == 0 and r["min_margin_m"] >= 0.0
    assert len(r["delays_s"]) == r["vehicles_n"] == 2
    assert "min margin [m]" in (out / "campaign.md").read_text()
    assert (out / "campaign-delays.png").stat().st_size > 0


def test_fleet_run_rejects_an_unknown_daemon_placement():
    """FleetRun(daemons_in=...) takes auto, process or thread; anything else is a ConfigError
    naming the field and the choices."""
    from offboard.errors import ConfigError

    with pytest.raises(ConfigError, match=r"daemons_in.*auto, process or thread"):
        FleetRun(daemons_in="cluster")
