"""`udpout` reaches an autopilot that answers only once it is addressed.

The SITL's offboard link, like PX4's, sends to a default remote port until it hears a client and
then latches that client's address. Here its default remote is a socket the test holds (the
"sink"), so the daemon on `udpout://` hears nothing until its own HEARTBEAT has reached the
SITL. Evidence: the commands' exit codes and output, the SITL's own latched client address and
mission store, and what the sink (the only place the SITL sends to before it is addressed)
received."""

from __future__ import annotations

import socket
from contextlib import contextmanager

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from offboard.cli import main
from sitl.server import Sitl, SitlConfig

SHORT = """name = "udpout-short"
frame = "enu"
on_complete = "hold"
speed_m_s = 2.0
[[waypoints]]
position_m = [0.0, 0.0, 1.5]
[[waypoints]]
position_m = [2.0, 0.0, 1.5]
"""


def _sink() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    return s


def _drain(sock: socket.socket) -> list[bytes]:
    out = []
    while True:
        try:
            out.append(sock.recv(65535))
        except BlockingIOError:
            return out


@contextmanager
def silent_sitl(clock: str):
    """A SITL on a free port whose default remote is a sink nobody reads: it answers a client
    only once the client has sent it something."""
    sink = _sink()
    sitl = Sitl(
        SitlConfig(
            offboard_port=0,
            offboard_remote_port=sink.getsockname()[1],
            gcs_port=0,
            gcs_remote_port=0,
            clock=clock,
        )
    )
    try:
        sitl.start_thread()
        yield sitl, sink
    finally:
        sitl.stop()
        sink.close()


@pytest.mark.e2e
@pytest.mark.timeout(120)
def test_run_over_udpout_completes_against_a_sitl_that_waits_to_be_addressed(tmp_path, capsys):
    """`offboard run --connect udpout://SITL --arm` (lockstep): exit 0, 'completed: holding'; the
    SITL latched the daemon's address, and until then it had been sending to the sink."""
    mission = tmp_path / "short.toml"
    mission.write_text(SHORT)
    with silent_sitl("lockstep") as (sitl, sink):
        url = f"udpout://127.0.0.1:{sitl.offboard_port}"
        code = main(
            ["run", "--connect", url, "--mission", str(mission), "--arm", "--heartbeat-timeout-s", "5"]
        )
        latched = sitl.offboard.remote
        sink_addr = sink.getsockname()
        to_sink = _drain(sink)
    out = capsys.readouterr()
    assert code == 0, out.err
    assert out.out.startswith("offboard run: completed: holding (AUTO.LOITER)")
    assert latched is not None and latched != sink_addr
    assert to_sink  # the SITL's telemetry went to its default remote before the daemon spoke


@pytest.mark.e2e
@pytest.mark.timeout(60)
def test_upload_over_udpout(capsys):
    """`offboard upload default` over udpout to the waiting SITL (the path `offboard check
    autopilot` and `run --mission autopilot` share: `connect` / `wait_autopilot`): exit 0, and
    the SITL's own mission store holds the uploaded items."""
    with silent_sitl("realtime") as (sitl, _sink_sock):
        url = f"udpout://127.0.0.1:{sitl.offboard_port}"
        code = main(["upload", "default", "--connect", url, "--heartbeat-timeout-s", "5"])
        stored = len(sitl.missions.plans[0])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert out.out.startswith("offboard upload: ")
    assert stored > 0


def test_udpout_announces_at_1hz_and_names_the_listener_in_the_hint(capsys):
    """udpout to a socket that never answers: exit 3 after --heartbeat-timeout-s 1.5 with the
    udpout hint (is anything listening there?, not 'sending to this address'); the silent target
    received the daemon's HEARTBEATs, 2 in 1.5 s (at 0 s and 1 s)."""
    target = _sink()
    try:
        port = target.getsockname()[1]
        code = main(
            [
                "run",
                "--connect",
                f"udpout://127.0.0.1:{port}",
                "--mission",
                "default",
                "--heartbeat-timeout-s",
                "1.5",
            ]
        )
        parser = mavlink2.MAVLink(None)
        got = [m for d in _drain(target) for m in parser.parse_buffer(d) or []]
    finally:
        target.close()
    err = capsys.readouterr().err
    assert code == 3
    assert f"a HEARTBEAT went to 127.0.0.1:{port} every second and nothing answered" in err
    assert "sending to this address" not in err
    assert [m.get_type() for m in got] == ["HEARTBEAT", "HEARTBEAT"]
