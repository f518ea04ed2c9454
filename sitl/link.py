"""The SITL's UDP links: one socket per link (offboard/API and ground station), the client address
it latches, its stream intervals, and the datagram it batches frames into (several MAVLink 2
frames per datagram, up to MAX_DATAGRAM bytes, as PX4 fills its UDP buffer). With wire-fault
injection (`sitl.faults`) datagrams leave through the link's downlink pipe and arrive through its
uplink pipe. Also the two header scans the lockstep clock needs under faults (`_lpn_time_ms`,
`_setpoint_time_ms`): they read MAVLink 2 headers without parsing the frames."""

from __future__ import annotations

import socket
from typing import Any

from pymavlink.dialects.v20 import common as mavlink

from offboard.link.signing import Signer, Verifier
from sitl.faults import FaultyPipe
from sitl.wire import Framer

MAX_DATAGRAM = 1400  # bytes of MAVLink frames per UDP datagram
MSG_LOCAL_POSITION_NED = 32
MSG_SET_ATTITUDE_TARGET = 82


class Link:
    """One of the SITL's two UDP links (offboard/API or ground station): its socket, the client
    address it latched, its framer, signing verifier, fault pipes, stream intervals and the
    frames queued for the next datagram."""

    def __init__(
        self,
        name: str,
        sock: socket.socket,
        default_remote: tuple[str, int],
        sysid: int,
        rates: dict[str, float],
        signer: Signer | None = None,
    ) -> None:
        self.name = name
        self.sock = sock
        self.port = sock.getsockname()[1]
        self.default_remote = default_remote
        self.remote: tuple[str, int] | None = None
        self.framer = Framer(sysid, 1, signer)
        #: fault injection (sitl.faults): datagrams out through `down`, in through `up`
        self.down: FaultyPipe[bytes] | None = None
        self.up: FaultyPipe[tuple[bytes, Any]] | None = None  # (datagram, sender)
        self.now_s = lambda: 0.0
        self.released = 0
        #: lockstep with downlink faults: time_boot_ms of the newest LOCAL_POSITION_NED
        #: delivered, and of the newest one a setpoint has already advanced time for
        self.newest_lpn_ms = -1
        self.ticked_lpn_ms = -1
        #: `offboard.link.signing.Verifier` when signing is required on this link
        self.verifier: Verifier | None = None
        self.parser = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=1)
        self.parser.robust_parsing = True
        self.gcs_heard = False
        self.client_ids: tuple[int, int] | None = None
        self.interval_s = {name: 1.0 / hz for name, hz in rates.items()}
        self.default_interval_s = dict(self.interval_s)
        self.next_due = dict.fromkeys(rates, 0.0)
        self.tx_count = 0
        self.landed_sent = None
        self._out: list[bytes] = []
        self._out_len = 0

    def send(self, data: bytes) -> None:
        """Queue one frame; frames are sent together, several per datagram, by `flush` (PX4
        fills its UDP buffer the same way and sends it once per loop, up to the MTU)."""
        if self._out_len + len(data) > MAX_DATAGRAM:
            self.flush()
        self._out.append(data)
        self._out_len += len(data)
        self.tx_count += 1

    def send_frames(self, data: bytes, count: int) -> None:
        """Queue `count` whole frames at once (`sitl.telemetry_kernels`' output): exactly what
        `send` of each in turn does, datagram boundaries included."""
        if self._out_len + len(data) <= MAX_DATAGRAM:
            self._out.append(data)
            self._out_len += len(data)
            self.tx_count += count
            return
        pos, n = 0, len(data)
        while pos < n:
            end = pos + 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
            self.send(data[pos:end])
            pos = end

    def flush(self) -> None:
        if not self._out:
            return
        data = b"".join(self._out)
        self._out.clear()
        self._out_len = 0
        if self.down is not None:
            self.down.submit(data, self.now_s())
            self.release()
            return
        self._sendto(data)

    def release(self) -> None:
        """Send the datagrams the downlink fault pipe has made due (fault injection only)."""
        if self.down is not None:
            for d in self.down.due(self.now_s()):
                self.released += 1
                ms = _lpn_time_ms(d)
                if ms is not None and ms > self.newest_lpn_ms:
                    self.newest_lpn_ms = ms
                self._sendto(d)

    def _sendto(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self.remote or self.default_remote)
        except OSError:
            pass  # nobody listening (ICMP unreachable) or buffer full: UDP drops, as PX4's would


def _lpn_time_ms(data: bytes) -> int | None:
    """Largest time_boot_ms of the LOCAL_POSITION_NED frames in a datagram (header scan)."""
    best = None
    i, n = 0, len(data)
    while i + 10 <= n and data[i] == 0xFD:
        if data[i + 7] == MSG_LOCAL_POSITION_NED and not data[i + 8] and not data[i + 9]:
            ms = int.from_bytes(data[i + 10 : i + 10 + min(4, data[i + 1])], "little")
            best = ms if best is None or ms > best else best
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return best


def _setpoint_time_ms(data: bytes) -> int | None:
    """time_boot_ms of the first SET_ATTITUDE_TARGET frame in a datagram (None: none)."""
    i, n = 0, len(data)
    while i + 10 <= n and data[i] == 0xFD:
        if data[i + 7] == MSG_SET_ATTITUDE_TARGET and not data[i + 8] and not data[i + 9]:
            return int.from_bytes(data[i + 10 : i + 10 + min(4, data[i + 1])], "little")
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return None
