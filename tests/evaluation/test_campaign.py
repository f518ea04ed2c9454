"""The campaign engine: expansion, parallel execution in worker processes, aggregation."""

from __future__ import annotations

import os

import pytest

from offboard.errors import ConfigError
from offboard.evaluation.campaign import (
    RunSpec,
    aggregate,
    campaign_tables,
    expand,
    parse_grid,
    parse_seeds,
    run_campaign,
    spec_key,
)
from tests.evaluation._workers import cpu_worker, fake_worker


def test_parse_seeds_forms():
    """Count, half-open range and list."""
    assert parse_seeds("3") == [0, 1, 2]
    assert parse_seeds("5:8") == [5, 6, 7]
    assert parse_seeds("1,4,9") == [1, 4, 9]


def test_parse_seeds_rejects_garbage_naming_the_option():
    """A non-number is a ConfigError naming --seeds."""
    with pytest.raises(ConfigError, match=r"^--seeds: cannot read 'x'"):
        parse_seeds("x")


def test_grid_is_the_cartesian_product():
    """2 x 1 values -> 2 override tuples, in order."""
    assert parse_grid(["h_s=0.5,0.7", "rho_s=0.2"]) == [
        (("h_s", 0.5), ("rho_s", 0.2)),
        (("h_s", 0.7), ("rho_s", 0.2)),
    ]
    assert parse_grid([]) == [()]


def test_expand_counts_every_combination():
    """2 missions x 2 controllers x 3 seeds = 12 specs, seeds innermost."""
    specs = expand(["a", "b"], ["predictive", "smpc"], [0, 1, 2])
    assert len(specs) == 12
    assert [s.seed for s in specs[:3]] == [0, 1, 2]
    assert specs[3].controller == "smpc"


def test_aggregate_matches_hand_computation():
    """Seeds 0..4 (worker: rmse = seed/10): mean 0.2, median 0.2, max 0.4; clearance worst
    1 - 4 = -3; violation 3 x 0.5 s; seed 3 not completed; worst torque 0.2."""
    specs = expand(["m"], ["c"], range(5))
    rows = aggregate((s, fake_worker(s)) for s in specs)
    assert len(rows) == 1
    r = rows[0]
    assert r["runs"] == 5 and r["completed"] == 4
    assert r["rmse_mean_m"] == pytest.approx(0.2)
    assert r["rmse_median_m"] == pytest.approx(0.2)
    assert r["rmse_p95_m"] == pytest.approx(0.38)
    assert r["rmse_max_m"] == pytest.approx(0.4)
    assert r["min_clearance_m"] == -3.0
    assert r["zone_violation_s"] == 1.5
    assert r["max_abs_torque_nm"] == pytest.approx(0.2)


def test_parallel_run_uses_worker_processes_and_keeps_order():
    """Two spawned workers: every report comes back in spec order, from processes other than
    this one; a run that raises becomes a not-completed report naming the exception."""
    import os

    specs = expand(["m"], ["c"], [0, 1, 2, 99])
    seen = []
    res = run_campaign(specs, workers=2, worker=fake_worker, on_done=lambda d, n: seen.append(d))
    assert [r["seed"] for r in res.reports] == [0, 1, 2, 99]
    assert all(r["pid"] != os.getpid() for r in res.reports[:3])
    assert res.reports[3]["completed"] is False
    assert res.reports[3]["exit_reason"] == "error: RuntimeError: boom"
    assert seen == [1, 2, 3, 4]


def test_tables_have_one_line_per_group():
    """Text and Markdown tables: header, separator and one row per group."""
    specs = expand(["m"], ["c", "d"], range(2))
    text, md = campaign_tables(aggregate((s, fake_worker(s)) for s in specs))
    assert len(text.splitlines()) == 4
    assert len(md.splitlines()) == 4
    assert md.splitlines()[2].startswith("| m | c | default | - | 2 | 2 |")


def test_runspec_group_key_ignores_seed():
    """Runs that differ only by seed share a group."""
    assert RunSpec("m", seed=1).group_key() == RunSpec("m", seed=2).group_key()


def test_gcs_streams_is_not_part_of_a_runs_key():
    """--no-gcs-streams changes how fast a run flies, not its report: a run's key (what
    --resume matches) is the same either way, while any flight input (here the seed) changes
    it; the campaign's flag reaches every spec."""
    assert spec_key(RunSpec("default", seed=4)) == spec_key(RunSpec("default", seed=4, gcs_streams=False))
    assert spec_key(RunSpec("default", seed=4)) != spec_key(RunSpec("default", seed=5))
    specs = expand(["default", "encounters"], ["predictive"], [0, 1], gcs_streams=False)
    assert specs and all(s.gcs_streams is False for s in specs)


@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="pinning needs os.sched_setaffinity and at least two allowed CPUs",
)
@pytest.mark.parametrize("pin", [True, False])
def test_local_workers_each_run_on_a_cpu_of_their_own(pin):
    """Two local workers, pinned (the default): each worker's runs use one CPU, the two workers
    different ones (the kernel's mask inside the run); `pin_cpus=False` (--no-pin-cpu) leaves
    every run all the CPUs."""
    specs = expand(["m"], ["c"], list(range(6)))
    res = run_campaign(specs, workers=2, worker=cpu_worker, pin_cpus=pin)
    by_pid: dict[int, set[tuple[int, ...]]] = {}
    for r in res.reports:
        by_pid.setdefault(r["pid"], set()).add(tuple(r["cpus"]))
    assert len(by_pid) == 2
    allowed = tuple(sorted(os.sched_getaffinity(0)))
    if pin:
        masks = [next(iter(m)) for m in by_pid.values()]
        assert all(len(m) == 1 for m in by_pid.values())
        assert all(len(mask) == 1 for mask in masks) and masks[0] != masks[1]
    else:
        assert all(m == {allowed} for m in by_pid.values())


def test_a_ray_task_pins_nothing():
    """A Ray task's runs are placed by the OS: inside the task body `one_cpu` pins nothing and
    the run keeps all the CPUs (the kernel's mask), even in a process that had claimed one."""
    from offboard.evaluation.engines import _ray_entry
    from sitl import affinity

    affinity.claim_worker_cpu(0)
    try:
        report = _ray_entry(cpu_worker, expand(["m"], ["c"], [1])[0], None)
    finally:
        affinity._worker_cpu, affinity._worker_unpinned = None, False
    assert report["cpus"] == sorted(os.sched_getaffinity(0))
