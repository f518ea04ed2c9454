"""The mission-protocol client (offboard.link.mission_protocol) against a scripted fake autopilot:
exact messages out, exact timings of the re-sends, every MAV_MISSION_RESULT, dropped and
out-of-order items, the legacy MISSION_ITEM, uploads. Independent evidence: the message
sequences of the MAVLink mission protocol (mavlink.io/en/services/mission.html) and PX4's
mavlink_mission.cpp, written out by hand here; extension fields are packed by hand (struct) and
parsed back through pymavlink's own parser."""

from __future__ import annotations

import struct

import pytest
from pymavlink.dialects.v20 import common as m

from offboard.errors import MissionTransferError
from offboard.link.mission_protocol import (
    MISSION_RESULTS,
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    MissionClient,
    MissionItem,
    MissionTransferConfig,
    current_plan_ids,
    item_to_message,
)

CFG = MissionTransferConfig(
    target_system=1, target_component=1, ack_timeout_s=1.5, item_timeout_s=0.25, max_retries=5
)


def wire(cls, payload: bytes):
    """A message of `cls` built from raw payload bytes (extensions included), through pymavlink's
    parser, as it would arrive from an autopilot with a newer MAVLink than pymavlink's."""
    from sitl.wire import Framer, MessageFormat

    frame = Framer(1, 1).frame(MessageFormat(cls), payload)
    parser = m.MAVLink(None)
    (msg,) = parser.parse_buffer(frame)
    return msg


def count_msg(n: int, mission_type: int = 0, opaque_id: int = 0):
    return wire(m.MAVLink_mission_count_message, struct.pack("<HBBBI", n, 254, 191, mission_type, opaque_id))


def ack_msg(code: int, mission_type: int = 0, opaque_id: int = 0):
    return wire(m.MAVLink_mission_ack_message, struct.pack("<BBBBI", 254, 191, code, mission_type, opaque_id))


def item(seq: int, mission_type: int = 0, lat: float = 47.4, cmd: int = 16) -> MissionItem:
    return MissionItem(
        seq, 6, cmd, (0.0, 0.0, 0.0, 90.0), int(round(lat * 1e7)), 85455940, 10.0 + seq, mission_type
    )


def item_msg(it: MissionItem, legacy: bool = False):
    return item_to_message(it, 254, 191, legacy=legacy)


def kinds(msgs) -> list[tuple]:
    out = []
    for x in msgs:
        t = x.get_type()
        if t in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ITEM_INT", "MISSION_ITEM"):
            out.append((t, x.seq, x.mission_type))
        elif t == "MISSION_ACK":
            out.append((t, x.type, x.mission_type))
        elif t == "MISSION_COUNT":
            out.append((t, x.count, x.mission_type))
        else:
            out.append((t, x.mission_type))
    return out


def test_download_exact_sequence_and_opaque_id():
    """REQUEST_LIST -> COUNT 2 (opaque id 77) -> REQUEST_INT 0 -> ITEM 0 -> REQUEST_INT 1 ->
    ITEM 1 -> ACK ACCEPTED; result has both items in order and the COUNT's opaque id."""
    c = MissionClient(CFG)
    assert kinds(c.download(MISSION_TYPE_FENCE, 0.0)) == [("MISSION_REQUEST_LIST", 1)]
    out = c.on_message(count_msg(2, MISSION_TYPE_FENCE, 77), 0.1)
    assert kinds(out) == [("MISSION_REQUEST_INT", 0, 1)]
    assert out[0].target_system == 1 and out[0].target_component == 1
    assert kinds(c.on_message(item_msg(item(0, 1)), 0.2)) == [("MISSION_REQUEST_INT", 1, 1)]
    assert kinds(c.on_message(item_msg(item(1, 1)), 0.3)) == [("MISSION_ACK", 0, 1)]
    assert not c.busy and c.error is None
    assert [i.seq for i in c.result.items] == [0, 1] and c.result.opaque_id == 77
    assert c.result.items[1] == item(1, 1)


def test_empty_plan_is_acked_at_once():
    """COUNT 0: the client sends ACK ACCEPTED and succeeds with no items (protocol: no item
    requests for an empty plan)."""
    c = MissionClient(CFG)
    c.download(MISSION_TYPE_MISSION, 0.0)
    assert kinds(c.on_message(count_msg(0), 0.1)) == [("MISSION_ACK", 0, 0)]
    assert c.result.items == ()


def test_request_list_resent_on_qgc_timing_then_gives_up():
    """No COUNT: REQUEST_LIST again every 1.5 s (QGC's ack timeout), 5 re-sends, then a
    MissionTransferError naming the 6 tries."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    assert c.tick(1.49) == []
    sent = [kinds(c.tick(1.5 * k)) for k in range(1, 6)]
    assert sent == [[("MISSION_REQUEST_LIST", 0)]] * 5
    assert c.tick(9.0) == []
    assert isinstance(c.error, MissionTransferError) and "6 MISSION_REQUEST_LIST" in str(c.error)
    assert c.error.exit_code == 4


def test_dropped_item_is_re_requested_after_item_timeout():
    """Item 1 lost once: REQUEST_INT 1 again 0.25 s later (QGC's retry timeout); the transfer
    completes and records one re-send."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    c.on_message(count_msg(3), 0.0)
    c.on_message(item_msg(item(0)), 0.01)  # -> request 1, lost in the air
    assert c.tick(0.2) == []
    out = c.tick(0.26)
    assert kinds(out) == [("MISSION_REQUEST_INT", 1, 0)]
    c.on_message(item_msg(item(1)), 0.3)
    assert kinds(c.on_message(item_msg(item(2)), 0.31)) == [("MISSION_ACK", 0, 0)]
    assert c.result.retries == 1 and len(c.result.items) == 3


def test_partial_list_gives_up_with_cancel_and_names_missing_items():
    """Item 2 of 4 never comes: 5 re-requests, then MISSION_ACK OPERATION_CANCELLED (PX4 goes
    idle at once) and an error saying 2 of 4 arrived and which are missing."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    c.on_message(count_msg(4), 0.0)
    c.on_message(item_msg(item(0)), 0.0)
    c.on_message(item_msg(item(1)), 0.0)
    for k in range(1, 6):
        assert kinds(c.tick(0.25 * k)) == [("MISSION_REQUEST_INT", 2, 0)]
    assert kinds(c.tick(0.25 * 6)) == [("MISSION_ACK", 15, 0)]
    assert "2 of 4" in str(c.error) and "missing seq 2, 3" in str(c.error)


def test_out_of_order_and_duplicate_items():
    """Items 2 then 0 then 0 again then 1 (a reordering link): every item is kept once, the
    duplicate counted, and the plan completes in sequence order."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    c.on_message(count_msg(3), 0.0)
    assert c.on_message(item_msg(item(2)), 0.01) == []  # ahead of the request for 0: wait
    assert kinds(c.on_message(item_msg(item(0)), 0.02)) == [("MISSION_REQUEST_INT", 1, 0)]
    assert c.on_message(item_msg(item(0)), 0.03) == []
    assert kinds(c.on_message(item_msg(item(1)), 0.04)) == [("MISSION_ACK", 0, 0)]
    assert [i.seq for i in c.result.items] == [0, 1, 2] and c.stats.duplicates == 1


def test_legacy_mission_item_answer_is_accepted():
    """An autopilot answering MISSION_REQUEST_INT with the float MISSION_ITEM: the item is taken
    (latitude to 1e-7 deg, as float32 carries it) and the transfer goes on."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    c.on_message(count_msg(1), 0.0)
    legacy = m.MAVLink_mission_item_message(
        254, 191, 0, 3, 16, 0, 1, 0, 0, 0, 0, 47.3977419, 8.5455938, 12.0, 0
    )
    assert kinds(c.on_message(legacy, 0.1)) == [("MISSION_ACK", 0, 0)]
    got = c.result.items[0]
    assert abs(got.lat_deg - 47.3977419) < 5e-6 and got.frame == 3 and got.z_m == 12.0


def test_unsupported_request_int_falls_back_to_mission_request():
    """MISSION_ACK UNSUPPORTED to MISSION_REQUEST_INT: the same seq is asked for again with the
    legacy MISSION_REQUEST (as PX4 switches modes on UNSUPPORTED)."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    c.on_message(count_msg(1), 0.0)
    assert kinds(c.on_message(ack_msg(3), 0.1)) == [("MISSION_REQUEST", 0, 0)]
    assert c.busy


@pytest.mark.parametrize("code", [k for k in MISSION_RESULTS if k != 0])
def test_every_mission_result_error_ends_the_download(code):
    """Each MAV_MISSION_RESULT except ACCEPTED (and UNSUPPORTED before COUNT, same path) ends the
    download with an error naming the result and a sentence of what to do."""
    c = MissionClient(CFG)
    c.download(0, 0.0)
    c.on_message(ack_msg(code), 0.1)
    name, meaning = MISSION_RESULTS[code]
    assert not c.busy and c.error is not None and c.error.result == name
    assert name in str(c.error) and meaning in str(c.error)


@pytest.mark.parametrize("code", [k for k in MISSION_RESULTS if k != 0])
def test_every_mission_result_error_ends_the_upload(code):
    """The final MISSION_ACK of an upload with any result but ACCEPTED fails the upload with
    that result named."""
    c = MissionClient(CFG)
    c.upload(0, [item(0)], 0.0)
    c.on_message(m.MAVLink_mission_request_int_message(254, 191, 0, 0), 0.1)
    c.on_message(ack_msg(code), 0.2)
    assert c.error is not None and c.error.result == MISSION_RESULTS[code][0]


def test_upload_exact_sequence_answers_repeats_and_legacy_requests():
    """COUNT 2 -> REQUEST_INT 0 -> ITEM_INT 0 -> REQUEST_INT 0 again -> ITEM_INT 0 ->
    MISSION_REQUEST 1 (legacy) -> MISSION_ITEM_INT 1 (the real PX4 answers a float MISSION_ITEM
    with an _INT frame with UNSUPPORTED_FRAME, and takes MISSION_ITEM_INT after a legacy
    request) -> ACK ACCEPTED with opaque id 99."""
    c = MissionClient(CFG)
    items = [item(0, 1), item(1, 1)]
    assert kinds(c.upload(MISSION_TYPE_FENCE, items, 0.0)) == [("MISSION_COUNT", 2, 1)]
    req = m.MAVLink_mission_request_int_message
    assert kinds(c.on_message(req(254, 191, 0, 1), 0.1)) == [("MISSION_ITEM_INT", 0, 1)]
    out = c.on_message(req(254, 191, 0, 1), 0.2)
    assert kinds(out) == [("MISSION_ITEM_INT", 0, 1)] and out[0].x == items[0].x_e7
    out = c.on_message(m.MAVLink_mission_request_message(254, 191, 1, 1), 0.3)
    assert kinds(out) == [("MISSION_ITEM_INT", 1, 1)] and out[0].x == items[1].x_e7
    c.on_message(ack_msg(0, 1, 99), 0.4)
    assert c.result is not None and c.result.opaque_id == 99


def test_upload_count_resent_until_first_request():
    """No request: COUNT again every 1.5 s, 5 times, then an error; a request stops the
    re-sends."""
    c = MissionClient(CFG)
    c.upload(0, [item(0)], 0.0)
    assert kinds(c.tick(1.5)) == [("MISSION_COUNT", 1, 0)]
    c.on_message(m.MAVLink_mission_request_int_message(254, 191, 0, 0), 1.6)
    assert c.tick(3.2) == []  # waits for the autopilot (it re-requests on its own)
    c2 = MissionClient(CFG)
    c2.upload(0, [item(0)], 0.0)
    for k in range(1, 7):
        c2.tick(1.5 * k)
    assert "no MISSION_REQUEST after 6 MISSION_COUNT" in str(c2.error)


def test_messages_of_another_plan_type_are_ignored():
    """A FENCE download ignores a MISSION-type COUNT and items (counted), as PX4 ignores a
    request of the wrong type."""
    c = MissionClient(CFG)
    c.download(MISSION_TYPE_FENCE, 0.0)
    assert c.on_message(count_msg(3, MISSION_TYPE_MISSION), 0.1) == []
    assert c.busy and c.stats.ignored == 1


def test_mission_current_plan_ids_from_extension_bytes():
    """mission_id / fence_id / rally_points_id decoded from the extension bytes pymavlink 2.4
    does not know."""
    msg = wire(m.MAVLink_mission_current_message, struct.pack("<HHBBIII", 0, 3, 1, 0, 11, 22, 33))
    assert current_plan_ids(msg) == (11, 22, 33)
    short = wire(m.MAVLink_mission_current_message, struct.pack("<HHBB", 0, 3, 1, 0))
    assert current_plan_ids(short) == (0, 0, 0)
