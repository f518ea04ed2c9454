"""The SITL's mission manager: the vehicle's mission, fence and rally plans and the server side of
the MAVLink mission protocol, with PX4's rules (src/modules/mavlink/mavlink_mission.cpp).

Pure: `MissionServer.handle(msg, link_name, now_s)` returns the frames to send back on that link
(`Reply`: message format + payload bytes), `tick(now_s)` the timeout re-requests, and
`plan_changed` tells the endpoint to announce MISSION_CURRENT at once on every link. One
transfer at a time per vehicle, whatever the link (PX4 keeps its mission state static across
its MAVLink instances).

What PX4 does, and so does this (the protocol leaves these open):

* download: MISSION_REQUEST_LIST -> MISSION_COUNT(count, opaque_id = the plan's id); each
  MISSION_REQUEST(_INT) must be for the next item or the previous one again (a lost item), any
  other sequence number aborts with MISSION_ACK(ERROR); the item goes out as MISSION_ITEM_INT
  after MISSION_REQUEST_INT and as MISSION_ITEM after MISSION_REQUEST; a request outside a
  transfer is silently ignored; a new MISSION_REQUEST_LIST after all items were sent restarts
  even without the client's final ACK.
* upload: MISSION_COUNT -> MISSION_REQUEST_INT(0) ...; an item that is not the expected one is
  ignored (the re-request after 0.25 s without an item fixes it); MISSION_COUNT again before
  the first item re-sends the first request; a MISSION_COUNT while another transfer runs, or
  from a second client while receiving, gets MISSION_ACK(ERROR); more items than PX4 stores gets
  NO_SPACE; MISSION_COUNT 0 clears the plan (ACK ACCEPTED, id 0); the plan is replaced only when
  the last item arrived (ACK ACCEPTED with the new id), never partially; a duplicate of the last
  item after that is answered with ACCEPTED again. MISSION_ACK(UNSUPPORTED) from the client
  switches between MISSION_REQUEST_INT and MISSION_REQUEST; OPERATION_CANCELLED ends the transfer.
* no message for 5 s ends a transfer (PX4's MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT).
* partial lists: PX4 has no handler for MISSION_WRITE_PARTIAL_LIST / MISSION_REQUEST_PARTIAL_LIST,
  so they go unanswered; here too (the endpoint counts them).
* MISSION_CLEAR_ALL(type, 255 = all) clears when idle and ACKs ACCEPTED; busy: ERROR.
* capacity (PX4 dataman): fence 64 items, rally 8, mission 65534 (POSIX/SITL builds).
* every item's frame and command as PX4's mission manager takes them (mavlink_mission.cpp,
  parse_mavlink_mission_item): a global frame (GLOBAL, GLOBAL_RELATIVE_ALT; their _INT twins
  only in a MISSION_ITEM_INT, so a float MISSION_ITEM with an _INT frame is UNSUPPORTED_FRAME,
  as are the terrain and local frames) takes only position commands (waypoint, loiter, land,
  take-off, ROI, VTOL, gate, fence, rally, ...); MAV_FRAME_MISSION takes only the DO_/
  CONDITION_ ones (DO_CHANGE_SPEED, DO_JUMP, RTL, ...); any other pairing is UNSUPPORTED;
* fence items must use a global frame (else UNSUPPORTED_FRAME) and be polygon vertices
  (5001/5002, param1 = vertex count >= 3, else INVALID_PARAM1; the vertices of one polygon
  consecutive, else INVALID) or circles (5003/5004, param1 = radius > 0, else INVALID_PARAM1).
* plan ids: PX4 sends a CRC32 of the items as MISSION_COUNT / MISSION_ACK opaque_id and
  MISSION_CURRENT mission_id / fence_id / rally_points_id (0 for an empty plan). Here the CRC32
  (zlib) is taken over the packed items, not PX4's exact byte layout: the ids change exactly
  when the plan changes, but their values differ from a real PX4's for the same plan.

Where this SITL chose (PX4's behaviour not reproduced exactly, or the protocol silent):

* MISSION_CURRENT goes out on every link at 1 Hz of *simulated* time (lockstep: as fast as the
  offboard client steps it) and at once on every link after any plan change (upload, count-0
  upload, clear), so a client on another link than the uploader's learns the new ids within one
  round trip; PX4 streams it at each link's configured rate.
* uploads are accepted in every vehicle state, armed and in flight included (PX4 accepts fence
  and mission uploads in flight too); refusing a new mission during a flight is the daemon's
  decision (offboard.link.plan_watch), not the autopilot's.
* MISSION_CLEAR_ALL of a plan that is already empty changes nothing (no new id, no
  MISSION_CURRENT); MISSION_CLEAR_ALL(255) clears the three plans at once.
* the current mission item is reset to 0 whenever the mission is replaced; the SITL never
  advances it (it does not fly AUTO.MISSION), so MISSION_CURRENT.seq stays 0.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import common as mavlink

from offboard.link.mission_protocol import MissionItem, item_from_message
from sitl.wire import MessageFormat

MISSION, FENCE, RALLY = 0, 1, 2
TYPE_ALL = 255
#: PX4's dataman capacity per plan type (POSIX build for the mission)
MAX_COUNT = {MISSION: 65534, FENCE: 64, RALLY: 8}
RETRY_TIMEOUT_S = 0.25
PROTOCOL_TIMEOUT_S = 5.0
#: MAV_COMP_ID_MISSIONPLANNER: PX4 also answers mission messages addressed to it
COMP_MISSIONPLANNER = 190

ACCEPTED, ERROR, UNSUPPORTED_FRAME, NO_SPACE, INVALID, INVALID_PARAM1 = 0, 1, 2, 4, 5, 6
OPERATION_CANCELLED = 15
UNSUPPORTED = 3

POLY_INCLUSION, POLY_EXCLUSION, CIRCLE_INCLUSION, CIRCLE_EXCLUSION = 5001, 5002, 5003, 5004
GLOBAL_FRAMES = {0, 3, 5, 6, 10, 11}
#: PX4's parse_mavlink_mission_item: the global frames it takes (float frames always, the _INT
#: twins in int mode), MAV_FRAME_MISSION, and the commands each takes
PX4_FLOAT_GLOBAL, PX4_INT_GLOBAL, FRAME_MISSION = {0, 3}, {5, 6}, 2
PX4_POSITION_COMMANDS = frozenset(
    getattr(mavlink, f"MAV_CMD_{name}")
    for name in [
        "NAV_WAYPOINT",
        "NAV_LOITER_UNLIM",
        "NAV_LOITER_TIME",
        "NAV_LAND",
        "NAV_TAKEOFF",
        "NAV_LOITER_TO_ALT",
        "NAV_ROI",
        "DO_SET_ROI",
        "DO_SET_ROI_LOCATION",
        "NAV_VTOL_TAKEOFF",
        "NAV_VTOL_LAND",
        "CONDITION_GATE",
        "NAV_FENCE_RETURN_POINT",
        "NAV_FENCE_POLYGON_VERTEX_INCLUSION",
        "NAV_FENCE_POLYGON_VERTEX_EXCLUSION",
        "NAV_FENCE_CIRCLE_INCLUSION",
        "NAV_FENCE_CIRCLE_EXCLUSION",
        "NAV_RALLY_POINT",
        "COMPONENT_ARM_DISARM",
    ]
)
PX4_MISSION_FRAME_COMMANDS = frozenset(
    getattr(mavlink, f"MAV_CMD_{name}")
    for name in [
        "DO_JUMP",
        "NAV_ROI",
        "DO_SET_ROI",
        "DO_WINCH",
        "DO_GRIPPER",
        "DO_CHANGE_SPEED",
        "DO_SET_HOME",
        "DO_LAND_START",
        "DO_TRIGGER_CONTROL",
        "DO_DIGICAM_CONTROL",
        "DO_MOUNT_CONFIGURE",
        "DO_MOUNT_CONTROL",
        "DO_GIMBAL_MANAGER_PITCHYAW",
        "SET_CAMERA_FOCUS",
        "DO_GIMBAL_MANAGER_CONFIGURE",
        "IMAGE_START_CAPTURE",
        "IMAGE_STOP_CAPTURE",
        "VIDEO_START_CAPTURE",
        "VIDEO_STOP_CAPTURE",
        "DO_CONTROL_VIDEO",
        "DO_SET_CAM_TRIGG_DIST",
        "OBLIQUE_SURVEY",
        "DO_SET_CAM_TRIGG_INTERVAL",
        "SET_CAMERA_MODE",
        "SET_CAMERA_SOURCE",
        "DO_VTOL_TRANSITION",
        "NAV_DELAY",
        "NAV_RETURN_TO_LAUNCH",
        "DO_SET_ROI_WPNEXT_OFFSET",
        "DO_SET_ROI_NONE",
        "CONDITION_DELAY",
        "CONDITION_DISTANCE",
        "DO_SET_ACTUATOR",
        "COMPONENT_ARM_DISARM",
    ]
)

_FMT = {
    cls.msgname: MessageFormat(cls)
    for cls in (
        mavlink.MAVLink_mission_count_message,
        mavlink.MAVLink_mission_ack_message,
        mavlink.MAVLink_mission_request_int_message,
        mavlink.MAVLink_mission_request_message,
        mavlink.MAVLink_mission_item_int_message,
        mavlink.MAVLink_mission_item_message,
        mavlink.MAVLink_mission_current_message,
    )
}
#: payload layouts in wire order, extensions newer than pymavlink 2.4 included
_LAYOUT = {
    "MISSION_COUNT": struct.Struct("<HBBBI"),  # count, ts, tc, mission_type, opaque_id
    "MISSION_ACK": struct.Struct("<BBBBI"),  # ts, tc, type, mission_type, opaque_id
    "MISSION_REQUEST_INT": struct.Struct("<HBBB"),  # seq, ts, tc, mission_type
    "MISSION_REQUEST": struct.Struct("<HBBB"),
    "MISSION_ITEM_INT": struct.Struct("<ffffiifHHBBBBBB"),
    "MISSION_ITEM": struct.Struct("<fffffffHHBBBBBB"),
    "MISSION_CURRENT": struct.Struct("<HHBBIII"),  # seq, total, state, mode, 3 plan ids
}


@dataclass(frozen=True, slots=True)
class Reply:
    """One message to send: its format (msgid, CRC extra) and packed payload."""

    name: str
    payload: bytes

    @property
    def fmt(self) -> MessageFormat:
        return _FMT[self.name]


def _reply(name: str, *values) -> Reply:
    return Reply(name, _LAYOUT[name].pack(*values))


def plan_id(items: tuple[MissionItem, ...]) -> int:
    """CRC32 of the packed items (0 for an empty plan)."""
    if not items:
        return 0
    crc = 0
    for it in items:
        crc = zlib.crc32(
            struct.pack(
                "<HHB4fiifB",
                it.seq,
                it.command,
                it.frame,
                *it.params,
                it.x_e7,
                it.y_e7,
                it.z_m,
                it.mission_type,
            ),
            crc,
        )
    return crc or 1


@dataclass(slots=True)
class _Transfer:
    state: str = "idle"  # idle | sendlist | getlist
    mission_type: int = MISSION
    partner: tuple[int, int] = (0, 0)
    link: str = ""
    seq: int = 0
    count: int = 0
    items: list[MissionItem] = field(default_factory=list)
    last_sent_s: float = 0.0
    last_recv_s: float = 0.0


class MissionServer:
    """Mission, fence and rally plans of one vehicle (`plans[type]`, `ids[type]`) and its
    mission-protocol server. `sysid`: the vehicle's system id."""

    def __init__(self, sysid: int) -> None:
        self.sysid = sysid
        self.plans: dict[int, tuple[MissionItem, ...]] = {MISSION: (), FENCE: (), RALLY: ()}
        self.ids: dict[int, int] = {MISSION: 0, FENCE: 0, RALLY: 0}
        self.current_seq = 0
        self.int_mode = True
        self.plan_changed = False
        self.last_upload_done = -1  # seq + 1 of the last completed upload (duplicate ACKs)
        self._last_partner: tuple[int, int] = (0, 0)
        self.t = _Transfer()
        #: what was refused or ignored, for the endpoint's counters
        self.notes: list[str] = []

    # -- helpers ---------------------------------------------------------------------------
    def _for_us(self, msg) -> bool:
        return msg.target_system == self.sysid and msg.target_component in (1, COMP_MISSIONPLANNER, 0)

    def _ack(self, partner: tuple[int, int], code: int, mission_type: int, opaque: int = 0) -> Reply:
        return _reply("MISSION_ACK", partner[0], partner[1], code, mission_type, opaque)

    def _request(self, now_s: float) -> Reply:
        t = self.t
        t.last_sent_s = now_s
        name = "MISSION_REQUEST_INT" if self.int_mode else "MISSION_REQUEST"
        return _reply(name, t.seq, t.partner[0], t.partner[1], t.mission_type)

    def _item(self, seq: int, now_s: float) -> Reply:
        t = self.t
        t.last_sent_s = now_s
        it = self.plans[t.mission_type][seq]
        cur = 1 if (t.mission_type == MISSION and seq == self.current_seq) else 0
        if self.int_mode:
            return _reply(
                "MISSION_ITEM_INT",
                *it.params,
                it.x_e7,
                it.y_e7,
                it.z_m,
                seq,
                it.command,
                t.partner[0],
                t.partner[1],
                it.frame,
                cur,
                it.autocontinue,
                t.mission_type,
            )
        return _reply(
            "MISSION_ITEM",
            *it.params,
            it.x_e7 / 1e7,
            it.y_e7 / 1e7,
            it.z_m,
            seq,
            it.command,
            t.partner[0],
            t.partner[1],
            it.frame,
            cur,
            it.autocontinue,
            t.mission_type,
        )

    def _idle(self) -> None:
        self.t.state = "idle"

    def mission_current(self) -> Reply:
        """MISSION_CURRENT as PX4 sends it: total = mission count (UINT16_MAX when empty), the
        three plan ids."""
        n = len(self.plans[MISSION])
        return _reply(
            "MISSION_CURRENT",
            self.current_seq,
            n if n else 0xFFFF,
            0,
            0,
            self.ids[MISSION],
            self.ids[FENCE],
            self.ids[RALLY],
        )

    def _commit(self, mission_type: int, items: tuple[MissionItem, ...]) -> int:
        self.plans[mission_type] = items
        self.ids[mission_type] = plan_id(items)
        if mission_type == MISSION:
            self.current_seq = 0
        self.plan_changed = True
        return self.ids[mission_type]

    # -- input -------------------------------------------------------------------------------
    def handle(self, msg, link: str, now_s: float) -> list[Reply]:
        """A mission message received on `link`; returns the replies for that link."""
        kind = msg.get_type()
        if kind in ("MISSION_WRITE_PARTIAL_LIST", "MISSION_REQUEST_PARTIAL_LIST"):
            self.notes.append(f"{kind} ignored (PX4 has no handler)")
            return []
        if not hasattr(msg, "target_system") or not self._for_us(msg):
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        handler = {
            "MISSION_REQUEST_LIST": self._on_request_list,
            "MISSION_REQUEST_INT": self._on_request,
            "MISSION_REQUEST": self._on_request,
            "MISSION_ACK": self._on_ack,
            "MISSION_COUNT": self._on_count,
            "MISSION_ITEM_INT": self._on_item,
            "MISSION_ITEM": self._on_item,
            "MISSION_CLEAR_ALL": self._on_clear,
        }.get(kind)
        return [] if handler is None else handler(msg, src, link, now_s)

    def _on_request_list(self, msg, src, link, now_s) -> list[Reply]:
        t = self.t
        mtype = int(msg.mission_type)
        if mtype not in self.plans:
            return [self._ack(src, ERROR, mtype)]
        if t.state == "sendlist" and t.seq == t.count:
            self._idle()  # all sent, the client's ACK was lost: a new list may start
        if t.state != "idle" and not (t.state == "sendlist" and t.mission_type == mtype and t.partner == src):
            self.notes.append("MISSION_REQUEST_LIST ignored: busy")
            return []
        self.t = _Transfer(
            "sendlist", mtype, src, link, 0, len(self.plans[mtype]), last_sent_s=now_s, last_recv_s=now_s
        )
        return [_reply("MISSION_COUNT", self.t.count, src[0], src[1], mtype, self.ids[mtype])]

    def _on_request(self, msg, src, link, now_s) -> list[Reply]:
        self.int_mode = msg.get_type() == "MISSION_REQUEST_INT"
        t = self.t
        if t.state == "idle":
            return []  # PX4: silently ignored
        if src != t.partner:
            self.notes.append("MISSION_REQUEST from another partner rejected")
            return []
        if t.state != "sendlist" or int(msg.mission_type) != t.mission_type:
            return []
        t.last_recv_s = now_s
        seq = int(msg.seq)
        if seq == t.seq and t.seq < t.count:
            t.seq += 1
        elif seq != t.seq - 1:
            self._idle()
            return [self._ack(t.partner, ERROR, t.mission_type)]
        return [self._item(seq, now_s)]

    def _on_ack(self, msg, src, link, now_s) -> list[Reply]:
        t = self.t
        if src != t.partner:
            return []
        code = int(msg.type)
        if t.state == "sendlist" and t.mission_type == int(msg.mission_type):
            self._idle()
        elif t.state == "getlist":
            if code == UNSUPPORTED:
                self.int_mode = not self.int_mode
                return [self._request(now_s)]
            if code == OPERATION_CANCELLED:
                self._idle()
        return []

    def _on_count(self, msg, src, link, now_s) -> list[Reply]:
        t = self.t
        mtype = int(msg.mission_type)
        count = int(msg.count)
        if t.state == "getlist":
            t.last_recv_s = now_s
            if src != t.partner:
                return [self._ack(src, ERROR, mtype)]
            if t.seq == 0:
                return [self._request(now_s)]  # our first request was lost
            return [self._ack(t.partner, ERROR, t.mission_type)]
        if t.state != "idle":
            return [self._ack(src, ERROR, mtype)]
        if mtype not in self.plans:
            return [self._ack(src, INVALID, mtype)]
        if count > MAX_COUNT[mtype]:
            return [self._ack(src, NO_SPACE, mtype)]
        if count == 0:
            self._commit(mtype, ())
            self.last_upload_done = -1
            return [self._ack(src, ACCEPTED, mtype, 0)]
        self.t = _Transfer("getlist", mtype, src, link, 0, count, last_recv_s=now_s)
        self.int_mode = True
        return [self._request(now_s)]

    def _on_item(self, msg, src, link, now_s) -> list[Reply]:
        t = self.t
        self.int_mode = msg.get_type() == "MISSION_ITEM_INT"
        item = item_from_message(msg)
        if t.state == "idle":
            if src == self._last_partner and item.seq + 1 == self.last_upload_done:
                mtype = item.mission_type
                return [self._ack(src, ACCEPTED, mtype, self.ids.get(mtype, 0))]
            return [self._ack(src, ERROR, item.mission_type)]
        if src != t.partner:
            return []
        if item.mission_type != t.mission_type:
            return [self._ack(t.partner, ERROR, t.mission_type)]
        if t.state != "getlist":
            return [self._ack(t.partner, ERROR, t.mission_type)]
        t.last_recv_s = now_s
        if item.seq != t.seq:
            return []  # not the expected item: ignored (PX4)
        code = self._check_item(item)
        if code != ACCEPTED:
            self._idle()
            return [self._ack(t.partner, code, t.mission_type)]
        t.items.append(item)
        t.seq += 1
        if t.seq < t.count:
            return [self._request(now_s)]
        items = tuple(t.items)
        if t.mission_type == FENCE and not _fence_polygons_consistent(items):
            self._idle()
            return [self._ack(t.partner, INVALID, t.mission_type)]
        new_id = self._commit(t.mission_type, items)
        self._last_partner = t.partner
        self.last_upload_done = t.seq
        self._idle()
        return [self._ack(t.partner, ACCEPTED, t.mission_type, new_id)]

    def _check_item(self, item: MissionItem) -> int:
        frame = item.frame
        if frame in PX4_FLOAT_GLOBAL or (self.int_mode and frame in PX4_INT_GLOBAL):
            if item.command not in PX4_POSITION_COMMANDS:
                return UNSUPPORTED
        elif frame == FRAME_MISSION:
            if item.command not in PX4_MISSION_FRAME_COMMANDS:
                return UNSUPPORTED
        else:
            return UNSUPPORTED_FRAME
        if item.mission_type != FENCE:
            return ACCEPTED
        if item.frame not in GLOBAL_FRAMES:
            return UNSUPPORTED_FRAME
        if item.command in (POLY_INCLUSION, POLY_EXCLUSION):
            return ACCEPTED if item.params[0] >= 3 else INVALID_PARAM1
        if item.command in (CIRCLE_INCLUSION, CIRCLE_EXCLUSION):
            r = item.params[0]
            return ACCEPTED if math.isfinite(r) and r > 0 else INVALID_PARAM1
        return UNSUPPORTED

    def _on_clear(self, msg, src, link, now_s) -> list[Reply]:
        mtype = int(msg.mission_type)
        if self.t.state != "idle":
            return [self._ack(src, ERROR, mtype)]
        types = list(self.plans) if mtype == TYPE_ALL else [mtype] if mtype in self.plans else []
        if not types:
            return [self._ack(src, INVALID, mtype)]
        for k in types:
            if self.plans[k]:
                self._commit(k, ())
        return [self._ack(src, ACCEPTED, mtype)]

    # -- timers ------------------------------------------------------------------------------
    def tick(self, now_s: float) -> tuple[str, list[Reply]]:
        """(link, replies): the re-request of an upload item unanswered for 0.25 s, and the end
        of a transfer silent for 5 s."""
        t = self.t
        if t.state == "getlist" and now_s - t.last_sent_s > RETRY_TIMEOUT_S:
            if now_s - t.last_recv_s > PROTOCOL_TIMEOUT_S:
                self._idle()
                self.notes.append("mission transfer timed out")
                return t.link, []
            return t.link, [self._request(now_s)]
        if t.state != "idle" and now_s - t.last_recv_s > PROTOCOL_TIMEOUT_S:
            self._idle()
            self.notes.append("mission transfer timed out")
        return t.link, []


def _fence_polygons_consistent(items: tuple[MissionItem, ...]) -> bool:
    """Every polygon's vertices are consecutive, as many as each one's param1 says, with the
    same command and count."""
    i = 0
    while i < len(items):
        it = items[i]
        if it.command in (POLY_INCLUSION, POLY_EXCLUSION):
            n = int(it.params[0])
            group = items[i : i + n]
            if len(group) != n or any(g.command != it.command or int(g.params[0]) != n for g in group):
                return False
            i += n
        else:
            i += 1
    return True
