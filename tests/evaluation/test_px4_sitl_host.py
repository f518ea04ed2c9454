"""The real-PX4 process host (offboard.evaluation.px4_sitl) without PX4: a stand-in `bin/px4`
script in a fake build folder prints what PX4 prints and obeys SIGINT as PX4 does, so start,
readiness, the fresh working directory, the port check and the clean stop are exercised here;
flying the real PX4 is `pytest -m px4` (tests/px4)."""

import os
import signal
import socket
import stat
import subprocess
import sys
import textwrap
import threading
from pathlib import Path

import pytest

from offboard.errors import ConfigError, Px4SitlError
from offboard.evaluation.px4_sitl import Px4Ports, Px4Sitl, check_build_dir, main

FAKE_PX4 = """\
#!/usr/bin/env python3
import signal, sys, time, os
args = sys.argv[1:]
open(os.path.join(args[args.index("-w") + 1], "args.txt"), "w").write(" ".join(args) + "\\n" + os.environ.get("PX4_SIM_MODEL", ""))
def stop(*_):
    print("INFO  [px4] Exiting NOW.", flush=True)
    sys.exit(0)
signal.signal(signal.SIGINT, stop)  # before "Ready": a stop may follow it at once (as PX4 does)
print("INFO  [init] SIH simulator", flush=True)
{before_ready}
print("INFO  [commander] Ready for takeoff!", flush=True)
while True:
    time.sleep(0.05)
"""


def make_build(tmp_path, before_ready=""):
    b = tmp_path / "build" / "px4_sitl_default"
    (b / "bin").mkdir(parents=True)
    (b / "etc" / "init.d-posix").mkdir(parents=True)
    exe = b / "bin" / "px4"
    exe.write_text(FAKE_PX4.format(before_ready=textwrap.dedent(before_ready)))
    exe.chmod(exe.stat().st_mode | stat.S_IEXEC)
    return b


def test_start_waits_for_ready_and_stop_ends_the_process(tmp_path):
    """PX4 is started headless with the SIH model in its own working directory, instance 7,
    is running once `start` returns, and is gone after `stop` (exit status 0 from SIGINT)."""
    build = make_build(tmp_path)
    px = Px4Sitl(build, instance=7, workdir=tmp_path / "w")
    px.start()
    try:
        assert px.running
        args, model = (tmp_path / "w" / "args.txt").read_text().splitlines()
        assert args.split()[:4] == ["-d", "-i", "7", "-w"] and model == "sihsim_quadx"
        assert "Ready for takeoff" in (tmp_path / "w" / "px4.log").read_text()
    finally:
        status = px.stop()
    assert status == 0 and not px.running
    assert px.stop() is None  # twice is harmless


def test_a_px4_that_exits_before_ready_is_a_named_error(tmp_path):
    """A PX4 that dies during start-up: Px4SitlError with its last line and the log's path."""
    build = make_build(
        tmp_path, before_ready='print("ERROR [init] simulator_sih failed to start", flush=True); sys.exit(1)'
    )
    with pytest.raises(Px4SitlError, match=r"exited before it was ready.*simulator_sih failed"):
        Px4Sitl(build, instance=5, workdir=tmp_path / "w", ready_timeout_s=10).start()


def test_a_busy_port_is_named_before_anything_starts(tmp_path):
    """Something on the ground-station client port of instance 3 (14553): the error names the
    port and what it is for, and no PX4 was started (no working directory made)."""
    build = make_build(tmp_path)
    ports = Px4Ports(3)
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("0.0.0.0", ports.gcs_client))
    except OSError:
        pytest.skip("port 14553 is taken on this machine")
    try:
        with pytest.raises(Px4SitlError, match=r"UDP 14553 \(the ground-station client's port\)"):
            Px4Sitl(build, instance=3, workdir=tmp_path / "w").start()
        assert not (tmp_path / "w").exists()
    finally:
        s.close()


def test_a_folder_without_px4_is_a_config_error(tmp_path):
    """A folder that is not a SITL build names --px4-sitl and what to give."""
    with pytest.raises(ConfigError, match=r"--px4-sitl.*no executable bin/px4"):
        check_build_dir(tmp_path)
    with pytest.raises(ConfigError, match="not a directory"):
        check_build_dir(tmp_path / "nope")


def test_instance_ports_follow_px4s_romfs():
    """Instance N: offboard 14580+N -> 14540+N, GCS 18570+N -> 14550+N, system id N+1."""
    p = Px4Ports(2)
    assert (p.offboard_px4, p.offboard_client, p.gcs_px4, p.gcs_client, p.sysid) == (
        14582,
        14542,
        18572,
        14552,
        3,
    )
    assert p.offboard_url == "udpin://0.0.0.0:14542"
    assert os.path.basename(p.gcs_url) == "0.0.0.0:14552"


def test_the_script_starts_prints_where_to_connect_and_stops_on_ctrl_c(tmp_path):
    """`scripts/px4-sitl DIR --instance 6`: prints the offboard URL for instance 6 once PX4 is
    ready; SIGINT stops PX4 and the script exits 0, its temporary working directory removed."""
    build = make_build(tmp_path)
    script = Path(__file__).resolve().parents[2] / "scripts" / "px4-sitl"
    # started with SIGINT ignored, as a shell starts a background job: the script must still
    # obey SIGINT (it installs its own handler)
    proc = subprocess.Popen(
        [sys.executable, str(script), str(build), "--instance", "6"],
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN),
    )
    try:
        lines: list[str] = []
        done = threading.Event()

        def read() -> None:
            assert proc.stderr is not None
            for line in proc.stderr:
                lines.append(line)
                if "Ctrl-C stops it" in line:
                    break
            done.set()

        threading.Thread(target=read, daemon=True).start()
        assert done.wait(30), "the script did not say it was ready within 30 s: " + "".join(lines)
        text = "".join(lines)
        assert "udpin://0.0.0.0:14546" in text
        workdir = text.split("PX4's console log: ")[1].split("\n")[0].rsplit("/", 1)[0]
        proc.send_signal(signal.SIGINT)
        _, rest = proc.communicate(timeout=20)
        assert proc.returncode == 0
        assert "stopped (exit status 0)" in rest
        assert not Path(workdir).exists()
    finally:
        if proc.poll() is None:
            proc.terminate()  # SIGTERM: the script stops its PX4 too (SIGKILL would orphan it)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


def test_the_script_names_a_bad_folder_and_exits_2(tmp_path, capsys):
    """A folder without a PX4 build: one line naming DIR and the fix, exit code 2."""
    assert main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("px4-sitl: DIR:") and "bin/px4" in err


def test_a_home_reaches_px4_as_its_px4_home_variables(tmp_path):
    """Px4Sitl(home=...) hands PX4 PX4_HOME_LAT / _LON / _ALT (what PX4's px4-rc.sihsim turns
    into SIH_LOC_LAT0 / _LON0 / _H0), seen by the stand-in PX4 itself; without a home none is
    passed on, even one set in this process's environment; a bad home is a named error."""
    fake = FAKE_PX4.replace(
        '+ os.environ.get("PX4_SIM_MODEL", ""))',
        '+ os.environ.get("PX4_SIM_MODEL", "") + "\\n" + os.environ.get("PX4_HOME_LAT", "-") + ","'
        ' + os.environ.get("PX4_HOME_LON", "-") + "," + os.environ.get("PX4_HOME_ALT", "-"))',
    )
    build = make_build(tmp_path)
    (build / "bin" / "px4").write_text(fake.format(before_ready=""))
    with Px4Sitl(build, instance=8, workdir=tmp_path / "w", home=(47.4, 8.5456, 500.0)):
        home = (tmp_path / "w" / "args.txt").read_text().splitlines()[2]
    assert home == "47.4000000,8.5456000,500.00"
    os.environ["PX4_HOME_LAT"] = "1.0"
    try:
        with Px4Sitl(build, instance=8, workdir=tmp_path / "w2"):
            home = (tmp_path / "w2" / "args.txt").read_text().splitlines()[2]
    finally:
        del os.environ["PX4_HOME_LAT"]
    assert home == "-,-,-"
    with pytest.raises(Px4SitlError, match="home"):
        Px4Sitl(build, home=(95.0, 0.0, 0.0))
