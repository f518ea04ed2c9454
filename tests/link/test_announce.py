"""The daemon's own HEARTBEAT while it waits for the autopilot (`offboard.link.announce`) and
the protocol's heartbeat grid going on from it.

Evidence: exact simulated times in, the messages out (their type and MAVLink fields), checked
against the 1 Hz fixed grid the module promises."""

from offboard.link import px4
from offboard.link.address import parse_connection
from offboard.link.announce import Announcer, no_heartbeat_hint
from offboard.link.protocol import OffboardProtocol, ProtocolConfig


def test_announcer_sends_at_once_then_on_a_1hz_grid_without_bursts():
    """First call: one HEARTBEAT (onboard controller, autopilot INVALID); then one per whole
    second of the grid started there, however late the call (3.7 s after 1.0 s: one, not three),
    and the grid stays at whole seconds."""
    a = Announcer()
    sent = {t: a.due(t) for t in (0.0, 0.5, 0.99, 1.0, 1.2, 3.7, 3.9, 4.0)}
    assert [t for t, msgs in sent.items() if msgs] == [0.0, 1.0, 3.7, 4.0]
    (hb,) = sent[0.0]
    assert hb.get_type() == "HEARTBEAT"
    assert (hb.type, hb.autopilot) == (px4.MAV_TYPE_ONBOARD_CONTROLLER, px4.MAV_AUTOPILOT_INVALID)
    assert a.sent == 4 and a.next_s == 5.0


def test_announcer_as_a_ground_station():
    """`gcs=True`: the HEARTBEAT says MAV_TYPE_GCS (PX4 then sends STATUSTEXT to the link)."""
    (hb,) = Announcer(gcs=True).due(0.0)
    assert hb.type == px4.MAV_TYPE_GCS


def test_protocol_start_continues_the_announcement_grid():
    """Given the next announcement time, `start` sends no second HEARTBEAT at once and the
    protocol's next one comes exactly then (heartbeats stay 1 s apart across the hand-over);
    without it, `start` opens with a HEARTBEAT as before."""
    a = Announcer()
    a.due(10.0)
    p = OffboardProtocol(ProtocolConfig(params=()))
    out = p.start(10.3, a.next_s)
    assert "HEARTBEAT" not in [m.get_type() for m in out]
    assert "HEARTBEAT" not in [m.get_type() for m in p.tick(10.99)]
    assert [m.get_type() for m in p.tick(11.0) if m.get_type() == "HEARTBEAT"] == ["HEARTBEAT"]
    fresh = OffboardProtocol(ProtocolConfig(params=()))
    assert fresh.start(10.3)[0].get_type() == "HEARTBEAT"


def test_hints_name_what_to_check_per_connection_kind():
    """udpin asks whether the autopilot sends here; udpout says a heartbeat went to the target
    and asks whether anything listens there (never 'sending to this address'); serial names the
    device and baud rate."""
    assert "sending to this address" in no_heartbeat_hint(parse_connection("udpin://0.0.0.0:14540"))
    out = no_heartbeat_hint(parse_connection("udpout://127.0.0.1:14580"))
    assert "127.0.0.1:14580" in out and "listening" in out and "sending to this address" not in out
    tcp = no_heartbeat_hint(parse_connection("tcp://127.0.0.1:5760"))
    assert "tcp://127.0.0.1:5760" in tcp and "sending to this address" not in tcp
    ser = no_heartbeat_hint(parse_connection("serial:///dev/ttyACM0:57600"))
    assert "/dev/ttyACM0" in ser and "57600 baud" in ser
