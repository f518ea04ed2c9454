"""The UDP transport on loopback: parsing, per-system peer latching, the .tlog, bind errors.

Evidence: an independent MAVLink endpoint (a plain socket with pymavlink's own encoder) on the
other side, and pymavlink's mavutil log reader (what MAVExplorer uses) for the .tlog."""

import ast
import os
import select
import socket
import threading
import time
from pathlib import Path

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from offboard.errors import LinkError
from offboard.link import messages
from offboard.link import transport as transport_mod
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


def test_before_set_target_sends_follow_the_latest_sender(transport):
    """Until set_target, our messages go to whoever was heard last (even a second address of
    an already known system); set_target then picks the address that system was first heard
    from."""
    a, enc_a = peer(1)
    b, enc_b = peer(1)
    port = transport.local_address[1]
    a.sendto(hb(enc_a), ("127.0.0.1", port))
    poll_until(transport, 1)
    b.sendto(hb(enc_b), ("127.0.0.1", port))
    poll_until(transport, 1)
    transport.send(messages.heartbeat())
    data, _ = b.recvfrom(1024)
    assert mavlink2.MAVLink(None).parse_buffer(data)[0].get_type() == "HEARTBEAT"
    a.settimeout(0.3)
    with pytest.raises(socket.timeout):
        a.recvfrom(1024)
    transport.set_target(1)
    transport.send(messages.heartbeat())
    a.settimeout(2.0)
    data, _ = a.recvfrom(1024)
    assert mavlink2.MAVLink(None).parse_buffer(data)[0].get_type() == "HEARTBEAT"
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


def _read_exactly(fd: int, n: int, timeout_s: float = 2.0) -> bytes:
    """`n` bytes from `fd`, waiting at most `timeout_s` in all."""
    out, end = b"", time.monotonic() + timeout_s
    while len(out) < n:
        left = end - time.monotonic()
        if left <= 0 or not select.select([fd], [], [], left)[0]:
            break
        out += os.read(fd, n - len(out))
    return out


@pytest.fixture
def pty_pair():
    master, slave = os.openpty()
    try:
        yield master, os.ttyname(slave)
    finally:
        os.close(master)
        os.close(slave)


def test_serial_over_a_pty(pty_pair):
    """serial: a pseudo-terminal stands in for the autopilot's USB port: bytes written on the
    master side are parsed (split across two writes), and our messages come out on it."""
    master, name = pty_pair
    t = MavlinkTransport(ConnectionSpec("serial", device=name, baud=921600))
    try:
        enc = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        frame = hb(enc)
        os.write(master, frame[:5])
        assert t.poll(0.05) == []
        os.write(master, frame[5:])
        got = poll_until(t, 1)
        assert [(m.get_type(), m.get_srcSystem()) for m, _ in got] == [("HEARTBEAT", 1)]
        assert bytes(got[0][0].get_msgbuf()) == bytes(frame)
        t.send(messages.heartbeat())
        data = os.read(master, 1024)
        assert mavlink2.MAVLink(None).parse_buffer(data)[0].type == 18
    finally:
        t.close()


def test_serial_frames_arrive_byte_identical_on_a_pty(pty_pair):
    """What the transport sends arrives at the other end of the pty unchanged: a MAVLink frame
    (pymavlink's own bytes) and a run of all 256 byte values (a tty not in raw mode would turn
    0x0a into 0x0d 0x0a, eat 0x11/0x13 as XON/XOFF or 0x03 as an interrupt)."""
    master, name = pty_pair
    t = MavlinkTransport(ConnectionSpec("serial", device=name, baud=57600), source_system=1)
    try:
        msg = mavlink2.MAVLink_statustext_message(6, b"offboard\n\r\x03\x11\x13 pty", 7, 0)
        sent_at = t.send(msg)
        frame = bytes(msg.get_msgbuf())
        assert _read_exactly(master, len(frame) + 1, timeout_s=0.3) == frame and sent_at > 0
        every_byte = bytes(range(256)) * 4
        t.write(every_byte)  # the path MAVLink.send takes
        assert _read_exactly(master, len(every_byte)) == every_byte
    finally:
        t.close()


class _TrickleSerial:
    """A fake pyserial port that takes at most `per_write` bytes per write (a short write)."""

    timeout = 0.0
    in_waiting = 0

    def __init__(self, per_write: int) -> None:
        self.per_write = per_write
        self.out = bytearray()
        self.calls = 0

    def fileno(self) -> int:
        raise OSError("no fd")

    def read(self, size: int = 1) -> bytes:
        return b""

    def write(self, b) -> int:
        self.calls += 1
        n = min(self.per_write, len(b))
        self.out += bytes(b[:n])
        return n

    def close(self) -> None:
        pass


def test_serial_short_writes_are_completed():
    """A port that takes 3 bytes per write: the whole frame still goes out, in order, in
    ceil(len / 3) writes."""
    port = _TrickleSerial(per_write=3)
    ep = transport_mod._Serial(ConnectionSpec("serial", device="/dev/fake0", baud=57600), lambda *_: port)
    frame = bytes(mavlink2.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3).pack(mavlink2.MAVLink(None)))
    ep.write(frame, None)
    assert bytes(port.out) == frame
    assert port.calls == -(-len(frame) // 3)


def test_serial_write_that_never_drains_fails_naming_the_port():
    """A port that takes nothing: after the write timeout (a driven clock) a LinkError naming
    the device and what to check."""
    port = _TrickleSerial(per_write=0)
    now = [0.0]

    def clock() -> float:
        now[0] += 0.25
        return now[0]

    ep = transport_mod._Serial(
        ConnectionSpec("serial", device="/dev/fake0", baud=57600), lambda *_: port, 1.0, clock
    )
    with pytest.raises(LinkError) as info:
        ep.write(b"\xfd" * 20, None)
    assert str(info.value) == (
        "serial port /dev/fake0: a 20-byte write did not finish in 1 s, the port is not draining "
        "(check that the baud rate matches the autopilot's and flow control is off)"
    )
    assert port.calls == 4


def test_serial_large_write_on_a_pty_arrives_whole(pty_pair):
    """256 KiB in one write, far more than a pty buffers: the kernel takes it in short writes
    while the other end reads; every byte arrives, in order."""
    master, name = pty_pair
    t = MavlinkTransport(ConnectionSpec("serial", device=name, baud=921600))
    blob = bytes(range(256)) * 1024
    got: list[bytes] = []
    reader = threading.Thread(target=lambda: got.append(_read_exactly(master, len(blob), 10.0)))
    reader.start()
    try:
        t.write(blob)
    finally:
        reader.join(10.0)
        t.close()
    assert got == [blob]


def test_serial_write_to_a_pty_nobody_reads_times_out_naming_the_port(pty_pair):
    """Nobody reads the pty: a write that cannot finish fails after the write timeout with a
    LinkError naming the device (the control loop is not blocked for ever)."""
    _, name = pty_pair
    spec = ConnectionSpec("serial", device=name, baud=57600)
    ep = transport_mod._Serial(spec, write_timeout_s=0.2)
    try:
        t0 = time.monotonic()
        with pytest.raises(LinkError) as info:
            ep.write(bytes(1 << 20), None)
        assert 0.15 < time.monotonic() - t0 < 5.0
        assert str(info.value).startswith(f"serial port {name}: a 1048576-byte write did not finish in 0.2 s")
    finally:
        ep.close()


def test_serial_url_port_without_a_file_descriptor():
    """pyserial's loop:// port (no fileno, as on Windows): poll waits in a timed read; our own
    heartbeat comes back parsed, byte for byte."""
    t = MavlinkTransport(ConnectionSpec("serial", device="loop://", baud=57600))
    try:
        assert t.poll(0.02) == []
        msg = messages.heartbeat()
        t.send(msg)
        got = poll_until(t, 1)
        assert [m.get_type() for m, _ in got] == ["HEARTBEAT"]
        assert bytes(got[0][0].get_msgbuf()) == bytes(msg.get_msgbuf())
        # one poll waits for bytes that arrive while it waits (a timed read, not a busy return)
        sender = threading.Timer(0.05, t.send, (messages.heartbeat(),))
        sender.start()
        try:
            assert [m.get_type() for m, _ in t.poll(2.0)] == ["HEARTBEAT"]
        finally:
            sender.join(2.0)
    finally:
        t.close()


def test_serial_busy_port_is_a_clear_error(pty_pair):
    """A second program on a port the first holds (pyserial's exclusive lock): LinkError naming
    the device, the usual holders and the fix."""
    _, name = pty_pair
    first = MavlinkTransport(ConnectionSpec("serial", device=name, baud=57600))
    try:
        with pytest.raises(LinkError) as info:
            MavlinkTransport(ConnectionSpec("serial", device=name, baud=57600))
        assert str(info.value) == (
            f"cannot open {name}: the port is busy (another program holds it: QGroundControl, "
            "MAVProxy, ModemManager or a second offboard; stop it and retry)"
        )
    finally:
        first.close()


def test_transport_module_has_no_posix_only_import():
    """The UDP transport must import on Windows: no termios / fcntl / tty at module level of the
    transport (pyserial picks its own backend per platform)."""
    tree = ast.parse(Path(transport_mod.__file__).read_text())
    top = set()
    for node in tree.body:
        if isinstance(node, ast.Import):
            top |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module:
            top.add(node.module.split(".")[0])
    assert "serial" in top
    assert not top & {"termios", "fcntl", "tty", "pty", "resource", "grp", "pwd"}


def _frames(n: int, sysid: int = 1) -> list[bytes]:
    """`n` distinct MAVLink frames (pymavlink's encoder; STATUSTEXT carries its index)."""
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    return [
        bytes(mavlink2.MAVLink_statustext_message(6, f"frame {i:05d} ".encode() * 3, i & 0xFFFF, 0).pack(enc))
        for i in range(n)
    ]


def _drain(stream, peer: socket.socket, want: int, timeout_s: float = 5.0) -> bytes:
    """Read from `peer` while `stream` flushes, until `want` bytes came or `timeout_s` passed."""
    got, end = bytearray(), time.monotonic() + timeout_s
    peer.setblocking(False)
    while len(got) < want and time.monotonic() < end:
        stream.flush()
        if select.select([peer], [], [], 0.01)[0]:
            got += peer.recv(65536)
    return bytes(got)


def _small_socketpair() -> tuple[socket.socket, socket.socket]:
    a, b = socket.socketpair()
    a.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 4096)
    b.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    return a, b


def test_tcp_send_buffer_keeps_every_frame_in_order():
    """The peer stops reading until the kernel buffers are full; 200 more frames are sent: none
    is dropped, and after the peer drains every frame has arrived whole and in order (the old
    write dropped a frame, or the rest of one, on BlockingIOError)."""
    a, b = _small_socketpair()
    stream = transport_mod._Stream(a)
    try:
        frames = _frames(3000)
        sent = 0
        while stream.pending_bytes == 0:
            stream.write(frames[sent], None)
            sent += 1
            assert sent < 2800, "the socket pair never filled"
        for f in frames[sent : sent + 200]:
            stream.write(f, None)
        sent += 200
        assert stream.pending_bytes > 0 and stream.dropped_frames == 0
        want = b"".join(frames[:sent])
        got = _drain(stream, b, len(want))
        assert got == want
        assert stream.pending_bytes == 0
        parsed = mavlink2.MAVLink(None).parse_buffer(got)
        assert [m.id for m in parsed] == [i & 0xFFFF for i in range(sent)]
    finally:
        a.close()
        b.close()


def test_tcp_send_buffer_is_bounded_and_counts_what_it_drops():
    """With a 1000-byte bound: frames beyond it are dropped whole and counted (frames and bytes);
    every frame that was kept arrives whole and in order, so the stream stays parseable."""
    a, b = _small_socketpair()
    stream = transport_mod._Stream(a, max_pending_bytes=1000)
    try:
        frames = _frames(3000)
        kept: list[bytes] = []
        i = 0
        while stream.pending_bytes == 0:
            stream.write(frames[i], None)
            kept.append(frames[i])
            i += 1
            assert i < 2800, "the socket pair never filled"
        dropped: list[bytes] = []
        for f in frames[i : i + 50]:
            before = stream.dropped_frames
            stream.write(f, None)
            (dropped if stream.dropped_frames > before else kept).append(f)
        assert stream.pending_bytes <= 1000
        # 64-byte frames: ~15 fit in 1000 bytes; from the first that does not, all later ones
        # are dropped (the peer reads nothing meanwhile)
        assert 30 < len(dropped) < 40 and dropped == frames[i + 50 - len(dropped) : i + 50]
        assert stream.pending_bytes + len(dropped[0]) > 1000
        assert stream.dropped_frames == len(dropped)
        assert stream.dropped_bytes == sum(map(len, dropped))
        want = b"".join(kept)
        got = _drain(stream, b, len(want))
        assert got == want
        parsed = mavlink2.MAVLink(None).parse_buffer(got)
        assert all(m.get_type() == "STATUSTEXT" for m in parsed) and len(parsed) == len(kept)
    finally:
        a.close()
        b.close()


def test_tcp_transport_counts_dropped_frames_and_flushes_in_poll():
    """Over a real TCP connection: the transport's `dropped_frames` reads the stream's count,
    and `poll` sends what is pending even when nothing new is sent."""
    a, b = _small_socketpair()
    t = MavlinkTransport(ConnectionSpec("udpout", "127.0.0.1", 9))
    t._ep.close()
    t._ep = stream = transport_mod._Stream(a, max_pending_bytes=500)
    try:
        frames = _frames(3000)
        i = 0
        while stream.pending_bytes == 0:
            t.write(frames[i])
            i += 1
            assert i < 2800, "the socket pair never filled"
        for f in frames[i : i + 20]:
            t.write(f)
        assert t.dropped_frames == stream.dropped_frames > 0
        b.setblocking(False)
        got, end = bytearray(), time.monotonic() + 5.0
        while stream.pending_bytes and time.monotonic() < end:
            t.poll(0.0)
            while select.select([b], [], [], 0.01)[0]:
                got += b.recv(65536)
        assert stream.pending_bytes == 0
    finally:
        t.close()
        b.close()


def test_serial_missing_device_is_a_clear_error():
    """A serial device that does not exist: LinkError naming it and what to check."""
    with pytest.raises(LinkError) as info:
        MavlinkTransport(ConnectionSpec("serial", device="/dev/does-not-exist", baud=57600))
    assert str(info.value) == (
        "cannot open /dev/does-not-exist: No such file or directory "
        "(check the device name and that you may use it, e.g. the "
        "dialout group)"
    )
