"""The daemon ignores, and counts, messages that are not from the autopilot it locked to:
other system ids and other components of the same system. Evidence: exact counts against the
messages fed (pymavlink-built), and the protocol's state unchanged by them."""

from __future__ import annotations

import time

from pymavlink.dialects.v20 import common as mavlink

from offboard.daemon.core import Daemon, DaemonOptions
from offboard.evaluation.sim import load_sim_mission
from offboard.link.protocol import OffboardProtocol


class _Link:
    def now(self):
        return time.monotonic()

    def send(self, msg):
        return time.monotonic()

    def set_target(self, sysid):
        pass


def _hb(sysid: int, compid: int):
    enc = mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    m = mavlink.MAVLink_heartbeat_message(2, 12, 1 | 128, 6 << 16, 4, 3)
    m.pack(enc)
    return mavlink.MAVLink(None).decode(bytearray(m.get_msgbuf()))


def test_other_systems_and_components_are_ignored_and_counted():
    """3 HEARTBEATs from system 7 and 2 from component 154 of system 1: no effect on the
    supervisor's heartbeat clock; counted as 3 other-system and 2 other-component messages."""
    d = Daemon(_Link(), load_sim_mission("default"), options=DaemonOptions(status_line=False))
    d.target_system = 1
    d.proto = OffboardProtocol(d._protocol_config())
    for _ in range(3):
        d._dispatch(_hb(7, 1), 1.0)
    for _ in range(2):
        d._dispatch(_hb(1, 154), 1.0)
    assert d.supervisor.last_heartbeat_s is None
    assert d._link_rejected() == {"other systems": 3, "other components": 2}
    d._dispatch(_hb(1, 1), 2.0)
    assert d.supervisor.last_heartbeat_s == 2.0
