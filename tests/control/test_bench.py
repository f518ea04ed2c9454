"""Tests of `offboard bench` (output shape and argument checking; not a timing test)."""

from __future__ import annotations

import re

from offboard.cli import main
from offboard.commands.bench import percentile


def test_bench_prints_table(capsys):
    """`offboard bench --steps 1000` exits 0, prints one row per case with median and p99, and,
    stderr not being a terminal, only plain progress lines there, each case's last at 100 %."""
    assert main(["bench", "--steps", "1000"]) == 0
    captured = capsys.readouterr()
    for case in ("update", "outer", "outer4", "inner"):
        assert re.search(rf"^{case}\s+\d+\.\d\d\s+\d+\.\d\d\s+\d+\.\d", captured.out, re.M), captured.out
    assert "1000 steps per case" in captured.out
    assert "garbage collector ON as in flight" in captured.out
    assert re.search(r"^update\s.*\son\s", captured.out, re.M)
    assert re.search(r"^outer\s.*\soff\s", captured.out, re.M)
    err = captured.err.splitlines()
    assert err and all(re.match(r"^  \w+ \[[#.]+\] +\d+%  \d+/1000 steps", ln) for ln in err), err
    for case in ("update", "outer", "outer4", "inner"):
        assert f"  {case} [##############################] 100%  1000/1000 steps" in err


def test_outer4_case_has_three_active_zones_and_four_violated_rows(capsys):
    """The outer4 case reports 1.00 of its states with 3 zone constraints active (its states are
    selected for that; the selection itself re-checks that all 4 zone rows bind u*)."""
    assert main(["bench", "--steps", "1000", "--case", "outer4"]) == 0
    out = capsys.readouterr().out
    assert "outer4: states with 3 zone constraints active: 1.00" in out
    assert "outer4: distinct states cycled: 1000" in out


def test_bench_rejects_too_few_steps(capsys):
    """--steps below 1000 is a one-line error naming the flag, exit code 2."""
    assert main(["bench", "--steps", "10"]) == 2
    assert capsys.readouterr().err.strip() == (
        "offboard bench: error: --steps: 10 is too few (give at least 1000 steps)"
    )


def test_percentile_nearest_rank():
    """Nearest-rank percentiles of 1..100: p50 = 50, p99 = 99, p100 = 100."""
    data = list(range(1, 101))
    assert (percentile(data, 50), percentile(data, 99), percentile(data, 100)) == (50.0, 99.0, 100.0)
