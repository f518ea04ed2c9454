"""The Ray engine, the per-run store behind --resume, campaign.parquet and campaign.png.

The Ray tests start a real local Ray cluster with 2 worker CPUs in this process (`ray.init`
with address="local", num_cpus=2: a raylet and separate worker processes, not local_mode) once for the module
and stop it at the end (ray.shutdown)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from offboard.cli import main
from offboard.evaluation.campaign import RUNS_FILE, RunStore, expand, run_campaign
from tests.evaluation._workers import (
    always_dies_worker,
    dies_once_worker,
    fake_worker,
    interrupting_worker,
    mission_echo_worker,
)

REPO = Path(__file__).resolve().parents[2]
#: report fields measured on the wall clock: they differ between any two runs (sim_time_s is
#: a flight metric: it ends at the disarm, not when the SITL is stopped)
WALL_CLOCK_KEYS = ("wall_time_s", "realtime_factor", "controller_step_us", "latency_ms")


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray cluster of 2 CPUs; its workers import `tests` from the repository."""
    ray = pytest.importorskip("ray")
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), old) if p)
    # "local": a cluster of its own, never one `ray start` left on the machine
    ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level="warning")
    try:
        yield ray
    finally:
        ray.shutdown()
        if old is None:
            os.environ.pop("PYTHONPATH", None)
        else:
            os.environ["PYTHONPATH"] = old


def _flight_metrics(report: dict) -> dict:
    return {k: v for k, v in report.items() if k not in WALL_CLOCK_KEYS}


def test_ray_engine_gives_the_local_engines_flight_metrics(ray_cluster):
    """A 4-seed default-mission campaign (cut to 6 s) on the Ray cluster and on the local
    process pool: the same runs, from Ray worker processes (pids other than the pool's and this
    one's), with every report field equal except the wall-clock ones. Independent evidence:
    the local engine's reports, from separate spawned processes."""
    specs = expand(["default"], ["predictive"], range(4), duration_s=6.0)
    local = run_campaign(specs, workers=2)
    remote = run_campaign(specs, engine="ray")
    assert remote.engine == "ray" and remote.workers == 2
    assert [r["seed"] for r in remote.reports] == [0, 1, 2, 3]
    assert all(r["completed"] for r in local.reports)
    assert all(r["rmse_ss_m"] is not None for r in local.reports)
    for a, b in zip(local.reports, remote.reports):
        assert _flight_metrics(a) == _flight_metrics(b)
    assert local.rows[0]["rmse_mean_m"] == remote.rows[0]["rmse_mean_m"]


def test_a_worker_that_dies_once_is_retried_and_the_campaign_completes(ray_cluster, tmp_path):
    """Seed 1's first attempt os._exit()s its Ray worker process (the marker file holds that
    process's pid): Ray re-runs the task, seed 1's report comes from another process, and all
    4 runs complete. Independent evidence: the marker's pid, written by the process that died."""
    marker = tmp_path / "died"
    specs = expand([str(marker)], ["c"], range(4))
    res = run_campaign(specs, engine="ray", worker=dies_once_worker, max_retries=2)
    assert marker.exists()
    dead_pid = int(marker.read_text())
    assert [r["seed"] for r in res.reports] == [0, 1, 2, 3]
    assert all(r["exit_reason"] == "completed" for r in res.reports)
    assert res.reports[1]["pid"] != dead_pid
    assert not any(r["exit_reason"].startswith("error") for r in res.reports)


def test_a_run_whose_worker_always_dies_is_reported_failed_after_bounded_retries(ray_cluster, tmp_path):
    """A worker that kills its process every time: 1 + max_retries (= 2) attempts, counted by
    the lines each attempt appended before dying; the run is a not-completed report naming
    Ray's error, and the campaign returns. Independent evidence: the attempts file."""
    mission = str(tmp_path / "always")
    res = run_campaign(expand([mission], ["c"], [0]), engine="ray", worker=always_dies_worker, max_retries=1)
    attempts = Path(mission + ".attempts").read_text().splitlines()
    assert len(attempts) == 2
    report = res.reports[0]
    assert report["completed"] is False
    assert report["exit_reason"].startswith("error: ")
    assert "after 1 retries" in report["exit_reason"]


def test_a_mission_file_travels_as_text(ray_cluster, tmp_path):
    """A mission given as a file reaches the Ray worker as its text, written to a temporary
    file of the same name (a path other than ours): the worker reads the same text. Independent
    evidence: the file's bytes read here."""
    src = tmp_path / "my_mission.toml"
    src.write_text((REPO / "examples/missions/helix.toml").read_text())
    res = run_campaign(expand([str(src)], ["c"], [0]), engine="ray", worker=mission_echo_worker)
    rep = res.reports[0]
    assert rep["text"] == src.read_text()
    assert Path(rep["mission"]).name == "my_mission.toml"
    assert rep["mission"] != str(src)


def test_interrupted_campaign_resumed_equals_an_uninterrupted_one(tmp_path, monkeypatch):
    """One process: seed 2 raises KeyboardInterrupt (a Ctrl-C) and the campaign stops; the runs
    that finished are in campaign-runs.jsonl; the resumed campaign runs only the others, and
    the union equals an uninterrupted campaign of the same specs. Independent evidence: the
    uninterrupted campaign's reports."""
    specs = expand(["m"], ["c"], range(6))
    monkeypatch.setenv("OFFBOARD_TEST_INTERRUPT", "1")
    with pytest.raises(KeyboardInterrupt):
        run_campaign(specs, workers=1, worker=interrupting_worker, store=RunStore(tmp_path, resume=False))
    lines = (tmp_path / RUNS_FILE).read_text().splitlines()
    kept = {json.loads(line)["report"]["seed"] for line in lines}
    assert kept and 2 not in kept and len(kept) < 6
    monkeypatch.setenv("OFFBOARD_TEST_INTERRUPT", "0")
    ran: list[int] = []
    resumed = run_campaign(
        specs,
        workers=1,
        worker=interrupting_worker,
        store=RunStore(tmp_path, resume=True),
        on_result=lambda s, r: ran.append(s.seed),
    )
    assert sorted(ran) == sorted(set(range(6)) - kept)
    assert resumed.reused == len(kept)
    whole = run_campaign(specs, workers=1, worker=fake_worker)
    strip = lambda r: {k: v for k, v in r.items() if k != "pid"}  # noqa: E731
    assert [strip(r) for r in resumed.reports] == [strip(r) for r in whole.reports]


def test_resume_skips_a_torn_line_and_reruns_only_missing_runs(tmp_path):
    """A store holding one run and half a line (a kill mid-write): resume reuses that run,
    ignores the torn line and runs the other two; a run that produced no report (error) is run
    again. Independent evidence: the seeds the resumed campaign ran."""
    specs = expand(["m"], ["c"], [0, 1, 2])
    store = RunStore(tmp_path)
    store.add(specs[0], fake_worker(specs[0]))
    store.add(specs[1], {"completed": False, "exit_reason": "error: WorkerCrashedError: x"})
    with (tmp_path / RUNS_FILE).open("a") as fh:
        fh.write('{"key": "half a li')
    ran: list[int] = []
    res = run_campaign(
        specs,
        workers=1,
        worker=fake_worker,
        store=RunStore(tmp_path, True),
        on_result=lambda s, r: ran.append(s.seed),
    )
    assert sorted(ran) == [1, 2]
    assert res.reused == 1
    assert [r["seed"] for r in res.reports] == [0, 1, 2]


def test_campaign_cli_resume_parquet_and_png(tmp_path, capsys):
    """`offboard campaign` with real sims (3 seeds, 2 s): campaign.parquet opens in pandas with
    one row per run and dotted columns, campaign.png is drawn; after dropping two runs from the
    store, --resume runs only those two and reproduces every flight metric. Independent
    evidence: the first campaign's campaign.json."""
    pd = pytest.importorskip("pandas")
    out = tmp_path / "runs"
    args = [
        "campaign",
        "default",
        "--seeds",
        "3",
        "--duration",
        "2",
        "--workers",
        "2",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(args) == 0
    first = json.loads((out / "campaign.json").read_text())["reports"]
    frame = pd.read_parquet(out / "campaign.parquet")
    assert list(frame["seed"]) == [0, 1, 2]
    assert list(frame["rmse_m"]) == [r["rmse_m"] for r in first]
    assert list(frame["latency_ms.p99"]) == [r["latency_ms"]["p99"] for r in first]
    assert list(frame["mae_axis_m.2"]) == [r["mae_axis_m"][2] for r in first]
    assert "min_clearance_per_zone_m.tower" in frame.columns
    assert (out / "campaign.png").stat().st_size > 10_000
    store = out / RUNS_FILE
    store.write_text(store.read_text().splitlines()[0] + "\n")
    capsys.readouterr()
    assert main(args + ["--resume"]) == 0
    assert "1 reused from" in capsys.readouterr().out
    again = json.loads((out / "campaign.json").read_text())["reports"]
    by_seed = {r["seed"]: _flight_metrics(r) for r in first}
    assert {r["seed"]: _flight_metrics(r) for r in again} == by_seed


def test_address_without_the_ray_engine_is_a_config_error(tmp_path, capsys):
    """--address with the local engine: exit 2, the message names --address and the fix."""
    assert main(["campaign", "--address", "auto", "--out", str(tmp_path)]) == 2
    assert "--address: joins a Ray cluster, so it needs --engine ray" in capsys.readouterr().err
