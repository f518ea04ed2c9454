"""`offboard campaign`: many closed-loop sims in parallel worker processes, one table."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from offboard.errors import ConfigError
from offboard.evaluation.campaign import (
    RunStore,
    campaign_tables,
    expand,
    parse_grid,
    parse_seeds,
    run_campaign,
    write_outputs,
)
from offboard.evaluation.progress import ProgressBar
from sitl.faults import parse_fault_flags


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "campaign",
        help="run many sims (missions x controllers x parameter grid x seeds) in parallel",
        description=(
            "Run `offboard sim` for every combination of MISSION, --controller, --grid and "
            "--seeds, each in a worker process with its own loopback ports (lockstep), and "
            "print one table aggregated over seeds: RMSE mean/p95/max [m], steady-state RMSE "
            "(after 5 s) [m], worst clearance to any no-fly zone [m], time inside zones [s], "
            "worst |torque| [N*m], mean real-time factor."
        ),
    )
    p.add_argument(
        "missions",
        nargs="*",
        default=["default"],
        metavar="MISSION",
        help="bundled mission names, mission files, fleet files (offboard fleet's format: each "
        "run flies the fleet, seeded) or `encounters` (a random 2-4 vehicle encounter drawn from "
        "each seed, offboard.mission.encounters); default: default",
    )
    p.add_argument(
        "--no-deconfliction",
        action="store_true",
        help="fleets: fly them with traffic ignored (to count the losses the law prevents)",
    )
    p.add_argument(
        "--no-gcs-streams",
        action="store_true",
        help="the SITLs' ground-station links (which nothing reads in a campaign) send only "
        "their HEARTBEAT instead of PX4's normal streams: the same runs, faster (not part of "
        "a run's key: --resume takes runs flown either way)",
    )
    p.add_argument(
        "--controller",
        default="predictive",
        metavar="NAMES",
        help="comma-separated controllers (predictive, pid, smpc, linear_mpc, nmpc); default: %(default)s",
    )
    p.add_argument(
        "--preset",
        choices=("default", "idealised", "paper"),
        default=None,
        help="predictive-law parameter preset; default: the one tuned for --profile "
        "(default on px4-sih, idealised on paper)",
    )
    p.add_argument(
        "--seeds",
        default="100",
        metavar="N|A:B|A,B,...",
        help="seeds: a count (100 = 0..99), a range (5:10) or a list; default: %(default)s",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="KEY=V1,V2",
        help="controller parameter values to sweep (repeatable; the product of all "
        "--grid options is run), e.g. --grid h_s=0.5,0.8",
    )
    p.add_argument(
        "--dynamics",
        choices=("jsbsim", "rigid"),
        default="jsbsim",
        help="plant dynamics of single-vehicle missions; default: %(default)s (fleet files and "
        "`encounters` fly the rigid plant, as `offboard fleet` does; the run key and table still "
        "record this value)",
    )
    p.add_argument(
        "--profile",
        choices=("px4-sih", "paper"),
        default=None,
        help="SITL plant profile of every run: px4-sih (PX4's SIH quad-X, 1 kg, drag 1 N "
        "per m/s, PX4's inner loop) or paper (the paper's idealised 1.5 kg plant); "
        "default: px4-sih, paper with --preset paper",
    )
    p.add_argument(
        "--no-disturbances",
        action="store_true",
        help="switch off the paper's disturbances and the gyro noise",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="cut each mission after this many simulated seconds",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes; default: the CPU count (%(default)s)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("campaign-out"),
        metavar="DIR",
        help="write campaign.json (every report) and campaign.md here; default: %(default)s",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="inject a fault in every run (repeatable; the keys of `offboard sim "
        "--fault` / `sitl --fault`, seeded by each run's seed), e.g. --fault "
        "both.loss_pct=10",
    )
    p.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="where the runs execute: local (a process pool of --workers on this "
        "machine) or ray (one Ray task per run; extra 'cluster'); "
        "default: %(default)s",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT|ray://HOST:PORT",
        help="with --engine ray: join this running Ray cluster (`ray start --head`; "
        "auto: the one on this machine); none: start a local cluster of "
        "--workers CPUs for this campaign",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=2,
        metavar="N",
        help="with --engine ray: re-run a task whose worker process died up to N "
        "times, then report the run failed; default: %(default)s",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="reuse the runs already in --out (campaign-runs.jsonl, written as each "
        "run finishes) whose inputs match, and run only the rest",
    )
    p.add_argument(
        "--no-pin-cpu",
        action="store_true",
        help="local engine: let the OS place every run's SITL and daemon (by default each "
        "worker takes one CPU in turn and keeps both ends of its lockstep runs on it: they "
        "take turns, and a hand-off between CPUs costs a wake-up, ~30 us on the 2-core VM); "
        "--engine ray never pins",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    if args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}", "e.g. --workers 2")
    controllers = [c.strip() for c in args.controller.split(",") if c.strip()]
    known = ("predictive", "pid", "smpc", "linear_mpc", "nmpc")
    for c in controllers:
        if c not in known:
            raise ConfigError("--controller", f"unknown controller {c!r}", "choose from " + ", ".join(known))
    if args.fault:  # reject a bad --fault here, once, not in every worker
        parse_fault_flags(args.fault)
    specs = expand(
        args.missions,
        controllers,
        parse_seeds(args.seeds),
        grid=parse_grid(args.grid),
        preset=args.preset,
        dynamics=args.dynamics,
        disturbances=not args.no_disturbances,
        duration_s=args.duration,
        faults=args.fault,
        profile=args.profile,
        deconfliction=not args.no_deconfliction,
        gcs_streams=not args.no_gcs_streams,
    )
    if args.address is not None and args.engine != "ray":
        raise ConfigError(
            "--address",
            "joins a Ray cluster, so it needs --engine ray",
            "add --engine ray, or drop --address",
        )
    store = RunStore(args.out, resume=args.resume)
    n_reused = sum(1 for s in specs if store.get(s) is not None)
    bar = (
        None
        if args.quiet or n_reused == len(specs)
        else ProgressBar(len(specs) - n_reused, "campaign", unit="runs")
    )
    failures = 0

    def on_result(spec, report) -> None:
        nonlocal failures
        if not report.get("completed"):
            failures += 1
            if bar:
                bar.label = f"campaign ({failures} failed)"

    try:
        result = run_campaign(
            specs,
            workers=args.workers,
            engine=args.engine,
            address=args.address,
            max_retries=args.retries,
            store=store,
            on_result=on_result,
            on_done=(lambda d, n: bar.update(d)) if bar else None,
            pin_cpus=not args.no_pin_cpu,
        )
    except KeyboardInterrupt:
        if bar:
            bar.close()
        print(
            f"offboard campaign: the {len(store)} finished runs are in {store.path}; "
            "run the same command with --resume to finish the rest",
            file=sys.stderr,
        )
        raise
    if bar:
        bar.close()
    paths = write_outputs(result, args.out)
    text, _ = campaign_tables(result.rows)
    print(text)
    n_ok = sum(1 for r in result.reports if r.get("completed"))
    reused = f", {result.reused} reused from {store.path}" if result.reused else ""
    files = ", ".join(str(paths[k]) for k in ("json", "markdown", "parquet", "png") if k in paths)
    print(
        f"\n{len(specs)} runs, {n_ok} completed{reused}, {result.wall_time_s:.1f} s wall on "
        f"{result.workers} workers ({result.engine} engine); {files}"
    )
    for why in paths.get("skipped", []):
        print(f"  skipped {why}", file=sys.stderr)
    failed = [r for r in result.reports if not r.get("completed")]
    for r in failed[:5]:
        print(
            f"  not completed: {r.get('mission')} {r.get('controller')} seed {r.get('seed')}: "
            f"{r.get('exit_reason')}",
            file=sys.stderr,
        )
    return 0 if not failed else 1
