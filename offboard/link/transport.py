"""MAVLink transport: bytes in and out of UDP, TCP or a serial port, parsed by one reader.

The transport knows nothing about PX4: it opens the endpoint a `ConnectionSpec` names, parses
every datagram/byte run into MAVLink 2 messages (pymavlink's `common` dialect), stamps each with
its receipt time, records all traffic in a `.tlog`, and sends messages. The daemon calls `poll`
in one place and dispatches every message to its handlers (no scattered `recv_match`).

`.tlog` format (pymavlink/MAVProxy, opened by MAVExplorer): per message an 8-byte big-endian
timestamp in microseconds since the Unix epoch, then the raw packet bytes.

UDP listening (`udpin`) learns the peer from the traffic, per MAVLink system: after
`set_target(sysid)` everything goes to the address that system was first heard from (PX4 does
the same with its client), so other systems on the port never receive our setpoints.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import termios
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, Protocol

from pymavlink.dialects.v20 import common as mavlink2

from offboard.errors import LinkError
from offboard.link.address import ConnectionSpec
from offboard.link.messages import MAVLinkMessage

UDP_MAX_PACKET = 65535
_MAX_READS_PER_POLL = 256


class _FastDecode:
    """pymavlink's `MAVLink.decode` for one message type, unsigned MAVLink 2 frames only, without
    its generic per-call work (header/CRC struct unpacking, the field-order loop, `sum()` over
    the length map for every field): the state streams arrive at 100-250 Hz and their decode
    was ~12 us each of the daemon's per-sample path. The message object is built exactly as
    pymavlink builds it (same class, same field values and order, same `_msgbuf`, `_payload`,
    `_crc`, `_header`); a frame whose checksum does not match returns None and takes
    pymavlink's path (which rejects it). Types with char fields are not handled here."""

    __slots__ = ("cls", "crc_extra", "msgid", "plan", "size", "unpack")

    def __init__(self, cls: type) -> None:
        self.cls = cls
        self.msgid = cls.id
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.crc_extra = bytes((cls.crc_extra,))
        lens = cls.lengths
        #: per constructor argument: (index in the unpacked wire tuple, array length or 0)
        self.plan = tuple((sum(lens[:o]), 0 if lens[o] == 1 else lens[o]) for o in cls.orders)

    def __call__(self, frame: bytes) -> MAVLinkMessage | None:
        plen = frame[1]
        crc = frame[10 + plen] | (frame[11 + plen] << 8)
        if mavlink2.x25crc(frame[1 : 10 + plen] + self.crc_extra).crc != crc:
            return None
        size = self.size
        pl = frame[10 : 10 + plen]
        if plen < size:
            pl = pl + bytes(size - plen)
        elif plen > size:
            pl = pl[:size]
        t = self.unpack(pl)
        m = self.cls(*[t[i] if n == 0 else list(t[i : i + n]) for i, n in self.plan])
        m._signed = False
        buf = bytearray(frame)
        m._msgbuf = buf
        m._payload = buf[6:-2]
        m._crc = crc
        m._header = mavlink2.MAVLink_header(
            self.msgid, frame[2], frame[3], plen, frame[4], frame[5], frame[6]
        )
        return m


def _fast_decoders() -> dict[int, _FastDecode]:
    out = {}
    for cls in (
        mavlink2.MAVLink_local_position_ned_message,
        mavlink2.MAVLink_attitude_quaternion_message,
        mavlink2.MAVLink_odometry_message,
        mavlink2.MAVLink_heartbeat_message,
    ):
        if "char" not in cls.fieldtypes and "s" not in cls.unpacker.format:
            out[cls.id] = _FastDecode(cls)
    return out


#: message id -> fast decoder, for the messages the daemon reads many times a second
FAST_DECODERS: dict[int, _FastDecode] = _fast_decoders()


class Link(Protocol):
    """What the daemon needs from a transport (the real one below, or a test's fake)."""

    def poll(self, timeout_s: float) -> list[tuple[MAVLinkMessage, float]]:
        """Wait up to `timeout_s` for traffic; return every message that arrived, each with its
        receipt time (the link's clock, seconds)."""
        ...

    def send(self, msg: MAVLinkMessage) -> float:
        """Send one message; return the clock time right after it left."""
        ...

    def now(self) -> float:
        """The link's monotonic clock, seconds."""
        ...

    def set_target(self, system_id: int) -> None: ...

    def close(self) -> None: ...


class _Endpoint(Protocol):
    def fileno(self) -> int: ...
    def read(self) -> tuple[bytes, object]: ...
    def write(self, data: bytes, addr: object) -> None: ...
    def close(self) -> None: ...


def _bind_error(spec: ConnectionSpec, exc: OSError) -> LinkError:
    if exc.errno == errno.EADDRINUSE:
        return LinkError(
            f"cannot listen on {spec.host}:{spec.port}: the port is in use (QGroundControl, "
            "MAVProxy or another offboard program may hold it; stop it or pick another port)"
        )
    return LinkError(f"cannot listen on {spec.host}:{spec.port}: {exc.strerror}")


class _UdpIn:
    def __init__(self, spec: ConnectionSpec) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((spec.host, spec.port))
        except OSError as exc:
            self.sock.close()
            raise _bind_error(spec, exc) from None
        self.sock.setblocking(False)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> tuple[bytes, object]:
        try:
            return self.sock.recvfrom(UDP_MAX_PACKET)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except ConnectionRefusedError:
            return b"", None

    def write(self, data: bytes, addr: object) -> None:
        if addr is None:
            return
        try:
            self.sock.sendto(data, addr)
        except OSError:
            pass  # an unreachable peer must not stop the control loop; loss shows up as no acks

    def close(self) -> None:
        self.sock.close()


class _UdpOut(_UdpIn):
    def __init__(self, spec: ConnectionSpec) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.addr = (socket.gethostbyname(spec.host), spec.port)
        except OSError:
            self.sock.close()
            raise LinkError(f"cannot resolve host {spec.host!r} in {spec}") from None
        self.sock.bind(("0.0.0.0", 0))
        self.sock.setblocking(False)

    def write(self, data: bytes, addr: object) -> None:
        super().write(data, self.addr)


class _Stream:
    """TCP (client or accepted server connection)."""

    def __init__(self, sock: socket.socket) -> None:
        self.sock = sock
        self.sock.setblocking(False)
        self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    def fileno(self) -> int:
        return self.sock.fileno()

    def read(self) -> tuple[bytes, object]:
        try:
            data = self.sock.recv(UDP_MAX_PACKET)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except OSError as exc:
            raise LinkError(f"TCP connection lost: {exc.strerror}") from None
        if not data:
            raise LinkError("TCP connection closed by the autopilot")
        return data, None

    def write(self, data: bytes, addr: object) -> None:
        try:
            self.sock.sendall(data)
        except BlockingIOError:
            pass
        except OSError as exc:
            raise LinkError(f"TCP connection lost: {exc.strerror}") from None

    def close(self) -> None:
        self.sock.close()


def _tcp_client(spec: ConnectionSpec, timeout_s: float) -> _Stream:
    try:
        sock = socket.create_connection((spec.host, spec.port), timeout=timeout_s)
    except OSError as exc:
        raise LinkError(
            f"cannot connect to {spec}: {exc.strerror or exc} (is the autopilot listening there?)"
        ) from None
    return _Stream(sock)


def _tcp_server(spec: ConnectionSpec, timeout_s: float) -> _Stream:
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        srv.bind((spec.host, spec.port))
    except OSError as exc:
        srv.close()
        raise _bind_error(spec, exc) from None
    srv.listen(1)
    srv.settimeout(timeout_s)
    try:
        sock, _ = srv.accept()
    except TimeoutError:
        raise LinkError(f"no TCP connection to {spec} within {timeout_s:g} s") from None
    finally:
        srv.close()
    return _Stream(sock)


class _Serial:
    def __init__(self, spec: ConnectionSpec) -> None:
        try:
            self.fd = os.open(spec.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError as exc:
            raise LinkError(
                f"cannot open {spec.device}: {exc.strerror} (check the device name "
                "and that you may use it, e.g. the dialout group)"
            ) from None
        try:
            attrs = termios.tcgetattr(self.fd)
            speed = getattr(termios, f"B{spec.baud}")
            # raw 8N1, no flow control
            attrs[0] = 0
            attrs[1] = 0
            attrs[2] = termios.CS8 | termios.CREAD | termios.CLOCAL
            attrs[3] = 0
            attrs[4] = speed
            attrs[5] = speed
            attrs[6][termios.VMIN] = 0
            attrs[6][termios.VTIME] = 0
            termios.tcsetattr(self.fd, termios.TCSANOW, attrs)
        except (termios.error, AttributeError) as exc:
            os.close(self.fd)
            raise LinkError(f"cannot configure {spec.device} at {spec.baud} baud: {exc}") from None

    def fileno(self) -> int:
        return self.fd

    def read(self) -> tuple[bytes, object]:
        try:
            return os.read(self.fd, 4096), None
        except BlockingIOError:
            return b"", None
        except OSError as exc:
            raise LinkError(f"serial port error: {exc.strerror}") from None

    def write(self, data: bytes, addr: object) -> None:
        try:
            os.write(self.fd, data)
        except BlockingIOError:
            pass
        except OSError as exc:
            raise LinkError(f"serial port error: {exc.strerror}") from None

    def close(self) -> None:
        os.close(self.fd)


class MavlinkTransport:
    """A `Link` over a real endpoint. `clock` (default `time.perf_counter`) stamps receipts and
    sends; `tlog_path` records all traffic."""

    def __init__(
        self,
        spec: ConnectionSpec,
        source_system: int = 254,
        source_component: int = 191,
        tlog_path: str | Path | None = None,
        clock: Callable[[], float] = time.perf_counter,
        connect_timeout_s: float = 10.0,
    ) -> None:
        self.spec = spec
        self.clock = clock
        if spec.kind == "udpin":
            self._ep: _Endpoint = _UdpIn(spec)
        elif spec.kind == "udpout":
            self._ep = _UdpOut(spec)
        elif spec.kind == "tcp":
            self._ep = _tcp_client(spec, connect_timeout_s)
        elif spec.kind == "tcpin":
            self._ep = _tcp_server(spec, connect_timeout_s)
        elif spec.kind == "serial":
            self._ep = _Serial(spec)
        else:  # pragma: no cover - ConnectionSpec kinds are closed
            raise LinkError(f"unsupported connection kind {spec.kind!r}")
        self.mav = mavlink2.MAVLink(self, srcSystem=source_system, srcComponent=source_component)
        self.mav.robust_parsing = True
        self._tlog: BinaryIO | None = open(tlog_path, "wb") if tlog_path else None
        self._addr_by_system: dict[int, object] = {}
        self._target: int | None = None
        self._dest: object = None
        self.bad_packets = 0
        self.skipped = 0
        self.bytes_in = 0
        self._accept: frozenset[int] | None = None
        #: UDP delivers whole frames per datagram (split by header); TCP/serial are byte streams
        self._datagrams = spec.kind in ("udpin", "udpout")

    # The parser calls write() through MAVLink.send().
    def write(self, data: bytes) -> None:
        self._ep.write(data, self._dest)

    @property
    def source_system(self) -> int:
        return self.mav.srcSystem

    @property
    def local_address(self) -> tuple[str, int] | None:
        sock = getattr(self._ep, "sock", None)
        return sock.getsockname() if sock is not None else None

    def now(self) -> float:
        return self.clock()

    def set_target(self, system_id: int) -> None:
        self._target = system_id
        if system_id in self._addr_by_system:
            self._dest = self._addr_by_system[system_id]

    def _record(self, buf: bytes) -> None:
        if self._tlog is not None:
            usec = int(time.time() * 1e6)
            self._tlog.write(struct.pack(">Q", usec) + bytes(buf))

    def set_message_filter(self, message_ids: set[int] | None) -> None:
        """Decode only these message ids (None: all). PX4 sends ~500 messages/s on its offboard
        link, most of which the daemon never reads; on datagram links the others are split off
        by their header and only written to the .tlog, never decoded (pymavlink's decode costs
        tens of microseconds per message, and a datagram can hold a dozen)."""
        self._accept = None if message_ids is None else frozenset(message_ids)

    def _split(self, data: bytes) -> tuple[list[tuple[int, int, bytes]], bytes]:
        """MAVLink frames of a datagram as (msgid, sysid, frame); what cannot be framed is
        returned as the rest (left to the full parser)."""
        frames: list[tuple[int, int, bytes]] = []
        i, n = 0, len(data)
        while i < n:
            magic = data[i]
            if magic == 0xFD and i + 10 <= n:
                flen = 12 + data[i + 1] + (13 if data[i + 2] & 0x01 else 0)
                msgid = data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)
                sysid = data[i + 5]
            elif magic == 0xFE and i + 6 <= n:
                flen = 8 + data[i + 1]
                msgid = data[i + 5]
                sysid = data[i + 3]
            else:
                break
            if i + flen > n:
                break
            frames.append((msgid, sysid, data[i : i + flen]))
            i += flen
        return frames, data[i:]

    def _latch(self, sysid: int, addr: object) -> None:
        if addr is None:
            return
        if sysid not in self._addr_by_system:
            self._addr_by_system[sysid] = addr
            if self._target is None or self._target == sysid:
                self._dest = addr
        elif self._target is None:
            self._dest = addr

    def _parse_datagram(
        self, data: bytes, addr: object, t_recv: float, out: list[tuple[MAVLinkMessage, float]]
    ) -> None:
        accept = self._accept
        # pymavlink checks signatures in decode when a key is set: the fast path is for
        # unsigned links only
        fast_decoders = FAST_DECODERS if self.mav.signing.secret_key is None else {}
        frames, rest = self._split(data)
        for msgid, sysid, frame in frames:
            self._latch(sysid, addr)
            self._record(frame)
            if accept is not None and msgid not in accept:
                self.skipped += 1
                continue
            fast = fast_decoders.get(msgid) if frame[0] == 0xFD and not frame[2] else None
            msg = fast(frame) if fast is not None else None
            if msg is None:
                try:
                    msg = self.mav.decode(bytearray(frame))
                except mavlink2.MAVError:
                    self.bad_packets += 1
                    continue
            out.append((msg, t_recv))
        if rest:
            self._parse_stream(rest, addr, t_recv, out)

    def _parse_stream(
        self, data: bytes, addr: object, t_recv: float, out: list[tuple[MAVLinkMessage, float]]
    ) -> None:
        try:
            msgs = self.mav.parse_buffer(data) or []
        except mavlink2.MAVError:
            self.bad_packets += 1
            return
        accept = self._accept
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_packets += 1
                continue
            self._latch(msg.get_srcSystem(), addr)
            self._record(msg.get_msgbuf())
            if accept is not None and msg.get_msgId() not in accept:
                self.skipped += 1
                continue
            out.append((msg, t_recv))

    def poll(self, timeout_s: float) -> list[tuple[MAVLinkMessage, float]]:
        out: list[tuple[MAVLinkMessage, float]] = []
        fd = self._ep.fileno()
        try:
            ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
        except InterruptedError:
            return out
        if not ready:
            return out
        for _ in range(_MAX_READS_PER_POLL):
            data, addr = self._ep.read()
            if not data:
                break
            t_recv = self.clock()
            self.bytes_in += len(data)
            if self._datagrams:
                self._parse_datagram(data, addr, t_recv, out)
            else:
                self._parse_stream(data, addr, t_recv, out)
        return out

    def send(self, msg: MAVLinkMessage) -> float:
        self.mav.send(msg)
        t = self.clock()
        self._record(msg.get_msgbuf())
        return t

    def close(self) -> None:
        try:
            self._ep.close()
        finally:
            if self._tlog is not None:
                self._tlog.close()
                self._tlog = None
