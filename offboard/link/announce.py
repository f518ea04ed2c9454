"""The daemon announces itself while it waits for the autopilot.

An autopilot that only answers once it is addressed (PX4 on a `udpout` target, a TCP server, a
serial port, the `sitl` before it has heard a client) sends nothing to a program that stays
silent until it hears a HEARTBEAT. So, as MAVSDK and QGroundControl do, the daemon sends its
own HEARTBEAT at 1 Hz from the start: `Announcer.due(now_s)` says when (on a fixed grid, like
the protocol's heartbeat after setup), `no_heartbeat_hint` what to check when nothing answered.
Pure: the caller passes the time and sends what `due` returns.
"""

from __future__ import annotations

from offboard.link import messages
from offboard.link.address import ConnectionSpec
from offboard.link.messages import MAVLinkMessage

ANNOUNCE_PERIOD_S = 1.0


class Announcer:
    """The daemon's HEARTBEAT (`messages.heartbeat(gcs)`) once at the first call of `due`, then
    every `period_s` on a fixed grid (a late call sends one, never a burst)."""

    def __init__(self, gcs: bool = False, period_s: float = ANNOUNCE_PERIOD_S) -> None:
        self.gcs = gcs
        self.period_s = period_s
        self.sent = 0
        self._next_s: float | None = None

    @property
    def next_s(self) -> float | None:
        """When the next HEARTBEAT is due (None before the first)."""
        return self._next_s

    def due(self, now_s: float) -> list[MAVLinkMessage]:
        if self._next_s is not None and now_s < self._next_s:
            return []
        if self._next_s is None:
            self._next_s = now_s
        while self._next_s <= now_s:
            self._next_s += self.period_s
        self.sent += 1
        return [messages.heartbeat(self.gcs)]


def no_heartbeat_hint(spec: ConnectionSpec | None) -> str:
    """What to check when no autopilot HEARTBEAT came over `spec` (None: a link of unknown
    kind, e.g. a test's fake)."""
    if spec is None or spec.kind == "udpin":
        return (
            "is PX4 running and sending to this address? PX4 SITL sends its offboard link to "
            "UDP 14540; `sitl` does too"
        )
    if spec.kind == "udpout":
        return (
            f"a HEARTBEAT went to {spec.host}:{spec.port} every second and nothing answered: is "
            "PX4 or `sitl` listening on that port? PX4 SITL's offboard link listens on UDP "
            "14580; `sitl` does too (--offboard-port)"
        )
    if spec.kind in ("tcp", "tcpin"):
        return (
            f"the TCP connection ({spec}) is up, a HEARTBEAT went over it every second and no "
            "autopilot answered: is a MAVLink autopilot (not another program) on that port?"
        )
    return (
        f"a HEARTBEAT went out on {spec.device} every second and no autopilot answered: check "
        f"that the autopilot is on that port at {spec.baud} baud and that its MAVLink instance "
        "is enabled there (PX4: MAV_x_CONFIG)"
    )
