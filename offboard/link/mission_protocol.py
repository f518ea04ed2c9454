"""The MAVLink mission protocol (client side) as a pure state machine: download and upload of
MISSION / FENCE / RALLY plans.

Like `offboard.link.protocol`, nothing here reads a clock or touches a socket: the caller passes
the time (`now_s`, monotonic wall clock) and every received mission message, and sends the
messages each call returns, in order. Tests drive it with exact times and assert exact messages.

Download (https://mavlink.io/en/services/mission.html)::

    -> MISSION_REQUEST_LIST(type)            resent every `ack_timeout_s` until MISSION_COUNT
    <- MISSION_COUNT(n, opaque_id)           n = 0: -> MISSION_ACK(ACCEPTED), done (empty plan)
    -> MISSION_REQUEST_INT(seq)              the lowest sequence number not received yet
    <- MISSION_ITEM_INT(seq) (or MISSION_ITEM, the legacy float message: accepted as well)
       ...                                   a request unanswered for `item_timeout_s` is resent
    -> MISSION_ACK(ACCEPTED)                 when all n items are in

Upload::

    -> MISSION_COUNT(n)                      resent every `ack_timeout_s` until the first request
    <- MISSION_REQUEST_INT(seq) / MISSION_REQUEST(seq)
    -> MISSION_ITEM_INT(seq)                 (each request answered, repeats included; a legacy
                                             MISSION_REQUEST too: PX4 then switches to int mode)
    <- MISSION_ACK(ACCEPTED, opaque_id)      done; any other result fails the upload

Timing is QGroundControl's PlanManager: `ack_timeout_s` 1.5 s while waiting passively (for
MISSION_COUNT, the first request, the final ACK), `item_timeout_s` 0.25 s before re-requesting an
item, `max_retries` 5 re-sends in a row without progress (progress resets the count, as in QGC
and MAVSDK's MavlinkMissionTransferClient). Items may arrive in any order (each one not yet
received is kept; the next request is for the lowest missing one); items of another mission type
or beyond the count are ignored and counted. A MISSION_ACK(UNSUPPORTED) to MISSION_REQUEST_INT
makes the client fall back to the legacy MISSION_REQUEST (PX4 switches between the two the same
way). When a download gives up, it sends MISSION_ACK(OPERATION_CANCELLED), which puts PX4's
mission manager back to idle at once instead of after its 5 s protocol timeout. Every
MAV_MISSION_RESULT other than ACCEPTED ends the transfer with a `MissionTransferError` naming
the result and what to do.

MISSION_COUNT.opaque_id, MISSION_ACK.opaque_id and MISSION_CURRENT.mission_id / fence_id /
rally_points_id are MAVLink 2 extension fields that pymavlink 2.4 does not decode: they are read
from the payload bytes (`extension_u32`).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from enum import Enum

from pymavlink.dialects.v20 import common as mavlink2

from offboard.errors import MissionTransferError
from offboard.link.messages import MAVLinkMessage
from offboard.mission_item import MISSION_TYPE_FENCE as MISSION_TYPE_FENCE  # re-exported
from offboard.mission_item import MISSION_TYPE_MISSION as MISSION_TYPE_MISSION  # re-exported
from offboard.mission_item import MISSION_TYPE_RALLY as MISSION_TYPE_RALLY  # re-exported
from offboard.mission_item import MissionItem as MissionItem  # re-exported (was defined here)

MISSION_TYPE_NAMES = {
    MISSION_TYPE_MISSION: "mission",
    MISSION_TYPE_FENCE: "fence",
    MISSION_TYPE_RALLY: "rally",
}

MAV_MISSION_ACCEPTED = 0
MAV_MISSION_UNSUPPORTED = 3
MAV_MISSION_OPERATION_CANCELLED = 15

#: MAV_MISSION_RESULT -> (name, what it means / what to do)
MISSION_RESULTS: dict[int, tuple[str, str]] = {
    0: ("ACCEPTED", "accepted"),
    1: (
        "ERROR",
        "the autopilot reported a generic error (another transfer in progress, or "
        "its storage failed); retry, and check its messages",
    ),
    2: (
        "UNSUPPORTED_FRAME",
        "an item uses a coordinate frame the autopilot does not accept; "
        "use global frames (MAV_FRAME_GLOBAL_INT / _RELATIVE_ALT_INT)",
    ),
    3: ("UNSUPPORTED", "an item's command is not supported by the autopilot"),
    4: (
        "NO_SPACE",
        "the plan has more items than the autopilot can store (PX4: 64 fence "
        "items, 8 rally points); simplify it",
    ),
    5: ("INVALID", "an item or its parameters are invalid (e.g. a fence polygon with a wrong vertex count)"),
    6: ("INVALID_PARAM1", "param1 of an item is invalid"),
    7: ("INVALID_PARAM2", "param2 of an item is invalid"),
    8: ("INVALID_PARAM3", "param3 of an item is invalid"),
    9: ("INVALID_PARAM4", "param4 of an item is invalid"),
    10: ("INVALID_PARAM5_X", "x (latitude) of an item is invalid"),
    11: ("INVALID_PARAM6_Y", "y (longitude) of an item is invalid"),
    12: ("INVALID_PARAM7", "z (altitude) of an item is invalid"),
    13: ("INVALID_SEQUENCE", "an item arrived out of sequence; retry the transfer"),
    14: ("DENIED", "the autopilot refused the plan (e.g. it does not accept a new one now)"),
    15: ("OPERATION_CANCELLED", "the autopilot cancelled the transfer"),
}


def result_name(code: int) -> str:
    return MISSION_RESULTS.get(code, (f"result {code}", ""))[0]


def extension_u32(msg: MAVLinkMessage, offset: int, count: int = 1) -> tuple[int, ...]:
    """`count` little-endian uint32 fields at byte `offset` of the message's payload, zero when
    the payload is shorter (MAVLink 2 trims trailing zeros; extensions absent = 0)."""
    buf = bytes(msg.get_msgbuf())
    if buf and buf[0] == 0xFD:
        payload = buf[10 : 10 + buf[1]]
    elif buf and buf[0] == 0xFE:
        payload = buf[6 : 6 + buf[1]]
    else:
        payload = b""
    need = offset + 4 * count
    payload = (payload + bytes(max(0, need - len(payload))))[:need]
    return struct.unpack_from(f"<{count}I", payload, offset)


def count_opaque_id(msg: MAVLinkMessage) -> int:
    """MISSION_COUNT.opaque_id (wire: count u16, target_system, target_component, mission_type,
    opaque_id u32 at byte 5)."""
    return extension_u32(msg, 5)[0]


def ack_opaque_id(msg: MAVLinkMessage) -> int:
    """MISSION_ACK.opaque_id (wire: target_system, target_component, type, mission_type,
    opaque_id u32 at byte 4)."""
    return extension_u32(msg, 4)[0]


def current_plan_ids(msg: MAVLinkMessage) -> tuple[int, int, int]:
    """MISSION_CURRENT (mission_id, fence_id, rally_points_id) (wire: seq u16, total u16,
    mission_state, mission_mode, then the three u32 at byte 6)."""
    a, b, c = extension_u32(msg, 6, 3)
    return a, b, c


def item_from_message(msg: MAVLinkMessage) -> MissionItem:
    """A `MissionItem` from MISSION_ITEM_INT, or the legacy MISSION_ITEM (float degrees; its
    global frames 0/3/10 are kept, the conversion treats them like their _INT twins)."""
    legacy = msg.get_type() == "MISSION_ITEM"
    x = int(round(msg.x * 1e7)) if legacy else int(msg.x)
    y = int(round(msg.y * 1e7)) if legacy else int(msg.y)
    return MissionItem(
        int(msg.seq),
        int(msg.frame),
        int(msg.command),
        (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
        x,
        y,
        float(msg.z),
        int(getattr(msg, "mission_type", 0) or 0),
        int(msg.current),
        int(msg.autocontinue),
    )


def item_to_message(
    item: MissionItem, target_system: int, target_component: int, legacy: bool = False
) -> MAVLinkMessage:
    """The MISSION_ITEM_INT carrying `item` (legacy: the float MISSION_ITEM)."""
    p = item.params
    if legacy:
        return mavlink2.MAVLink_mission_item_message(
            target_system,
            target_component,
            item.seq,
            item.frame,
            item.command,
            item.current,
            item.autocontinue,
            p[0],
            p[1],
            p[2],
            p[3],
            item.x_e7 / 1e7,
            item.y_e7 / 1e7,
            item.z_m,
            item.mission_type,
        )
    return mavlink2.MAVLink_mission_item_int_message(
        target_system,
        target_component,
        item.seq,
        item.frame,
        item.command,
        item.current,
        item.autocontinue,
        p[0],
        p[1],
        p[2],
        p[3],
        item.x_e7,
        item.y_e7,
        item.z_m,
        item.mission_type,
    )


@dataclass(frozen=True, slots=True)
class MissionTransferConfig:
    """Timing of the transfers (s, wall clock) and the ids of the autopilot."""

    target_system: int = 1
    target_component: int = 1
    ack_timeout_s: float = 1.5
    item_timeout_s: float = 0.25
    max_retries: int = 5


class Op(str, Enum):
    DOWNLOAD = "download"
    UPLOAD = "upload"
    CLEAR = "clear"


@dataclass(frozen=True, slots=True)
class TransferResult:
    """A finished transfer: `items` (downloads: in sequence order) and the plan's `opaque_id`
    (MISSION_COUNT's on download, MISSION_ACK's on upload; 0 when the autopilot sends none)."""

    op: Op
    mission_type: int
    items: tuple[MissionItem, ...]
    opaque_id: int
    retries: int


@dataclass(slots=True)
class _Transfer:
    op: Op
    mission_type: int
    items: list[MissionItem] = field(default_factory=list)
    count: int | None = None
    received: dict[int, MissionItem] = field(default_factory=dict)
    opaque_id: int = 0
    legacy: bool = False
    requested_seq: int | None = None
    sent_at_s: float = 0.0
    timeout_s: float = 0.0
    retries_in_row: int = 0
    retries_total: int = 0
    got_request: bool = False


@dataclass(slots=True)
class MissionClientStats:
    ignored: int = 0
    duplicates: int = 0
    messages_sent: int = 0


class MissionClient:
    """One transfer at a time (`busy`); `download`, `upload` and `clear` start one and return
    the messages to send; `on_message` and `tick` advance it. When it ends, `result` (success)
    or `error` (a `MissionTransferError`) is set and `busy` is False."""

    def __init__(self, config: MissionTransferConfig = MissionTransferConfig()) -> None:
        self.cfg = config
        self.result: TransferResult | None = None
        self.error: MissionTransferError | None = None
        self.stats = MissionClientStats()
        #: (now_s, text) lines for the log; the caller drains it
        self.events: list[tuple[float, str]] = []
        self._t: _Transfer | None = None

    @property
    def busy(self) -> bool:
        return self._t is not None

    # -- starting ----------------------------------------------------------------------------
    def _start(self, t: _Transfer) -> None:
        if self._t is not None:
            raise RuntimeError("a mission transfer is already in progress")
        self.result = None
        self.error = None
        self._t = t

    def download(self, mission_type: int, now_s: float) -> list[MAVLinkMessage]:
        self._start(_Transfer(Op.DOWNLOAD, mission_type))
        return self._send_request_list(now_s)

    def upload(self, mission_type: int, items: list[MissionItem], now_s: float) -> list[MAVLinkMessage]:
        for i, it in enumerate(items):
            if it.seq != i or it.mission_type != mission_type:
                raise ValueError(
                    f"item {i}: seq {it.seq} / mission_type {it.mission_type} "
                    f"do not match position {i} / type {mission_type}"
                )
        self._start(_Transfer(Op.UPLOAD, mission_type, list(items)))
        return self._send_count(now_s)

    def clear(self, mission_type: int, now_s: float) -> list[MAVLinkMessage]:
        self._start(_Transfer(Op.CLEAR, mission_type))
        return self._send_clear(now_s)

    # -- sending -----------------------------------------------------------------------------
    def _out(self, t: _Transfer, msg: MAVLinkMessage, now_s: float, timeout_s: float) -> list[MAVLinkMessage]:
        t.sent_at_s = now_s
        t.timeout_s = timeout_s
        self.stats.messages_sent += 1
        return [msg]

    def _ids(self) -> tuple[int, int]:
        return self.cfg.target_system, self.cfg.target_component

    def _send_request_list(self, now_s: float) -> list[MAVLinkMessage]:
        t = self._t
        assert t is not None
        return self._out(
            t,
            mavlink2.MAVLink_mission_request_list_message(*self._ids(), t.mission_type),
            now_s,
            self.cfg.ack_timeout_s,
        )

    def _send_count(self, now_s: float) -> list[MAVLinkMessage]:
        t = self._t
        assert t is not None
        return self._out(
            t,
            mavlink2.MAVLink_mission_count_message(*self._ids(), len(t.items), t.mission_type),
            now_s,
            self.cfg.ack_timeout_s,
        )

    def _send_clear(self, now_s: float) -> list[MAVLinkMessage]:
        t = self._t
        assert t is not None
        return self._out(
            t,
            mavlink2.MAVLink_mission_clear_all_message(*self._ids(), t.mission_type),
            now_s,
            self.cfg.ack_timeout_s,
        )

    def _send_item_request(self, now_s: float) -> list[MAVLinkMessage]:
        t = self._t
        assert t is not None and t.count is not None
        seq = min(s for s in range(t.count) if s not in t.received)
        t.requested_seq = seq
        cls = (
            mavlink2.MAVLink_mission_request_message
            if t.legacy
            else mavlink2.MAVLink_mission_request_int_message
        )
        return self._out(t, cls(*self._ids(), seq, t.mission_type), now_s, self.cfg.item_timeout_s)

    def _send_ack(self, t: _Transfer, result: int) -> MAVLinkMessage:
        self.stats.messages_sent += 1
        return mavlink2.MAVLink_mission_ack_message(*self._ids(), result, t.mission_type)

    # -- ending ------------------------------------------------------------------------------
    def _what(self, t: _Transfer) -> str:
        return f"{MISSION_TYPE_NAMES.get(t.mission_type, str(t.mission_type))} {t.op.value}"

    def _succeed(self, now_s: float) -> None:
        t = self._t
        assert t is not None
        items = tuple(t.received[s] for s in range(t.count or 0)) if t.op is Op.DOWNLOAD else tuple(t.items)
        self.result = TransferResult(t.op, t.mission_type, items, t.opaque_id, t.retries_total)
        self.events.append(
            (
                now_s,
                f"{self._what(t)}: {len(items)} item(s), id {t.opaque_id}"
                + (f", {t.retries_total} re-send(s)" if t.retries_total else ""),
            )
        )
        self._t = None

    def _fail(self, problem: str, now_s: float, result: str = "") -> None:
        t = self._t
        assert t is not None
        self.error = MissionTransferError(self._what(t), problem, result)
        self.events.append((now_s, f"{self._what(t)} failed: {problem}"))
        self._t = None

    def _fail_result(self, code: int, now_s: float) -> None:
        name, meaning = MISSION_RESULTS.get(code, (f"result {code}", "an unknown MAV_MISSION_RESULT"))
        self._fail(f"the autopilot answered MISSION_ACK {name}: {meaning}", now_s, name)

    # -- inputs ------------------------------------------------------------------------------
    def on_message(self, msg: MAVLinkMessage, now_s: float) -> list[MAVLinkMessage]:
        """Any mission message from the autopilot (others are ignored)."""
        t = self._t
        if t is None:
            return []
        kind = msg.get_type()
        mtype = int(getattr(msg, "mission_type", 0) or 0)
        if (
            kind
            in (
                "MISSION_COUNT",
                "MISSION_ITEM_INT",
                "MISSION_ITEM",
                "MISSION_REQUEST_INT",
                "MISSION_REQUEST",
                "MISSION_ACK",
            )
            and mtype != t.mission_type
        ):
            self.stats.ignored += 1
            return []
        if kind == "MISSION_ACK":
            return self._on_ack(t, int(msg.type), msg, now_s)
        if t.op is Op.DOWNLOAD:
            if kind == "MISSION_COUNT":
                return self._on_count(t, msg, now_s)
            if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
                return self._on_item(t, item_from_message(msg), now_s)
        elif t.op is Op.UPLOAD and kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            return self._on_request(t, int(msg.seq), kind == "MISSION_REQUEST", now_s)
        self.stats.ignored += 1
        return []

    def _on_count(self, t: _Transfer, msg: MAVLinkMessage, now_s: float) -> list[MAVLinkMessage]:
        if t.count is not None:
            self.stats.duplicates += 1  # our first request crossed a repeated COUNT
            return []
        t.count = int(msg.count)
        t.opaque_id = count_opaque_id(msg)
        t.retries_in_row = 0
        if t.count == 0:
            out = [self._send_ack(t, MAV_MISSION_ACCEPTED)]
            self._succeed(now_s)
            return out
        return self._send_item_request(now_s)

    def _on_item(self, t: _Transfer, item: MissionItem, now_s: float) -> list[MAVLinkMessage]:
        if t.count is None or not 0 <= item.seq < t.count:
            self.stats.ignored += 1
            return []
        if item.seq in t.received:
            self.stats.duplicates += 1
            return []
        t.received[item.seq] = item
        t.retries_in_row = 0
        if len(t.received) == t.count:
            out = [self._send_ack(t, MAV_MISSION_ACCEPTED)]
            self._succeed(now_s)
            return out
        if t.requested_seq is not None and t.requested_seq not in t.received:
            return []  # an item ahead of the one we asked for: keep waiting for that one
        return self._send_item_request(now_s)

    def _on_request(self, t: _Transfer, seq: int, legacy: bool, now_s: float) -> list[MAVLinkMessage]:
        if not 0 <= seq < len(t.items):
            self._fail(f"the autopilot asked for item {seq} of {len(t.items)}", now_s)
            return [self._send_ack(t, 1)]
        t.got_request = True
        t.retries_in_row = 0
        item = t.items[seq]
        # MISSION_ITEM_INT answers a legacy MISSION_REQUEST too: PX4 sends the legacy request when
        # its mission manager was left in float mode, rejects a float MISSION_ITEM whose frame is
        # an _INT one (MISSION_ACK UNSUPPORTED_FRAME, seen on the real PX4), and switches to int
        # mode on a MISSION_ITEM_INT; a float item would also lose ~0.4 m of latitude to float32
        msg = item_to_message(item, *self._ids())
        return self._out(t, msg, now_s, self.cfg.ack_timeout_s)

    def _on_ack(self, t: _Transfer, code: int, msg: MAVLinkMessage, now_s: float) -> list[MAVLinkMessage]:
        if t.op is Op.DOWNLOAD:
            if code == MAV_MISSION_UNSUPPORTED and t.count is not None and not t.legacy:
                t.legacy = True
                self.events.append(
                    (now_s, f"{self._what(t)}: MISSION_REQUEST_INT not supported, using MISSION_REQUEST")
                )
                return self._send_item_request(now_s)
            self._fail_result(code, now_s)
            return []
        if code != MAV_MISSION_ACCEPTED:
            self._fail_result(code, now_s)
            return []
        if t.op is Op.UPLOAD:
            t.opaque_id = ack_opaque_id(msg)
        self._succeed(now_s)
        return []

    def tick(self, now_s: float) -> list[MAVLinkMessage]:
        """Timeouts: re-send what is unanswered, give up after `max_retries` in a row."""
        t = self._t
        if t is None or now_s - t.sent_at_s < t.timeout_s - 1e-6:
            return []
        if t.retries_in_row >= self.cfg.max_retries:
            return self._give_up(t, now_s)
        t.retries_in_row += 1
        t.retries_total += 1
        if t.op is Op.DOWNLOAD:
            return self._send_request_list(now_s) if t.count is None else self._send_item_request(now_s)
        if t.op is Op.CLEAR:
            return self._send_clear(now_s)
        if not t.got_request:
            return self._send_count(now_s)
        t.sent_at_s = now_s  # waiting for the autopilot's next request or its ACK
        return []

    def _give_up(self, t: _Transfer, now_s: float) -> list[MAVLinkMessage]:
        n = self.cfg.max_retries + 1
        if t.op is Op.DOWNLOAD:
            if t.count is None:
                self._fail(
                    f"no MISSION_COUNT after {n} MISSION_REQUEST_LIST "
                    f"({self.cfg.ack_timeout_s:g} s each): is the autopilot answering "
                    "the mission protocol on this link?",
                    now_s,
                )
                return []
            missing = [s for s in range(t.count) if s not in t.received]
            shown = ", ".join(map(str, missing[:8])) + (", ..." if len(missing) > 8 else "")
            out = [self._send_ack(t, MAV_MISSION_OPERATION_CANCELLED)]
            self._fail(
                f"partial list: {len(t.received)} of {t.count} items received; item "
                f"{t.requested_seq} unanswered after {n} requests "
                f"({self.cfg.item_timeout_s:g} s each; missing seq {shown})",
                now_s,
            )
            return out
        if t.op is Op.CLEAR:
            self._fail(f"no MISSION_ACK to MISSION_CLEAR_ALL after {n} tries", now_s)
            return []
        if not t.got_request:
            self._fail(
                f"no MISSION_REQUEST after {n} MISSION_COUNT ({self.cfg.ack_timeout_s:g} s each)", now_s
            )
        else:
            self._fail(
                f"the autopilot stopped asking for items and sent no MISSION_ACK "
                f"within {n * self.cfg.ack_timeout_s:g} s",
                now_s,
            )
        return []

    def next_deadline_s(self) -> float | None:
        t = self._t
        return None if t is None else t.sent_at_s + t.timeout_s
