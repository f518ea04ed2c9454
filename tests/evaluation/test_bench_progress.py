"""`offboard bench` off a terminal (stderr a pipe, as in CI or `2> log`): its progress still
reaches stderr, as plain lines; --no-progress silences it. Evidence: the stderr bytes of a
separate `offboard bench` process."""

from __future__ import annotations

import subprocess
import sys


def _bench(*extra: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "offboard.cli", "bench", "--steps", "1000", "--case", "update", *extra],
        capture_output=True,
        text=True,
        timeout=120,
    )


def test_bench_progress_goes_to_a_piped_stderr_as_plain_lines():
    """stderr a pipe: exit 0, the 'update' case's progress lines on stderr, the last at 100 %,
    with no carriage return or escape sequence."""
    run = _bench()
    assert run.returncode == 0, run.stderr
    lines = run.stderr.splitlines()
    assert lines and all(ln.startswith("  update [") for ln in lines), run.stderr
    assert lines[-1].endswith("100%  1000/1000 steps")
    assert "\r" not in run.stderr and "\x1b" not in run.stderr


def test_no_progress_keeps_stderr_empty():
    """--no-progress: exit 0 and nothing on stderr."""
    run = _bench("--no-progress")
    assert run.returncode == 0 and run.stderr == ""
