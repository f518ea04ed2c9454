"""`offboard run` on the command line: help, argument errors, and a flight against a separately
started `sitl` process (the issue's "done when" scenario, on free ports and in lockstep).

Evidence: exit codes and messages written out from the documented contract in `offboard run
--help`; the flight is judged by the independent SITL process (exit 0 and its final report)."""

import os
import signal
import subprocess
import sys

import pytest

from offboard.cli import main
from tests.ports import free_udp_port

SHORT = """name = "cli-short"
frame = "enu"
on_complete = "hold"
speed_m_s = 2.0
[[waypoints]]
position_m = [0.0, 0.0, 1.5]
[[waypoints]]
position_m = [2.0, 0.0, 1.5]
"""


def test_help_explains_units_and_exit_codes(capsys):
    """--help lists every option with units and the failsafe exit codes."""
    with pytest.raises(SystemExit) as info:
        main(["run", "--help"])
    assert info.value.code == 0
    out = " ".join(capsys.readouterr().out.split())  # argparse wraps lines
    for text in (
        "--connect URL",
        "default: udpin://0.0.0.0:14540",
        "--mission FILE",
        "--arm",
        "--sysid N",
        "--config FILE",
        "--log-dir DIR",
        "--telemetry-rate-hz HZ",
        "--heartbeat-timeout-s S",
        "--telemetry-timeout-s S",
        "--battery-min-percent PCT",
        "--bench-latency",
        "exit 5",
        "exit 6",
        "exit 0",
        "exit 4",
        "exit 3",
        "exit 2",
        "serial:///dev/ttyACM0:921600",
    ):
        assert text in out, text


def test_bad_connection_string_exit_2(capsys):
    """A bad --connect is one line on stderr naming the fix, exit 2, no traceback."""
    assert main(["run", "--connect", "udpin://0.0.0.0", "--mission", "default"]) == 2
    err = capsys.readouterr().err
    assert err == (
        "offboard run: error: connection 'udpin://0.0.0.0': the port is missing (write udpin://HOST:PORT)\n"
    )


def test_missing_mission_exit_2(capsys):
    """No --mission: exit 2 saying it is required."""
    assert main(["run"]) == 2
    assert capsys.readouterr().err == (
        "offboard run: error: --mission: is required (give a mission file or a bundled name, "
        "e.g. --mission examples/missions/default.toml)\n"
    )


def test_bad_config_key_exit_2(tmp_path, capsys):
    """An unknown key in --config is named with the known ones; exit 2."""
    cfg = tmp_path / "c.toml"
    cfg.write_text("[failsafe]\ntelemetry_timeout = 1.0\n")
    assert main(["run", "--mission", "default", "--config", str(cfg)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        f"offboard run: error: {cfg}: failsafe.telemetry_timeout: unknown key "
        "(known keys: battery_action, battery_debounce_s"
    )


def test_no_autopilot_exit_3(capsys):
    """Nobody sends heartbeats: exit 3 after --heartbeat-timeout-s with the hint."""
    code = main(
        ["run", "--connect", "udpin://127.0.0.1:0", "--mission", "default", "--heartbeat-timeout-s", "0.3"]
    )
    assert code == 3
    assert "no autopilot HEARTBEAT (compid 1, autopilot != INVALID) within 0.3 s" in capsys.readouterr().err


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_run_against_separate_sitl_process_exits_0(tmp_path):
    """`sitl` in its own process, `offboard run --arm` in another: the mission completes (exit 0,
    'completed: holding'), and the logs are written: flight.csv, events.log and a non-empty
    flight.tlog."""
    mission = tmp_path / "short.toml"
    mission.write_text(SHORT)
    port = free_udp_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sitl_out = open(tmp_path / "sitl.out", "w")  # a file, not a pipe nobody reads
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
            "--clock",
            "lockstep",
        ],
        stdout=sitl_out,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
    )
    try:
        run = subprocess.run(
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
            ],
            capture_output=True,
            text=True,
            timeout=60,
            env=env,
        )
    finally:
        sitl_out.close()
        sitl.send_signal(signal.SIGINT)
        try:
            sitl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sitl.kill()
            sitl.wait()
    assert run.returncode == 0, run.stderr + (tmp_path / "sitl.out").read_text()
    assert run.stdout.startswith("offboard run: completed: holding (AUTO.LOITER); flight ")
    (run_dir,) = (tmp_path / "logs").iterdir()
    assert run_dir.name.endswith("-cli-short")
    assert {p.name for p in run_dir.iterdir()} == {"flight.csv", "events.log", "flight.tlog"}
    assert (run_dir / "flight.tlog").stat().st_size > 10_000


LONG = """name = "cli-long"
frame = "enu"
on_complete = "hold"
speed_m_s = 1.0
[[waypoints]]
position_m = [0.0, 0.0, 1.5]
[[waypoints]]
position_m = [30.0, 0.0, 1.5]
"""


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_sigint_in_flight_holds_and_exits_0(tmp_path):
    """SIGINT to `offboard run` during the flight (real-time SITL process): it asks for hold,
    gets the ACK, exits 0 with 'interrupted: stopped by a signal' and no traceback."""
    mission = tmp_path / "long.toml"
    mission.write_text(LONG)
    port = free_udp_port()
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    sitl_out = open(tmp_path / "sitl.out", "w")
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
        ],
        stdout=sitl_out,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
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
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        lines = []
        for line in run.stderr:  # bounded by the test timeout and the daemon's own
            lines.append(line)  # failsafes; -v prints every phase change
            if "phase wait_armed -> flying" in line:
                break
        run.send_signal(signal.SIGINT)
        out, err = run.communicate(timeout=30)
    finally:
        if run.poll() is None:
            run.kill()
            run.wait()
        sitl.send_signal(signal.SIGINT)
        try:
            sitl.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sitl.kill()
            sitl.wait()
        sitl_out.close()
    err = "".join(lines) + err
    assert run.returncode == 0, err
    assert out.startswith("offboard run: interrupted: stopped by a signal; flight ")
    assert "Traceback" not in err
    assert "DO_SET_MODE AUTO.LOITER: ACCEPTED" in err
