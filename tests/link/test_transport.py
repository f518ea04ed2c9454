"""The UDP transport on loopback: parsing, per-system peer latching, the .tlog, bind errors.

Evidence: an independent MAVLink endpoint (a plain socket with pymavlink's own encoder) on the
other side, and pymavlink's mavutil log reader (what MAVExplorer uses) for the .tlog."""

import socket
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from offboard.errors import LinkError
from offboard.link import messages
from offboard.link.address import ConnectionSpec
from offboard.link.transport import MavlinkTransport


def peer(sysid):
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(2.0)
    return s, mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)


def hb(enc):
    return mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(enc)


def poll_until(t, n, timeout_s=2.0):
    out, end = [], time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < end:
        out += t.poll(0.05)
    return out


@pytest.fixture
def transport(tmp_path):
    t = MavlinkTransport(ConnectionSpec("udpin", "127.0.0.1", 0), tlog_path=tmp_path / "x.tlog")
    try:
        yield t
    finally:
        t.close()


def test_two_messages_in_one_datagram_are_both_parsed(transport):
    """PX4 packs several messages per datagram: both come out, in order, same receipt time."""
    s, enc = peer(1)
    port = transport.local_address[1]
    q = mavlink2.MAVLink_attitude_quaternion_message(5, 1, 0, 0, 0, 0, 0, 0).pack(enc)
    p = mavlink2.MAVLink_local_position_ned_message(5, 1, 2, 3, 0, 0, 0).pack(enc)
    s.sendto(q + p, ("127.0.0.1", port))
    got = poll_until(transport, 2)
    assert [m.get_type() for m, _ in got] == ["ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"]
    assert got[0][1] == got[1][1]
    s.close()


def test_sends_go_only_to_the_target_system(transport):
    """Two systems send to the listening port; after set_target(1) our messages reach system 1's
    address only."""
    a, enc_a = peer(1)
    b, enc_b = peer(2)
    port = transport.local_address[1]
    a.sendto(hb(enc_a), ("127.0.0.1", port))
    poll_until(transport, 1)
    b.sendto(hb(enc_b), ("127.0.0.1", port))
    poll_until(transport, 1)
    transport.set_target(1)
    transport.send(messages.heartbeat())
    data, _ = a.recvfrom(1024)
    assert mavlink2.MAVLink(None).parse_buffer(data)[0].get_type() == "HEARTBEAT"
    b.settimeout(0.3)
    with pytest.raises(socket.timeout):
        b.recvfrom(1024)
    a.close()
    b.close()


def test_tlog_opens_with_mavutil(tmp_path):
    """The .tlog holds received and sent messages in order and pymavlink's log reader (the one
    MAVExplorer uses) reads them back with their fields."""
    path = tmp_path / "flight.tlog"
    t = MavlinkTransport(ConnectionSpec("udpin", "127.0.0.1", 0), tlog_path=path)
    s, enc = peer(1)
    s.sendto(hb(enc), ("127.0.0.1", t.local_address[1]))
    poll_until(t, 1)
    t.set_target(1)
    t.send(messages.set_attitude_target(42, 1, 1, (1.0, 0.0, 0.0, 0.0), 0.25))
    t.close()
    s.close()
    log = mavutil.mavlink_connection(str(path))
    first = log.recv_match()
    second = log.recv_match()
    assert first.get_type() == "HEARTBEAT" and first.get_srcSystem() == 1
    assert second.get_type() == "SET_ATTITUDE_TARGET"
    assert (second.time_boot_ms, second.thrust, second.type_mask) == (42, 0.25, 7)
    assert second.get_srcSystem() == 254 and second.get_srcComponent() == 191
    assert log.recv_match() is None


def test_port_in_use_is_a_clear_error(transport):
    """Listening on a port someone holds: LinkError naming the port and the usual culprits."""
    port = transport.local_address[1]
    with pytest.raises(LinkError) as info:
        MavlinkTransport(ConnectionSpec("udpin", "127.0.0.1", port))
    assert str(info.value) == (
        f"cannot listen on 127.0.0.1:{port}: the port is in use (QGroundControl, MAVProxy or "
        "another offboard program may hold it; stop it or pick another port)"
    )


def test_udpout_sends_to_the_fixed_address():
    """udpout: the first message goes to the given address before anything was heard."""
    s, _ = peer(1)
    t = MavlinkTransport(ConnectionSpec("udpout", "127.0.0.1", s.getsockname()[1]))
    try:
        t.send(messages.heartbeat())
        data, _ = s.recvfrom(1024)
        assert mavlink2.MAVLink(None).parse_buffer(data)[0].type == 18
    finally:
        t.close()
        s.close()


def test_tcp_client_to_server():
    """tcpin and tcp: a client connects to the listening daemon side; bytes flow both ways."""
    import threading

    srv_holder = {}
    probe = socket.socket()
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()

    def serve():
        srv_holder["t"] = MavlinkTransport(ConnectionSpec("tcpin", "127.0.0.1", port), connect_timeout_s=5.0)

    th = threading.Thread(target=serve)
    th.start()
    client, deadline = None, time.monotonic() + 5.0
    while client is None:  # the server thread may not be listening yet: bounded retries
        try:
            client = MavlinkTransport(
                ConnectionSpec("tcp", "127.0.0.1", port), source_system=1, source_component=1
            )
        except LinkError:
            if time.monotonic() > deadline:
                raise
            th.join(0.05)
    th.join(5.0)
    server = srv_holder["t"]
    try:
        client.send(mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
        got = poll_until(server, 1)
        assert [(m.get_type(), m.get_srcSystem()) for m, _ in got] == [("HEARTBEAT", 1)]
    finally:
        client.close()
        server.close()


def test_message_filter_decodes_only_wanted_ids(tmp_path):
    """With a filter {32}: of ATTITUDE + ATTITUDE_QUATERNION + LOCAL_POSITION_NED in one datagram
    only LOCAL_POSITION_NED is decoded (2 skipped); all three are in the .tlog; a wanted frame
    with a broken CRC is counted bad, not returned."""
    path = tmp_path / "f.tlog"
    t = MavlinkTransport(ConnectionSpec("udpin", "127.0.0.1", 0), tlog_path=path)
    t.set_message_filter({32})
    s, enc = peer(1)
    att = mavlink2.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0, 0, 0).pack(enc)
    q = mavlink2.MAVLink_attitude_quaternion_message(5, 1, 0, 0, 0, 0, 0, 0).pack(enc)
    p = mavlink2.MAVLink_local_position_ned_message(5, 1, 2, 3, 0, 0, 0).pack(enc)
    bad = bytearray(mavlink2.MAVLink_local_position_ned_message(6, 1, 2, 3, 0, 0, 0).pack(enc))
    bad[-1] ^= 0xFF
    s.sendto(att + q + p + bytes(bad), ("127.0.0.1", t.local_address[1]))
    got = poll_until(t, 1)
    assert [(m.get_type(), m.x) for m, _ in got] == [("LOCAL_POSITION_NED", 1.0)]
    assert (t.skipped, t.bad_packets) == (2, 1)
    t.close()
    s.close()
    log = mavutil.mavlink_connection(str(path))
    kinds = []
    while (m := log.recv_match()) is not None:
        kinds.append(m.get_type())
    assert kinds[:3] == ["ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"]


def test_serial_over_a_pty():
    """serial: a pseudo-terminal stands in for the autopilot's USB port: bytes written on the
    master side are parsed (split across two writes), and our messages come out on it."""
    import os

    master, slave = os.openpty()
    name = os.ttyname(slave)
    t = MavlinkTransport(ConnectionSpec("serial", device=name, baud=921600))
    try:
        enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        frame = hb(enc)
        os.write(master, frame[:5])
        assert t.poll(0.05) == []
        os.write(master, frame[5:])
        got = poll_until(t, 1)
        assert [(m.get_type(), m.get_srcSystem()) for m, _ in got] == [("HEARTBEAT", 1)]
        t.send(messages.heartbeat())
        data = os.read(master, 1024)
        assert mavlink2.MAVLink(None).parse_buffer(data)[0].type == 18
    finally:
        t.close()
        os.close(master)
        os.close(slave)


def test_serial_missing_device_is_a_clear_error():
    """A serial device that does not exist: LinkError naming it and what to check."""
    with pytest.raises(LinkError) as info:
        MavlinkTransport(ConnectionSpec("serial", device="/dev/does-not-exist", baud=57600))
    assert str(info.value) == (
        "cannot open /dev/does-not-exist: No such file or directory "
        "(check the device name and that you may use it, e.g. the "
        "dialout group)"
    )
