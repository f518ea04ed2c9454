"""`offboard sim --log-dir DIR`: each run's logs in a directory of their own, DIR/<UTC>-<mission>,
printed at the end, as `offboard run` does.

Evidence: the file system after two runs (two directories, the first run's flight.csv
byte-for-byte as it was) and the path each run printed."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from offboard.cli import main

pytestmark = pytest.mark.e2e


def _sim(log_dir, capsys) -> str:
    code = main(
        ["sim", "hover_step", "--dynamics", "rigid", "--duration", "2", "--quiet", "--log-dir", str(log_dir)]
    )
    err = capsys.readouterr().err
    assert code == 0, err
    (line,) = [ln for ln in err.splitlines() if ln.startswith("offboard sim: logs in ")]
    return line.removeprefix("offboard sim: logs in ")


def test_two_runs_keep_two_log_directories(tmp_path, capsys):
    """Two runs with the same --log-dir: each prints DIR/<YYYYmmddTHHMMSSZ>-hover_step[-N],
    two different directories exist, each with its flight.csv and flight.tlog, and the first
    run's flight.csv is unchanged by the second run."""
    first = Path(_sim(tmp_path, capsys))
    before = (first / "flight.csv").read_bytes()
    second = Path(_sim(tmp_path, capsys))
    assert first != second and first.parent == second.parent == tmp_path
    assert sorted(tmp_path.iterdir()) == sorted([first, second])
    for run_dir in (first, second):
        assert re.fullmatch(r"\d{8}T\d{6}Z-hover_step(-\d+)?", run_dir.name), run_dir.name
        assert {"flight.csv", "flight.tlog"} <= {p.name for p in run_dir.iterdir()}
    assert (first / "flight.csv").read_bytes() == before
