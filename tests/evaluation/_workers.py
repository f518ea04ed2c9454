"""Pure workers for the campaign-engine tests (importable by spawned worker processes)."""

from __future__ import annotations

import os


def fake_worker(spec):
    """A deterministic report from the spec alone: rmse = seed / 10, clearance = 1 - seed."""
    if spec.seed == 99:
        raise RuntimeError("boom")
    return {
        "completed": spec.seed != 3,
        "exit_reason": "completed",
        "mission": spec.mission,
        "controller": spec.controller,
        "seed": spec.seed,
        "rmse_m": spec.seed / 10.0,
        "rmse_ss_m": spec.seed / 20.0,
        "min_clearance_m": 1.0 - spec.seed,
        "zone_violation_s": 0.5 if spec.seed > 1 else 0.0,
        "realtime_factor": 10.0,
        "max_abs_torque_nm": [0.1, 0.05 * spec.seed, 0.0],
        "pid": os.getpid(),
    }


def dies_once_worker(spec):
    """Seed 1's first attempt kills its worker process (os._exit, no exception, no report)
    after leaving a marker file at `spec.mission` holding its pid; every other run, and seed 1
    once the marker exists, returns `fake_worker`'s report."""
    from pathlib import Path

    marker = Path(spec.mission)
    if spec.seed == 1 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(17)
    return fake_worker(spec)


def always_dies_worker(spec):
    """Appends a line to `spec.mission` + ".attempts", then kills its worker process."""
    with open(spec.mission + ".attempts", "a") as fh:
        fh.write(f"{os.getpid()}\n")
    os._exit(17)


def mission_echo_worker(spec):
    """The path the worker was given and the text it reads there."""
    from pathlib import Path

    return {
        "completed": True,
        "exit_reason": "completed",
        "mission": spec.mission,
        "seed": spec.seed,
        "text": Path(spec.mission).read_text(),
        "pid": os.getpid(),
    }


def interrupting_worker(spec):
    """`fake_worker`, but seed 2 raises KeyboardInterrupt (as a Ctrl-C would) while the
    environment variable OFFBOARD_TEST_INTERRUPT is 1."""
    if spec.seed == 2 and os.environ.get("OFFBOARD_TEST_INTERRUPT") == "1":
        raise KeyboardInterrupt
    return fake_worker(spec)


def param_worker(spec):
    """A report from the overrides alone: rmse_ss_m = h_s, min_clearance_m = h_s - 0.5 (so the
    smaller h_s, the better the objective, and below 0.5 the run is inside a zone)."""
    h = dict(spec.overrides)["h_s"]
    return {
        "completed": True,
        "exit_reason": "completed",
        "mission": spec.mission,
        "controller": spec.controller,
        "seed": spec.seed,
        "rmse_ss_m": h + spec.seed * 1e-3,
        "min_clearance_m": h - 0.5,
        "infeasible_steps": 0,
    }


def cpu_worker(spec):
    """`fake_worker`'s report plus `cpus`: the CPUs this worker's run may use inside
    `sitl.affinity.one_cpu` as the kernel reports them (after a short wait, so that every worker
    of a small pool gets a run)."""
    import time

    from sitl.affinity import one_cpu

    time.sleep(0.3)
    with one_cpu():
        cpus = sorted(os.sched_getaffinity(0))
    return {**fake_worker(spec), "cpus": cpus}
