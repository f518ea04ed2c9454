"""`offboard tune`: search the predictive controller's parameters (Optuna TPE, seeded)."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from offboard.errors import ConfigError
from offboard.evaluation.engines import open_engine
from offboard.evaluation.progress import ProgressBar
from offboard.evaluation.report import text_table
from offboard.evaluation.tune import config_block, parse_param, parse_require, trials_table, tune


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "tune",
        help="search controller parameters (Optuna TPE) over missions and seeds",
        description=(
            "Search the predictive controller's parameters with Optuna's TPE sampler: each "
            "trial flies every MISSION with --seeds seeds (on --engine local or ray) and scores "
            "the mean of --objective (default: steady-state RMSE, rmse_ss_m); a trial is "
            "feasible only if every run completed with no infeasible control step and meets "
            "every --require rule. Trial 0 is always the preset's defaults (the searched "
            "parameters at their preset values), then --trials sampled trials; the best trial "
            "is never worse than the defaults (ties go to the defaults). Prints a table of the "
            "top trials and, when a trial beat the defaults, its parameters as the [controller] "
            "block of `offboard run --config` (and writes it to --out). When no trial beat the "
            "defaults it says so, keeps the defaults and writes nothing, unless "
            "--write-even-if-worse. The same --seed gives the same search."
        ),
    )
    p.add_argument("missions", nargs="+", metavar="MISSION", help="bundled mission names or mission files")
    p.add_argument(
        "--param",
        action="append",
        default=[],
        metavar="NAME=LOW:HIGH[:log]",
        help="a parameter to search (repeatable), e.g. --param h_s=0.3:1.5 --param "
        "observer_bandwidth_rad_s=0:4 --param barrier_omega_rad_s=0.5:3; "
        "rho_s (the SITL's predictive attitude horizon) acts only with an "
        "inner loop of the paper's law (--profile paper)",
    )
    p.add_argument(
        "--trials",
        type=int,
        default=30,
        help="sampled trials after the defaults (trial 0); default: %(default)s",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=3,
        metavar="K",
        help="seeds 0..K-1 flown by every trial; default: %(default)s",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        metavar="S",
        help="the sampler's seed (same seed, same search); default: %(default)s",
    )
    p.add_argument(
        "--objective",
        default="rmse_ss_m",
        metavar="METRIC",
        help="report metric to optimise (mean over the runs); default: %(default)s",
    )
    p.add_argument(
        "--direction", choices=("minimize", "maximize"), default="minimize", help="default: %(default)s"
    )
    p.add_argument(
        "--require",
        action="append",
        default=[],
        metavar="METRIC>=VALUE",
        help="hard constraint on every run (repeatable; >=, <=, >, <), e.g. --require min_clearance_m>=0",
    )
    p.add_argument(
        "--preset",
        choices=("default", "idealised", "paper"),
        default=None,
        help="the preset the parameters start from; default: the one for --profile",
    )
    p.add_argument(
        "--profile", choices=("px4-sih", "paper"), default=None, help="SITL plant profile; default: px4-sih"
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="cut each mission after this many simulated seconds",
    )
    p.add_argument(
        "--engine",
        choices=("local", "ray"),
        default="local",
        help="where the runs execute (as `offboard campaign`); default: %(default)s",
    )
    p.add_argument(
        "--address",
        default=None,
        metavar="auto|HOST:PORT|ray://HOST:PORT",
        help="with --engine ray: join this running Ray cluster",
    )
    p.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="worker processes (local engine, or a local Ray cluster); default: %(default)s",
    )
    p.add_argument("--top", type=int, default=10, help="rows of the trials table")
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        metavar="FILE.toml",
        help="also write the best [controller] block to this file (only when it beats the "
        "defaults, or with --write-even-if-worse)",
    )
    p.add_argument(
        "--write-even-if-worse",
        action="store_true",
        help="when no trial beat the defaults, print the best searched trial's block anyway "
        "and write it to --out (it is worse than the defaults, or equal to them)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    ranges = [parse_param(t) for t in args.param]
    requires = [parse_require(t) for t in args.require]
    if args.seeds < 1:
        raise ConfigError("--seeds", f"must be >= 1, got {args.seeds}", "e.g. --seeds 3")
    if args.workers < 1:
        raise ConfigError("--workers", f"must be >= 1, got {args.workers}", "e.g. --workers 2")
    total = args.trials + 1  # trial 0: the defaults
    bar = None if args.quiet else ProgressBar(total, "tune", unit="trials")
    count = 0

    def on_trial(t) -> None:
        nonlocal count
        count += 1
        if bar:
            bar.update(count)

    with open_engine(args.engine, args.workers, args.address) as engine:
        result = tune(
            args.missions,
            ranges,
            trials=args.trials,
            seeds=range(args.seeds),
            engine=engine,
            seed=args.seed,
            objective=args.objective,
            direction=args.direction,
            requires=requires,
            preset=args.preset,
            profile=args.profile,
            duration_s=args.duration,
            on_trial=on_trial,
        )
    if bar:
        bar.close()
    headers, rows = trials_table(result, args.top)
    print(text_table(headers, rows))
    best = result.best
    d = result.defaults
    print(
        f"\ndefaults (trial 0): {args.objective} mean "
        + ("-" if d.objective is None else f"{d.objective:.6g}")
        + ("" if d.feasible else f" (infeasible: {d.violations[0] if d.violations else 'no score'})")
    )
    if best is None:
        print(
            "\nno feasible trial: every parameter set violated a constraint (see the table's last column)",
            file=sys.stderr,
        )
        return 1
    chosen = best
    if not result.improved:
        other = result.best_searched
        worse = (
            f"the best searched, trial {other.number} ({args.objective} mean {other.objective:.6g}), "
            "is not better"
            if other is not None and other.objective is not None
            else "no searched trial was feasible"
        )
        print(f"no trial beat the defaults: {worse}; keep the defaults (the preset {result.preset!r}).")
        if not args.write_even_if_worse or other is None:
            if args.out is not None:
                print(f"nothing written to {args.out} (--write-even-if-worse writes the best searched trial)")
            return 0
        chosen = other
        print(f"--write-even-if-worse: trial {other.number}'s block follows, worse than the defaults")
    else:
        print(f"best: trial {best.number}, {args.objective} mean {best.objective:.6g} over {best.runs} runs")
    print()
    block = config_block(result.preset, chosen.params)
    print(block, end="")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(block)
        print(f"\n(written to {args.out}; use it with offboard run --config {args.out})")
    return 0
