"""`sitl` command line: serving from a fresh start, flags, errors."""

from __future__ import annotations

import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink


def _ports_free(*ports: int) -> bool:
    for p in ports:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind(("127.0.0.1", p))
        except OSError:
            return False
        finally:
            s.close()
    return True


def test_serves_instance_with_px4_ports_and_heartbeats_to_default_remote():
    """`sitl --instance N` binds 14580+N / 18570+N, prints the READY line, and before hearing
    any client sends its heartbeats to 14540+N (PX4's default remote port), sysid N+1."""
    inst = next((i for i in range(60, 90) if _ports_free(14580 + i, 18570 + i, 14540 + i, 14550 + i)), None)
    if inst is None:
        pytest.skip("no free PX4-style port set")
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind(("127.0.0.1", 14540 + inst))
    listener.settimeout(10.0)
    proc = subprocess.Popen(
        [sys.executable, "-m", "sitl.cli", "--instance", str(inst), "--boot-s", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        line = proc.stdout.readline().strip()
        assert (
            line
            == f"SITL READY offboard=127.0.0.1:{14580 + inst} gcs=127.0.0.1:{18570 + inst} sysid={inst + 1}"
        )
        mav = mavlink.MAVLink(None)
        deadline = time.monotonic() + 10.0
        hb = None
        while hb is None and time.monotonic() < deadline:
            for m in mav.parse_buffer(listener.recv(65535)) or []:
                if m.get_type() == "HEARTBEAT":
                    hb = m
        assert hb is not None and hb.get_srcSystem() == inst + 1 and hb.autopilot == 12 and hb.type == 2
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
        listener.close()


def test_help_explains_ports_and_units():
    """--help names the default ports and the units."""
    out = subprocess.run(
        [sys.executable, "-m", "sitl.cli", "--help"], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0
    assert "14580" in out.stdout and "14540" in out.stdout and "SI (m, s, N, N m)" in out.stdout


def test_bad_lockstep_period_is_one_line_error():
    """A lockstep period that is not a whole number of inner steps: one-line error, exit 2."""
    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "sitl.cli",
            "--offboard-port",
            "0",
            "--gcs-port",
            "0",
            "--profile",
            "paper",
            "--lockstep-period-s",
            "0.011",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 2
    assert out.stderr.strip() == (
        "sitl: error: --lockstep-period-s: 0.011 s is not a whole number of inner-loop "
        "steps at 300 Hz (e.g. 0.01 s at 300 Hz (3 steps))"
    )


def test_port_in_use_is_one_line_error():
    """A busy port: one-line error naming the flag and the fix, exit 2."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    try:
        out = subprocess.run(
            [sys.executable, "-m", "sitl.cli", "--offboard-port", str(port), "--gcs-port", "0"],
            capture_output=True,
            text=True,
            timeout=60,
        )
    finally:
        s.close()
    assert out.returncode == 2
    assert out.stderr.startswith(f"sitl: error: --offboard-port: cannot bind UDP 127.0.0.1:{port}: ")
    assert "pick another port or 0 for a free one" in out.stderr
