"""`offboard campaign --engine ray` beside a cluster started with the `ray start` command line,
as a user would start one (Ray >= 2.61: every cluster requires a token, made beforehand with
`ray get-auth-token --generate`).

The cluster runs with its own HOME (its token in HOME/.ray/auth_token), its own --temp-dir (so
no other Ray client on the machine finds it) and 1 CPU; the test stops exactly the processes it
started (those whose command line names its temp dir), with a timeout. Evidence: the campaign's
own summary line (how many CPUs the cluster it used has: 1 for the started one, --workers for
one of its own), its exit code and stderr."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

from offboard.cli import main
from tests.ports import free_udp_port

pytest.importorskip("ray")
pytestmark = pytest.mark.e2e

VENV_BIN = Path(sys.executable).parent
RAY = str(VENV_BIN / "ray")
CAMPAIGN = [
    "campaign",
    "hover_step",
    "--engine",
    "ray",
    "--seeds",
    "2",
    "--duration",
    "2",
    "--dynamics",
    "rigid",
]


def _ray(args: list[str], home: Path, timeout_s: float = 120.0) -> subprocess.CompletedProcess:
    env = {**os.environ, "HOME": str(home), "RAY_USAGE_STATS_ENABLED": "0"}
    env.pop("RAY_ADDRESS", None)
    return subprocess.run([RAY, *args], env=env, capture_output=True, text=True, timeout=timeout_s)


def _pids_naming(text: str) -> list[int]:
    pids = []
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if text in cmd:
                pids.append(int(proc.name))
    return pids


def _stop(temp_dir: str, timeout_s: float = 15.0) -> None:
    """SIGTERM the cluster's processes (found by their temp dir), SIGKILL what is left after
    `timeout_s`."""
    for sig, wait_s in ((signal.SIGTERM, timeout_s), (signal.SIGKILL, 5.0)):
        for pid in _pids_naming(temp_dir):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait_s
        while _pids_naming(temp_dir) and time.monotonic() < deadline:
            time.sleep(0.2)
        if not _pids_naming(temp_dir):
            return


@pytest.fixture(scope="module")
def started_cluster():
    """(address, HOME holding its token) of a 1-CPU head started with `ray start --head`."""
    root = Path(tempfile.mkdtemp(prefix="rs", dir="/tmp"))  # short: Ray's socket paths
    home, temp_dir = root / "home", str(root / "ray")
    home.mkdir()
    port = free_udp_port()
    try:
        gen = _ray(["get-auth-token", "--generate"], home)
        assert gen.returncode == 0, gen.stderr
        start = _ray(
            [
                "start",
                "--head",
                f"--port={port}",
                "--node-ip-address=127.0.0.1",
                f"--temp-dir={temp_dir}",
                "--num-cpus=1",
                "--include-dashboard=false",
                "--disable-usage-stats",
            ],
            home,
        )
        assert start.returncode == 0, start.stdout + start.stderr
        yield f"127.0.0.1:{port}", home
    finally:
        _stop(temp_dir)
        shutil.rmtree(root, ignore_errors=True)


def _campaign_cli(args: list[str], home: Path, out: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "HOME": str(home)}
    env.pop("RAY_ADDRESS", None)
    return subprocess.run(
        [sys.executable, "-m", "offboard.cli", *CAMPAIGN, *args, "--out", str(out), "--quiet"],
        env=env,
        capture_output=True,
        text=True,
        timeout=240,
    )


@pytest.mark.timeout(300)
def test_without_address_it_starts_its_own_cluster_beside_a_running_one(
    started_cluster, tmp_path, monkeypatch, capsys
):
    """RAY_ADDRESS names the started 1-CPU cluster (what a bare ray.init() would join); the
    campaign without --address runs on a cluster of its own with --workers 2 CPUs: exit 0,
    '2 runs, 2 completed ... on 2 workers (ray engine)'."""
    address, _home = started_cluster
    monkeypatch.setenv("RAY_ADDRESS", address)
    code = main([*CAMPAIGN, "--workers", "2", "--out", str(tmp_path), "--quiet"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "2 runs, 2 completed" in out.out and "on 2 workers (ray engine)" in out.out, out.out


@pytest.mark.timeout(300)
def test_with_address_it_joins_the_started_cluster(started_cluster, tmp_path):
    """`--address HOST:PORT` with the cluster's token in HOME: exit 0, the runs done on the
    started cluster ('on 1 workers': its 1 CPU, not --workers 2)."""
    address, home = started_cluster
    run = _campaign_cli(["--address", address, "--workers", "2"], home, tmp_path)
    assert run.returncode == 0, run.stderr
    assert "2 runs, 2 completed" in run.stdout and "on 1 workers (ray engine)" in run.stdout, run.stdout


@pytest.mark.timeout(120)
def test_a_cluster_refusing_the_client_is_a_one_line_config_error(started_cluster, tmp_path):
    """`--address` with another token in HOME (`ray get-auth-token --generate` there): exit 2
    and one stderr line naming --address, the refusal and the fix (`ray get-auth-token`)."""
    address, _home = started_cluster
    other = tmp_path / "other-home"
    other.mkdir()
    assert _ray(["get-auth-token", "--generate"], other).returncode == 0
    run = _campaign_cli(["--address", address], other, tmp_path / "out")
    assert run.returncode == 2, run.stdout + run.stderr
    errors = [ln for ln in run.stderr.splitlines() if ln.startswith("offboard campaign: error:")]
    assert len(errors) == 1, run.stderr
    assert errors[0].startswith(
        f"offboard campaign: error: --address: the Ray cluster at {address} refused this client"
    )
    assert "ray get-auth-token" in errors[0]
