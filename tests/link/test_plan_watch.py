"""MISSION_CURRENT's plan ids -> fence re-downloads (offboard.link.plan_watch.PlanWatcher)
against a scripted fake autopilot: exact messages out for a fence change mid-flight, nothing at
all for a stale fence_id, an id announced during a download fetched after it, a mission change
refused with one log line per id, a failed download retried at the next MISSION_CURRENT.
Independent evidence: the message sequence of the MAVLink mission protocol written out by hand,
extension fields packed by hand (struct) and parsed back through pymavlink's own parser."""

from __future__ import annotations

import struct

from pymavlink.dialects.v20 import common as m

from offboard.link.mission_protocol import MISSION_TYPE_FENCE, MissionTransferConfig, current_plan_ids
from offboard.link.plan_watch import PlanWatcher
from tests.link.test_mission_protocol import count_msg, item, item_msg, kinds, wire

CFG = MissionTransferConfig(target_system=1, target_component=1)
FENCE = MISSION_TYPE_FENCE


def current(mission_id: int, fence_id: int, rally_id: int = 0):
    """MISSION_CURRENT with the three plan ids (extensions), as PX4 v1.14+ sends it."""
    msg = wire(
        m.MAVLink_mission_current_message, struct.pack("<HHBBIII", 0, 3, 0, 0, mission_id, fence_id, rally_id)
    )
    assert current_plan_ids(msg) == (mission_id, fence_id, rally_id)
    return msg


def on_current(w: PlanWatcher, msg, now_s: float):
    return w.on_mission_current(*current_plan_ids(msg)[:2], now_s)


def test_stale_fence_id_sends_nothing():
    """The fence id the daemon has, announced again and again (1 Hz): no message, no event."""
    w = PlanWatcher(11, 22, CFG)
    for k in range(5):
        assert on_current(w, current(11, 22), float(k)) == []
        assert w.tick(k + 0.5) == []
    assert w.events == [] and w.downloads_started == 0 and w.take_fence() is None


def test_fence_change_mid_flight_exact_messages():
    """fence_id 22 -> 33: REQUEST_LIST(fence) -> COUNT 2 (id 33) -> REQUEST_INT 0 -> ITEM 0 ->
    REQUEST_INT 1 -> ITEM 1 -> ACK ACCEPTED; the new fence is handed over once with id 33, then
    id 33 is stale."""
    w = PlanWatcher(11, 22, CFG)
    out = on_current(w, current(11, 33), 0.0)
    assert kinds(out) == [("MISSION_REQUEST_LIST", FENCE)]
    assert (out[0].target_system, out[0].target_component) == (1, 1)
    assert on_current(w, current(11, 33), 0.01) == []  # repeated while fetching it: nothing
    assert kinds(w.on_message(count_msg(2, FENCE, 33), 0.02)) == [("MISSION_REQUEST_INT", 0, 1)]
    assert kinds(w.on_message(item_msg(item(0, FENCE, cmd=5004)), 0.03)) == [("MISSION_REQUEST_INT", 1, 1)]
    assert kinds(w.on_message(item_msg(item(1, FENCE, cmd=5004)), 0.04)) == [("MISSION_ACK", 0, 1)]
    got = w.take_fence()
    assert got is not None and got.opaque_id == 33 and [i.seq for i in got.items] == [0, 1]
    assert w.take_fence() is None and w.fence_id == 33
    assert on_current(w, current(11, 33), 1.0) == []
    texts = [t for _, t in w.events]
    assert texts[0] == "fence changed on the autopilot (id 22 -> 33): downloading it"
    assert texts[1] == "fence download: 2 item(s), id 33"


def test_dropped_item_is_re_requested_after_the_item_timeout():
    """ITEM 0 lost: REQUEST_INT 0 again 0.25 s later (QGC's item timeout), then it completes."""
    w = PlanWatcher(11, 22, CFG)
    on_current(w, current(11, 44), 0.0)
    w.on_message(count_msg(1, FENCE, 44), 0.1)
    assert w.tick(0.3) == []
    assert kinds(w.tick(0.35)) == [("MISSION_REQUEST_INT", 0, 1)]
    assert kinds(w.on_message(item_msg(item(0, FENCE, cmd=5004)), 0.4)) == [("MISSION_ACK", 0, 1)]
    assert w.take_fence().opaque_id == 44


def test_fence_announced_during_a_download_is_fetched_after_it():
    """33 announced, then 44 while 33 is being fetched: 33 is handed over, and REQUEST_LIST for
    44 goes out with the final ACK of 33's download."""
    w = PlanWatcher(11, 22, CFG)
    on_current(w, current(11, 33), 0.0)
    assert on_current(w, current(11, 44), 0.01) == []
    w.on_message(count_msg(1, FENCE, 33), 0.02)
    out = w.on_message(item_msg(item(0, FENCE, cmd=5004)), 0.03)
    assert kinds(out) == [("MISSION_ACK", 0, 1), ("MISSION_REQUEST_LIST", FENCE)]
    assert w.take_fence().opaque_id == 33
    w.on_message(count_msg(0, FENCE, 0), 0.04)  # 44 is an empty fence, COUNT without opaque id
    got = w.take_fence()
    assert got is not None and got.items == () and got.opaque_id == 44  # opaque 0: announced id


def test_mission_change_is_refused_with_one_line_per_id():
    w = PlanWatcher(11, 22, CFG)
    for k in range(3):
        assert on_current(w, current(12, 22), float(k)) == []
    on_current(w, current(13, 22), 3.0)
    assert [t for _, t in w.events] == [
        "mission changed on the autopilot (id 11 -> 12) during the flight: refused, the flight "
        "continues on the plan it started with",
        "mission changed on the autopilot (id 11 -> 13) during the flight: refused, the flight "
        "continues on the plan it started with",
    ]
    assert w.mission_id == 11 and w.downloads_started == 0


def test_failed_download_keeps_the_old_fence_and_is_retried_at_the_next_mission_current():
    """No MISSION_COUNT: REQUEST_LIST re-sent every 1.5 s, 6 in all, then failure (logged, the
    fence id held stays 22); the next MISSION_CURRENT with 33 starts a new download."""
    w = PlanWatcher(11, 22, CFG)
    sent = kinds(on_current(w, current(11, 33), 0.0))
    t = 0.0
    while w.busy and t < 20.0:
        t += 0.05
        sent += kinds(w.tick(t))
    assert sent == [("MISSION_REQUEST_LIST", FENCE)] * 6 and not w.busy
    assert w.fence_id == 22 and w.take_fence() is None
    assert "fence download failed" in w.events[-1][1]
    assert kinds(on_current(w, current(11, 33), t + 1.0)) == [("MISSION_REQUEST_LIST", FENCE)]


def _fail_download(w: PlanWatcher, t: float) -> float:
    """Tick an unanswered download (no MISSION_COUNT ever) until it gives up; the time then."""
    while w.busy:
        t += 0.05
        w.tick(t)
    return t


def test_stale_s_counts_from_the_first_announcement_while_downloads_fail():
    """fence 33 announced at t = 2 s and never downloadable: stale_s is 0 before, then the time
    since 2 s through the first failed download, the MISSION_CURRENT that restarts it and the
    second failure; failed_downloads counts both and last_error names the timeout."""
    w = PlanWatcher(11, 22, CFG)
    on_current(w, current(11, 22), 1.0)
    assert w.stale_s(1.5) == 0.0
    on_current(w, current(11, 33), 2.0)
    t = _fail_download(w, 2.0)
    assert w.stale_s(t) == t - 2.0 and w.failed_downloads == 1
    on_current(w, current(11, 33), t + 1.0)
    t = _fail_download(w, t + 1.0)
    assert w.stale_s(t) == t - 2.0 and w.failed_downloads == 2
    assert w.outstanding_fence_id == 33 and "MISSION_COUNT" in w.last_error


def test_stale_s_ends_when_the_fence_arrives_or_the_id_goes_back():
    """A download of 33 that succeeds after a failed one ends the staleness (0, no failures
    counted); an announced 44 going back to the held 33 ends it too."""
    w = PlanWatcher(11, 22, CFG)
    on_current(w, current(11, 33), 0.0)
    t = _fail_download(w, 0.0)
    on_current(w, current(11, 33), t + 1.0)
    w.on_message(count_msg(1, FENCE, 33), t + 1.1)
    w.on_message(item_msg(item(0, FENCE, cmd=5004)), t + 1.2)
    assert w.take_fence().opaque_id == 33
    assert w.stale_s(t + 5.0) == 0.0 and w.failed_downloads == 0
    on_current(w, current(11, 44), t + 6.0)
    assert w.stale_s(t + 7.0) == 1.0
    on_current(w, current(11, 33), t + 7.5)
    assert w.stale_s(t + 8.0) == 0.0
