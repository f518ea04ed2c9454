"""Nothing lost and no traceback: logs survive SIGTERM and a killed peer, a daemon crash leaves a
readable log ending with its reason and one line on stderr; the `sitl` / `offboard run`
signing and fault options reject bad input with one line.

Evidence: the logs are read back with the csv module (an independent reader) and compared with
what the daemon reports it sent (setpoints_sent) or what the SITL received."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time

import pytest

from offboard.daemon.core import Daemon, DaemonOptions
from offboard.link.signing import key_from_passphrase, write_key_file
from tests.ports import free_udp_port

ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}

MISSION = """name = "logs"
frame = "enu"
on_complete = "hold"
speed_m_s = 1.0
[[waypoints]]
position_m = [0.0, 0.0, 1.5]
[[waypoints]]
position_m = [30.0, 0.0, 1.5]
"""


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def _fly_until_flying(tmp_path, sitl_args=(), run_args=()):
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    port = free_udp_port()
    sitl = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl.cli",
            "--offboard-port",
            "0",
            "--offboard-remote-port",
            str(port),
            "--gcs-port",
            "0",
            "--gcs-remote-port",
            "0",
            "--boot-s",
            "0.5",
            *sitl_args,
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=ENV,
    )
    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "offboard.cli",
            "run",
            "--connect",
            f"udpin://127.0.0.1:{port}",
            "--mission",
            str(mission),
            "--arm",
            "--log-dir",
            str(tmp_path / "logs"),
            "-v",
            *run_args,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    for line in run.stderr:  # bounded by the test timeout and the daemon's own failsafes
        if "phase wait_armed -> flying" in line:
            break
    time.sleep(1.0)
    return sitl, run


def _logs(tmp_path):
    (run_dir,) = (tmp_path / "logs").iterdir()
    with open(run_dir / "flight.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    events = (run_dir / "events.log").read_text().splitlines()
    return rows, events


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_sigterm_in_flight_leaves_complete_logs(tmp_path):
    """SIGTERM to `offboard run` in flight: it holds and exits 0; flight.csv holds one row per
    setpoint the summary counts (nothing lost at the end), events.log ends with the exit line."""
    sitl, run = _fly_until_flying(tmp_path)
    try:
        run.send_signal(signal.SIGTERM)
        out, err = run.communicate(timeout=30)
    finally:
        _stop(run)
        _stop(sitl)
    assert run.returncode == 0, err
    assert "interrupted: stopped by a signal" in out
    rows, events = _logs(tmp_path)
    sent = int(out.split(" setpoints")[0].rsplit(" ", 1)[1])
    assert len(rows) == sent
    assert any(e.endswith("exit: interrupted: stopped by a signal") for e in events[-3:])


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_killed_sitl_daemon_fails_safe_with_complete_logs(tmp_path):
    """The SITL process is SIGKILLed in flight: the daemon reports telemetry lost (exit 5, one
    line, no traceback) and flight.csv is complete up to its last sample."""
    sitl, run = _fly_until_flying(tmp_path)
    try:
        sitl.kill()
        sitl.wait(10)
        _out, err = run.communicate(timeout=30)
    finally:
        _stop(run)
        _stop(sitl)
    assert run.returncode == 5
    assert "Traceback" not in err
    assert [l for l in err.splitlines() if l.startswith("offboard run: error:")] == [
        l for l in err.splitlines() if "error: failsafe: telemetry lost" in l
    ]
    rows, events = _logs(tmp_path)
    assert len(rows) > 50
    assert float(rows[-1]["t_s"]) > float(rows[0]["t_s"])
    assert any("failsafe: telemetry lost" in e for e in events)


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_signed_flight_both_sides(tmp_path):
    """`sitl --signing-key K` and `offboard run --signing-key K` (mode 0600, passphrase): they
    fly (reach the flying phase) and the daemon stops on SIGTERM as usual."""
    key = tmp_path / "key"
    write_key_file(key, key_from_passphrase("field test"))
    sitl, run = _fly_until_flying(tmp_path, ("--signing-key", str(key)), ("--signing-key", str(key)))
    try:
        run.send_signal(signal.SIGTERM)
        _out, err = run.communicate(timeout=30)
    finally:
        _stop(run)
        _stop(sitl)
    assert run.returncode == 0, err
    rows, _ = _logs(tmp_path)
    assert len(rows) > 50


def test_daemon_crash_leaves_reason_in_events_log(tmp_path):
    """A bug inside the loop (the link raising RuntimeError) ends `Daemon.run` with the
    exception, and events.log is closed with 'exit: crashed: RuntimeError: boom' last."""

    class BrokenLink:
        def now(self):
            return time.monotonic()

        def poll(self, timeout_s):
            raise RuntimeError("boom")

        def send(self, msg):
            return time.monotonic()

        def set_target(self, sysid):
            pass

        def close(self):
            pass

    from offboard.evaluation.sim import load_sim_mission

    d = Daemon(
        BrokenLink(), load_sim_mission("default"), options=DaemonOptions(log_dir=tmp_path, status_line=False)
    )
    with pytest.raises(RuntimeError):
        d.run()
    lines = (tmp_path / "events.log").read_text().splitlines()
    assert lines[-1].endswith("exit: crashed: RuntimeError: boom")


def test_run_crash_is_one_line_exit_70(monkeypatch, capsys):
    """An unexpected exception in `offboard run` becomes one line 'internal error: ...' and exit
    code 70, not a traceback."""
    import offboard.commands.run as run_cmd
    from offboard.cli import main

    def boom(*a, **k):
        raise RuntimeError("boom")

    monkeypatch.setattr(run_cmd, "run_mission", boom)
    assert main(["run", "--mission", "default", "--connect", "udpin://127.0.0.1:0"]) == 70
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == "offboard run: error: internal error: RuntimeError: boom"


def _cli(args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=60, env=ENV)


def test_key_file_readable_by_others_is_refused_by_both(tmp_path):
    """A 0644 key file: `sitl` and `offboard run` exit 2 with the chmod fix, no traceback, and
    the key never appears in the output."""
    key = tmp_path / "key"
    write_key_file(key, key_from_passphrase("field test"))
    os.chmod(key, 0o644)
    secret = key.read_text().strip()
    expected = f"--signing-key: {key} is accessible by group or others (mode 0644) (chmod 600 {key})"
    s = _cli(["sitl.cli", "--offboard-port", "0", "--gcs-port", "0", "--signing-key", str(key)])
    assert s.returncode == 2 and s.stderr.strip() == f"sitl: error: {expected}"
    r = _cli(
        [
            "offboard.cli",
            "run",
            "--mission",
            "default",
            "--connect",
            "udpin://127.0.0.1:0",
            "--signing-key",
            str(key),
        ]
    )
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1] == f"offboard run: error: {expected}"
    assert secret not in s.stderr + s.stdout + r.stderr + r.stdout


def test_sitl_rejects_a_bad_fault_flag():
    """`sitl --fault both.loss_pct=150` exits 2 with one line naming the field."""
    s = _cli(["sitl.cli", "--offboard-port", "0", "--gcs-port", "0", "--fault", "both.loss_pct=150"])
    assert s.returncode == 2
    assert s.stderr.strip() == "sitl: error: loss_pct: 150.0 is not a percentage (give 0..100)"
