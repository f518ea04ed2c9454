"""The SITL's mission manager (sitl.missions) with PX4's rules, and the daemon's upload/download
(offboard.daemon.autopilot_plan) round-tripping every bundled mission through it over UDP.

Independent evidence: PX4's mavlink_mission.cpp behaviour written out by hand (which message
answers which, the ACK codes, the capacity), and for the round trip the mission file itself:
zones and waypoints after upload + download are compared with the file's own values."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as m

from offboard.daemon.autopilot_plan import fetch_mission, upload_mission, wait_autopilot
from offboard.geometry import CylinderZone, PolygonZone, SphereZone
from offboard.link.address import parse_connection
from offboard.link.mission_protocol import MissionItem, current_plan_ids, item_to_message
from offboard.link.transport import MavlinkTransport
from offboard.mission import bundled_mission_names, load_mission
from sitl.autopilot import SimConfig
from sitl.missions import MAX_COUNT, MissionServer
from sitl.server import Sitl, SitlConfig
from tests.ports import free_udp_port

GCS = m.MAVLink(None, srcSystem=255, srcComponent=190)


def parsed(msg, mav=GCS):
    """`msg` as the SITL receives it (packed by a client, parsed back: header ids set)."""
    parser = m.MAVLink(None)
    (out,) = parser.parse_buffer(msg.pack(mav))
    return out


def replies(server: MissionServer, msg, now_s: float = 0.0, mav=GCS):
    out = []
    for r in server.handle(parsed(msg, mav), "gcs", now_s):
        parser = m.MAVLink(None)
        from sitl.wire import Framer

        (x,) = parser.parse_buffer(Framer(1, 1).frame(r.fmt, r.payload))
        out.append(x)
    return out


def vertex(seq: int, n: int = 3, cmd: int = 5002, frame: int = 5) -> MissionItem:
    return MissionItem(seq, frame, cmd, (float(n), 0.0, 0.0, 0.0), 473977000 + 100 * seq, 85455000, 0.0, 1)


def upload(server: MissionServer, items, mtype: int = 1):
    """Run an upload the PX4 way; returns the final replies."""
    out = replies(server, m.MAVLink_mission_count_message(1, 1, len(items), mtype))
    for it in items:
        assert out[-1].get_type() == "MISSION_REQUEST_INT" and out[-1].seq == it.seq
        out = replies(server, item_to_message(it, 1, 1))
    return out


def test_upload_then_download_and_plan_id():
    """A 3-vertex exclusion polygon: COUNT -> REQUEST_INT 0..2 -> ACK ACCEPTED with a nonzero
    id; MISSION_CURRENT then carries it as fence_id; REQUEST_LIST answers COUNT 3 with that id."""
    s = MissionServer(1)
    items = [vertex(i) for i in range(3)]
    (ack,) = upload(s, items)
    assert ack.get_type() == "MISSION_ACK" and ack.type == 0
    r = s.mission_current()
    from sitl.wire import Framer

    (cur,) = m.MAVLink(None).parse_buffer(Framer(1, 1).frame(r.fmt, r.payload))
    fence_id = current_plan_ids(cur)[1]
    assert fence_id != 0 and s.plans[1] == tuple(items)
    (count,) = replies(s, m.MAVLink_mission_request_list_message(1, 1, 1))
    assert count.count == 3
    (item0,) = replies(s, m.MAVLink_mission_request_int_message(1, 1, 0, 1))
    assert item0.get_type() == "MISSION_ITEM_INT" and item0.x == items[0].x_e7
    (legacy,) = replies(s, m.MAVLink_mission_request_message(1, 1, 1, 1))
    assert legacy.get_type() == "MISSION_ITEM"  # PX4 answers in the request's mode


def test_partial_write_is_never_applied():
    """An upload cut after 2 of 3 items leaves the old plan (PX4 replaces a plan only when the
    last item arrived); MISSION_WRITE_PARTIAL_LIST is not answered at all."""
    s = MissionServer(1)
    upload(s, [vertex(i) for i in range(3)])
    before = s.plans[1]
    replies(s, m.MAVLink_mission_count_message(1, 1, 3, 1))
    replies(s, item_to_message(vertex(0, 3), 1, 1))
    replies(s, item_to_message(vertex(1, 3), 1, 1))
    assert s.plans[1] == before
    assert replies(s, m.MAVLink_mission_write_partial_list_message(1, 1, 0, 1, 1)) == []


def test_px4_refusals():
    """NO_SPACE above 64 fence items; INVALID_PARAM1 for a 2-vertex polygon; UNSUPPORTED_FRAME
    for a local frame; ERROR for a second client's COUNT while receiving; an unexpected
    request seq aborts a download with ERROR."""
    s = MissionServer(1)
    (a,) = replies(s, m.MAVLink_mission_count_message(1, 1, MAX_COUNT[1] + 1, 1))
    assert a.type == 4
    replies(s, m.MAVLink_mission_count_message(1, 1, 2, 1))
    (a,) = replies(s, item_to_message(vertex(0, 2), 1, 1))
    assert a.type == 6
    replies(s, m.MAVLink_mission_count_message(1, 1, 3, 1))
    (a,) = replies(s, item_to_message(vertex(0, 3, frame=1), 1, 1))
    assert a.type == 2
    replies(s, m.MAVLink_mission_count_message(1, 1, 3, 1))
    other = m.MAVLink(None, srcSystem=254, srcComponent=191)
    (a,) = replies(s, m.MAVLink_mission_count_message(1, 1, 3, 1), mav=other)
    assert a.type == 1
    s2 = MissionServer(1)
    upload(s2, [vertex(i) for i in range(3)])
    replies(s2, m.MAVLink_mission_request_list_message(1, 1, 1))
    (a,) = replies(s2, m.MAVLink_mission_request_int_message(1, 1, 2, 1))
    assert a.get_type() == "MISSION_ACK" and a.type == 1


def test_clear_all_and_count_zero_clear():
    """MISSION_CLEAR_ALL(FENCE) and MISSION_COUNT 0 both leave an empty plan with id 0."""
    s = MissionServer(1)
    upload(s, [vertex(i) for i in range(3)])
    (a,) = replies(s, m.MAVLink_mission_clear_all_message(1, 1, 1))
    assert a.type == 0 and s.plans[1] == () and s.ids[1] == 0
    upload(s, [vertex(i) for i in range(3)])
    (a,) = replies(s, m.MAVLink_mission_count_message(1, 1, 0, 1))
    assert a.type == 0 and s.ids[1] == 0


def _zone_xy_radius(z):
    if isinstance(z, SphereZone):
        return ("circle", tuple(z.center_enu_m[:2]), z.radius_m)
    if isinstance(z, CylinderZone):
        return ("circle", tuple(z.center_enu_m), z.radius_m)
    assert isinstance(z, PolygonZone)
    return ("polygon", tuple(tuple(v) for v in z.vertices_enu_m), 0.0)


@pytest.mark.timeout(120)
def test_upload_then_check_autopilot_round_trips_every_bundled_mission():
    """Every bundled mission uploaded to the SITL over UDP and downloaded back: every zone
    within 1 cm (centre / vertices / radius), and for waypoint missions every waypoint within
    1 cm and the same on_complete."""
    port = free_udp_port()
    sitl = Sitl(
        SitlConfig(
            sim=SimConfig(boot_s=0.2),
            offboard_port=0,
            gcs_port=0,
            offboard_remote_port=port,
            gcs_remote_port=free_udp_port(),
        )
    )
    link = None
    try:
        sitl.start_thread()
        link = MavlinkTransport(parse_connection(f"udpin://127.0.0.1:{port}"))
        sysid = wait_autopilot(link, None, 10.0)
        for name in bundled_mission_names():
            mission = load_mission(name)
            upload_mission(link, sysid, mission)
            back, plan = fetch_mission(link, sysid)
            assert len(back.zones) == len(mission.zones), name
            for a, b in zip(mission.zones, back.zones):
                ka, pa, ra = _zone_xy_radius(a)
                kb, pb, rb = _zone_xy_radius(b)
                assert ka == kb and abs(ra - rb) < 0.01, name
                flat_a = [c for p in (pa if ka == "polygon" else (pa,)) for c in p]
                flat_b = [c for p in (pb if kb == "polygon" else (pb,)) for c in p]
                assert max(abs(x - y) for x, y in zip(flat_a, flat_b)) < 0.01, (name, a, b)
            if mission.kind == "waypoints":
                assert len(back.waypoints) == len(mission.waypoints), name
                for wa, wb in zip(mission.waypoints, back.waypoints):
                    assert math.dist(wa.position_enu_m, wb.position_enu_m) < 0.01, name
                assert back.on_complete == mission.on_complete
            assert plan.fence_id == sitl.missions.ids[1]
    finally:
        if link is not None:
            link.close()
        sitl.stop()
