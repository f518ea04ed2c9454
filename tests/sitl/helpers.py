"""Test helpers: a minimal pymavlink UDP client and SITL factories (free ports, stopped in finally)."""

from __future__ import annotations

import socket
import time
from contextlib import contextmanager

from pymavlink.dialects.v20 import common as mavlink

from sitl.autopilot import SimConfig
from sitl.server import Sitl, SitlConfig

MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18


class Client:
    """One UDP endpoint speaking MAVLink 2 as `sysid/compid`, talking to `port` on loopback."""

    def __init__(self, sysid: int, compid: int, port: int | None = None) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.remote = ("127.0.0.1", port) if port else None
        self.log: list = []  # every message received, in order
        self.pending: list = []

    def close(self) -> None:
        self.sock.close()

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.mav), self.remote)

    def send_raw(self, data: bytes) -> None:
        self.sock.sendto(data, self.remote)

    def heartbeat(self, mav_type: int) -> None:
        self.send(mavlink.MAVLink_heartbeat_message(mav_type, 8, 0, 0, 4, 3))

    def command(self, command: int, *params: float, target=(1, 1)) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.send(mavlink.MAVLink_command_long_message(target[0], target[1], command, 0, *p))

    def setpoint(
        self,
        q=(1.0, 0.0, 0.0, 0.0),
        thrust: float = 0.5,
        type_mask: int = 7,
        target=(1, 1),
        rates=(0.0, 0.0, 0.0),
    ) -> None:
        self.send(
            mavlink.MAVLink_set_attitude_target_message(
                0, target[0], target[1], type_mask, list(q), rates[0], rates[1], rates[2], thrust
            )
        )

    def read(self) -> list:
        """Everything that has arrived since the last read (non-blocking)."""
        self.collect()
        out, self.pending = self.pending, []
        return out

    def collect(self) -> None:
        """Move what the socket holds into `pending` (call often: UDP buffers are small)."""
        out = self.pending
        while True:
            try:
                data = self.sock.recv(65535)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                continue
            new = [m for m in (self.mav.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
            out.extend(new)
            self.log.extend(new)

    def wait_for(self, pred, timeout_s: float = 5.0, pump=None):
        """First message (new since the call) satisfying `pred`, or None after `timeout_s` wall s.
        `pump` is called between reads (e.g. to let a hand-stepped SITL process input)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if pump is not None:
                pump()
            for m in self.read():
                if pred(m):
                    return m
            if pump is None:
                time.sleep(0.002)
        return None


def quick_sim(**kw) -> SimConfig:
    kw.setdefault("boot_s", 0.0)
    return SimConfig(**kw)


@contextmanager
def hand_stepped_sitl(sim: SimConfig | None = None, clients=((254, 191), (255, 190)), **kw):
    """A SITL on free ports with an offboard client and a GCS client whose ports are the SITL's
    default remote ports; time advances only through `sitl.step_period()`."""
    off = Client(*clients[0])
    gcs = Client(*clients[1])
    cfg = SitlConfig(
        sim=sim or quick_sim(),
        offboard_port=0,
        gcs_port=0,
        offboard_remote_port=off.port,
        gcs_remote_port=gcs.port,
        **kw,
    )
    sitl = Sitl(cfg)
    try:
        sitl.start()
        off.remote = ("127.0.0.1", sitl.offboard_port)
        gcs.remote = ("127.0.0.1", sitl.gcs_port)
        yield sitl, off, gcs
    finally:
        sitl.stop()
        off.close()
        gcs.close()


def pump(sitl: Sitl):
    return lambda: sitl.poll(0.001)


def step(sitl: Sitl, clients=()) -> None:
    """One period, then let the clients collect what it sent."""
    sitl.step_period()
    for c in clients:
        c.collect()


def run_for(sitl: Sitl, seconds: float, clients=()) -> None:
    """Step `seconds` of sim time, the clients collecting as it goes."""
    for _ in range(int(round(seconds / sitl.period_s))):
        step(sitl, clients)
