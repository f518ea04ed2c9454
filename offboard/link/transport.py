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

TCP keeps what the kernel would not take in a send buffer (at most `TCP_SEND_BUFFER_MAX_BYTES`),
flushed in order before anything newer; a whole frame that does not fit is dropped and counted
(`dropped_frames`), never a part of one, so the byte stream stays framed. Serial ports are opened
with pyserial (Linux, macOS and Windows alike); a write is completed across short writes or fails
with a `LinkError` after `SERIAL_WRITE_TIMEOUT_S`.
"""

from __future__ import annotations

import errno
import os
import select
import socket
import struct
import time
from collections.abc import Callable
from pathlib import Path
from typing import BinaryIO, Protocol

import serial
from pymavlink.dialects.v20 import common as mavlink2

from offboard.errors import LinkError
from offboard.link.address import ConnectionSpec
from offboard.link.framing import FAST_DECODERS, SET_ATTITUDE_TARGET, encode_set_attitude_target
from offboard.link.messages import MAVLinkMessage

UDP_MAX_PACKET = 65535
_MAX_READS_PER_POLL = 256
#: bytes a TCP link holds back while the kernel's send buffer is full (~1 s of the daemon's own
#: traffic at 50 Hz many times over; beyond it whole new frames are dropped and counted)
TCP_SEND_BUFFER_MAX_BYTES = 64 * 1024
#: how long one serial write may take to get all its bytes out before it fails (a 280-byte frame
#: takes 49 ms at 57600 baud; a port that stays full this long is not being drained)
SERIAL_WRITE_TIMEOUT_S = 1.0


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
    #: whole frames dropped on send (TCP: send buffer full; UDP: the peer unreachable)
    dropped_frames: int

    def wait(self, timeout_s: float) -> bool:
        """Block up to `timeout_s` until there is something to read; True if there is."""
        ...

    def read(self) -> tuple[bytes, object]: ...
    def write(self, data: bytes, addr: object) -> None: ...
    def flush(self) -> None:
        """Send what earlier writes left behind (TCP's send buffer); no-op elsewhere."""
        ...

    def close(self) -> None: ...


def _readable(fd: int, timeout_s: float) -> bool:
    try:
        ready, _, _ = select.select([fd], [], [], max(0.0, timeout_s))
    except InterruptedError:
        return False
    return bool(ready)


def _bind_error(spec: ConnectionSpec, exc: OSError) -> LinkError:
    if exc.errno == errno.EADDRINUSE:
        return LinkError(
            f"cannot listen on {spec.host}:{spec.port}: the port is in use (QGroundControl, "
            "MAVProxy or another offboard program may hold it; stop it or pick another port)"
        )
    return LinkError(f"cannot listen on {spec.host}:{spec.port}: {exc.strerror}")


class _UdpIn:
    def __init__(self, spec: ConnectionSpec) -> None:
        self.dropped_frames = 0
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((spec.host, spec.port))
        except OSError as exc:
            self.sock.close()
            raise _bind_error(spec, exc) from None
        self.sock.setblocking(False)

    def wait(self, timeout_s: float) -> bool:
        return _readable(self.sock.fileno(), timeout_s)

    def read(self) -> tuple[bytes, object]:
        try:
            return self.sock.recvfrom(UDP_MAX_PACKET)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except ConnectionRefusedError:
            return b"", None

    def write(self, data: bytes, addr: object) -> None:
        if not isinstance(addr, tuple):
            return  # no peer heard yet
        try:
            self.sock.sendto(data, addr)
        except OSError:
            # an unreachable peer must not stop the control loop; loss shows up as no acks
            self.dropped_frames += 1

    def flush(self) -> None:
        return

    def close(self) -> None:
        self.sock.close()


class _UdpOut(_UdpIn):
    def __init__(self, spec: ConnectionSpec) -> None:
        self.dropped_frames = 0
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
    """A byte stream socket (TCP client or accepted server connection), non-blocking, with a
    send buffer: bytes the kernel does not take now are kept and sent, in order, before anything
    written later (at the next write or poll). The buffer holds at most `max_pending_bytes`; a
    frame that would overflow it is dropped whole and counted in `dropped_frames` /
    `dropped_bytes` (the rest of a frame the kernel took in part is always kept, so the peer
    never sees a cut frame)."""

    def __init__(self, sock: socket.socket, max_pending_bytes: int = TCP_SEND_BUFFER_MAX_BYTES) -> None:
        self.sock = sock
        self.sock.setblocking(False)
        if sock.family in (socket.AF_INET, socket.AF_INET6):
            self.sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self.max_pending_bytes = max_pending_bytes
        self._pending = bytearray()
        self.dropped_frames = 0
        self.dropped_bytes = 0

    @property
    def pending_bytes(self) -> int:
        return len(self._pending)

    def wait(self, timeout_s: float) -> bool:
        return _readable(self.sock.fileno(), timeout_s)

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

    def _send(self, data: bytes | bytearray | memoryview) -> int:
        """Bytes of `data` the kernel took now (0 when its buffer is full)."""
        while True:
            try:
                return self.sock.send(data)
            except BlockingIOError:
                return 0
            except InterruptedError:
                continue
            except OSError as exc:
                raise LinkError(f"TCP connection lost: {exc.strerror}") from None

    def flush(self) -> None:
        while self._pending:
            n = self._send(self._pending)
            if n == 0:
                return
            del self._pending[:n]

    def write(self, data: bytes, addr: object) -> None:
        self.flush()
        if not self._pending:
            n = self._send(data)
            if n < len(data):
                self._pending += data[n:]
            return
        if len(self._pending) + len(data) > self.max_pending_bytes:
            self.dropped_frames += 1
            self.dropped_bytes += len(data)
            return
        self._pending += data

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


class _SerialPort(Protocol):
    """The part of a pyserial port `_Serial` uses (a test may hand in a fake)."""

    timeout: float | None

    @property
    def in_waiting(self) -> int: ...
    def fileno(self) -> int: ...
    def read(self, size: int = 1) -> bytes: ...
    def write(self, b: bytes | bytearray | memoryview, /) -> int | None: ...
    def close(self) -> None: ...


def _open_error(device: str, baud: int, exc: serial.SerialException) -> LinkError:
    code = exc.errno
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in str(exc):
        return LinkError(
            f"cannot open {device}: the port is busy (another program holds it: QGroundControl, "
            "MAVProxy, ModemManager or a second offboard; stop it and retry)"
        )
    if code is not None and code > 0:
        return LinkError(
            f"cannot open {device}: {os.strerror(code)} (check the device name "
            "and that you may use it, e.g. the dialout group)"
        )
    return LinkError(f"cannot open {device} at {baud} baud: {exc} (check the device name and the baud rate)")


def _open_serial(spec: ConnectionSpec, write_timeout_s: float) -> _SerialPort:
    """The port `spec.device` names (a device path, COM3, or a pyserial URL such as loop://),
    raw 8N1 without flow control, non-blocking reads, locked against a second user (POSIX)."""
    try:
        port: _SerialPort = serial.serial_for_url(
            spec.device,
            baudrate=spec.baud,
            timeout=0,
            write_timeout=write_timeout_s,
            exclusive=True,
        )
    except serial.SerialException as exc:
        raise _open_error(spec.device, spec.baud, exc) from None
    except ValueError as exc:  # pyserial: a baud rate or setting the port does not take
        raise LinkError(f"cannot configure {spec.device} at {spec.baud} baud: {exc}") from None
    return port


class _Serial:
    """A serial port through pyserial. Writes go out whole: the loop below completes a short
    write (pyserial's POSIX backend loops itself, other backends and fakes may not) until every
    byte is out or `write_timeout_s` has passed (then a `LinkError` naming the device)."""

    def __init__(
        self,
        spec: ConnectionSpec,
        open_port: Callable[[ConnectionSpec, float], _SerialPort] = _open_serial,
        write_timeout_s: float = SERIAL_WRITE_TIMEOUT_S,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.device = spec.device
        self.dropped_frames = 0
        self.write_timeout_s = write_timeout_s
        self._clock = clock
        self.port = open_port(spec, write_timeout_s)
        self._unread = b""
        try:
            self._fd: int | None = self.port.fileno()
        except (AttributeError, OSError, ValueError):  # io.UnsupportedOperation is both
            self._fd = None  # URL ports, Windows: wait in a timed read instead of select()

    def _error(self, what: str, exc: Exception) -> LinkError:
        return LinkError(
            f"serial port {self.device}: {what} failed: {exc} (was the autopilot unplugged or "
            "rebooted? reconnect it and start again)"
        )

    def wait(self, timeout_s: float) -> bool:
        if self._unread:
            return True
        if self._fd is not None:
            return _readable(self._fd, timeout_s)
        port = self.port
        try:
            if port.in_waiting:
                return True
            timeout_s = max(0.0, timeout_s)
            if port.timeout != timeout_s:
                port.timeout = timeout_s
            self._unread = port.read(1)
        except serial.SerialException as exc:
            raise self._error("read", exc) from None
        return bool(self._unread)

    def read(self) -> tuple[bytes, object]:
        try:
            n = self.port.in_waiting
            data = self.port.read(n) if n else b""
        except serial.SerialException as exc:
            raise self._error("read", exc) from None
        if self._unread:
            data, self._unread = self._unread + data, b""
        return data, None

    def write(self, data: bytes, addr: object) -> None:
        view = memoryview(data)
        deadline = self._clock() + self.write_timeout_s
        while view:
            try:
                n = self.port.write(view)
            except serial.SerialTimeoutException:
                n = 0
                deadline = self._clock()  # pyserial already waited write_timeout_s
            except serial.SerialException as exc:
                raise self._error("write", exc) from None
            if n is None:  # pyserial's URL backends return None for "all of it"
                n = len(view)
            view = view[n:]
            if not view:
                return
            if self._clock() >= deadline:
                raise LinkError(
                    f"serial port {self.device}: a {len(data)}-byte write did not finish in "
                    f"{self.write_timeout_s:g} s, the port is not draining (check that the baud "
                    "rate matches the autopilot's and flow control is off)"
                )
            if n == 0:
                time.sleep(0.0005)  # full output buffer: let the UART drain a little

    def flush(self) -> None:
        return

    def close(self) -> None:
        self.port.close()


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
        return int(self.mav.srcSystem)

    @property
    def dropped_frames(self) -> int:
        """Frames sent into a full TCP send buffer (or at an unreachable UDP peer) and dropped."""
        return self._ep.dropped_frames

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
        known = self._addr_by_system
        record = self._tlog is not None
        for msgid, sysid, frame in frames:
            # `_latch` and `_record` only where they do something (two calls per frame less)
            if addr is not None and (self._target is None or sysid not in known):
                self._latch(sysid, addr)
            if record:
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
        self._ep.flush()
        if not self._ep.wait(timeout_s):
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
        mav = self.mav
        if type(msg) is SET_ATTITUDE_TARGET and not mav.signing.sign_outgoing and mav.send_callback is None:
            # the setpoint of every control period: pymavlink's `MAVLink.send` step for step
            # (pack, write, then the sequence number and counters), with the fast encoder;
            # signed links and send callbacks take pymavlink's own path
            buf = encode_set_attitude_target(msg, mav)
            self.write(buf)
            mav.seq = (mav.seq + 1) % 256
            mav.total_packets_sent += 1
            mav.total_bytes_sent += len(buf)
        else:
            mav.send(msg)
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
