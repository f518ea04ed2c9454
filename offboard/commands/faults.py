"""`offboard faults`: run the fault matrix (`offboard.robustness.reliability`) and print it as a Markdown
table (fault, expected behaviour, measured result, pass); `offboard faults fuzz` fires random and
mutated datagrams at both endpoints; `offboard faults soak` runs the long lockstep soak."""

from __future__ import annotations

import argparse
import sys
import time

from offboard.errors import ConfigError
from offboard.evaluation.progress import ProgressBar
from offboard.robustness.fuzz import fuzz_both
from offboard.robustness.reliability import ROWS, markdown
from offboard.robustness.soak import run_soak

HELP = """\
Fault matrix: each row flies the bundled default mission (or part of it) with the daemon against
the bundled SITL over loopback UDP in lockstep, with one fault injected (seeded), and checks the
expected behaviour from the SITL's side of the wire. Prints a Markdown table; exit 0 when every
row passes, 1 otherwise. Rows: """


def add_parser(sub) -> None:
    p = sub.add_parser(
        "faults",
        help="fault matrix, fuzzing and soak of the daemon + SITL",
        description=HELP + ", ".join(ROWS),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "what",
        nargs="?",
        default="matrix",
        choices=("matrix", "fuzz", "soak"),
        help="matrix (default), fuzz (random/mutated datagrams at both endpoints) or soak",
    )
    p.add_argument(
        "--only", action="append", default=[], metavar="ROW", help="run only this matrix row (repeatable)"
    )
    p.add_argument("--count", type=int, default=100_000, help="fuzz: datagrams per endpoint (default 100000)")
    p.add_argument("--seed", type=int, default=0, help="fuzz/soak seed (default 0)")
    p.add_argument(
        "--sim-hours", type=float, default=1.0, help="soak: simulated flight time, hours (default 1)"
    )
    p.set_defaults(func=run)


def run(args) -> int:
    if args.what == "fuzz":
        if args.count <= 0:
            raise ConfigError("--count", f"must be positive, got {args.count}")
        t0 = time.perf_counter()
        report = fuzz_both(args.count, seed=args.seed)
        for line in report.lines():
            print(line)
        print(f"wall {time.perf_counter() - t0:.1f} s")
        return 0 if report.ok else 1
    if args.what == "soak":
        if not (args.sim_hours > 0):
            raise ConfigError("--sim-hours", f"must be positive, got {args.sim_hours}")
        res = run_soak(args.sim_hours * 3600.0, seed=args.seed, progress=sys.stderr)
        for line in res.lines():
            print(line)
        return 0 if res.ok else 1
    names = args.only or list(ROWS)
    bad = [n for n in names if n not in ROWS]
    if bad:
        raise ConfigError("--only", f"unknown row {bad[0]!r}", "known: " + ", ".join(ROWS))
    rows = []
    bar = ProgressBar(len(names), "faults", unit="rows")
    for n in names:
        t0 = time.perf_counter()
        row = ROWS[n]()
        rows.append(row)
        bar.update(len(rows))
        bar.note(f"faults: {n}: {'PASS' if row.passed else 'FAIL'} ({time.perf_counter() - t0:.1f} s)")
    bar.close()
    print(markdown(rows))
    return 0 if all(r.passed for r in rows) else 1
