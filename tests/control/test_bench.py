"""Tests of `offboard bench` (output shape and argument checking; not a timing test)."""

from __future__ import annotations

import re

from offboard.cli import main
from offboard.commands.bench import cache_evictor as bench_cache_evictor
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


def test_cache_eviction_runs_before_every_call_outside_its_timed_interval(monkeypatch):
    """`time_steps(..., between=f)` runs f once before every timed call and charges none of its
    time to the call: with a fake clock that f advances by 1 s and the call by 1 us, every
    sample is 1 us (the warm-up calls run without f)."""
    import offboard.commands.bench as bench

    now = [0]
    monkeypatch.setattr(bench.time, "perf_counter_ns", lambda: now[0])
    calls = []

    def step() -> None:
        now[0] += 1_000
        calls.append("step")

    def evict() -> None:
        now[0] += 1_000_000_000
        calls.append("evict")

    out = bench.time_steps(step, [()], 50, between=evict)
    assert out == [1_000] * 50
    timed = calls[10:]  # after the 10 warm-up calls
    assert timed == ["evict", "step"] * 50


def test_cache_evictor_writes_over_the_whole_buffer():
    """The evictor of N MiB writes one byte in every 64-byte line of N MiB (it touches the
    whole buffer: the CPU caches then hold it instead of the law's code and data)."""
    evict = bench_cache_evictor(2)
    buf = next(c.cell_contents for c in evict.__closure__ if isinstance(c.cell_contents, bytearray))
    assert len(buf) == 2 << 20
    buf[::] = b"\x01" * len(buf)
    evict()
    assert buf[::64] == bytes(len(buf) // 64) and buf[1::64] == b"\x01" * (len(buf) // 64)


def test_bench_rejects_an_eviction_out_of_range(capsys):
    """--evict-mb below 0 is a one-line error naming the flag and the range, exit code 2."""
    assert main(["bench", "--evict-mb", "-1"]) == 2
    assert capsys.readouterr().err.strip() == (
        "offboard bench: error: --evict-mb: -1 MiB is out of range (give 0 to 4096)"
    )
