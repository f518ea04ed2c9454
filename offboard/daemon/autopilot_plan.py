"""Missions and fences that live on the autopilot: download them into a `Mission` (validated and
routed exactly as a file), or upload a mission as mission and fence items.

The I/O edge of the pure `offboard.link.mission_protocol.MissionClient`: `transfer` drives one
transfer over a `Link` (the daemon's transport or a test's fake) until it ends, with a wall-clock
cap. Projection reference: the autopilot's HOME_POSITION (latitude, longitude, altitude and its
local x/y/z, so the mission is in LOCAL_POSITION_NED's frame; `offboard.mission.items`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from offboard.daemon.options import DaemonOptions
from offboard.daemon.runner import open_link
from offboard.errors import HeartbeatTimeout, LinkError
from offboard.link import messages, px4
from offboard.link.announce import Announcer, no_heartbeat_hint
from offboard.link.mission_protocol import (
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    MISSION_TYPE_RALLY,
    MissionClient,
    MissionItem,
    MissionTransferConfig,
    TransferResult,
)
from offboard.link.transport import Link
from offboard.mission.items import Home, mission_to_items, spec_from_items
from offboard.mission.limits import VehicleLimits
from offboard.mission.loader import assemble
from offboard.mission.model import Mission

MSG_ID_HOME_POSITION = 242
MAV_CMD_REQUEST_MESSAGE = 512
#: every message type of the mission protocol the client reads
MISSION_MESSAGES = frozenset(
    {
        "MISSION_COUNT",
        "MISSION_ITEM_INT",
        "MISSION_ITEM",
        "MISSION_REQUEST_INT",
        "MISSION_REQUEST",
        "MISSION_ACK",
    }
)
MISSION_MESSAGE_IDS = frozenset({44, 73, 39, 51, 40, 47, 42, MSG_ID_HOME_POSITION})


@dataclass(frozen=True, slots=True)
class AutopilotPlan:
    """A downloaded plan: the items of each type and the ids MISSION_COUNT gave them."""

    mission: tuple[MissionItem, ...]
    fence: tuple[MissionItem, ...]
    rally: tuple[MissionItem, ...]
    mission_id: int
    fence_id: int
    rally_id: int
    home: Home


def wait_autopilot(link: Link, sysid: int | None, timeout_s: float, gcs: bool = False) -> int:
    """The system id of the first autopilot HEARTBEAT (or of `sysid`); the link is then locked
    to it (`set_target`). Meanwhile our own HEARTBEAT goes out at 1 Hz (`Announcer`; a ground
    station's with `gcs`), so an autopilot that answers only once addressed is reached too."""
    deadline = link.now() + timeout_s
    announcer = Announcer(gcs)
    while link.now() < deadline:
        for m in announcer.due(link.now()):
            link.send(m)
        for msg, _t in link.poll(min(0.1, max(0.0, deadline - link.now()))):
            if (
                msg.get_type() != "HEARTBEAT"
                or msg.autopilot == px4.MAV_AUTOPILOT_INVALID
                or msg.get_srcComponent() != px4.MAV_COMP_ID_AUTOPILOT1
                or msg.type in (px4.MAV_TYPE_GCS, px4.MAV_TYPE_ONBOARD_CONTROLLER)
            ):
                continue
            if sysid is not None and msg.get_srcSystem() != sysid:
                continue
            link.set_target(msg.get_srcSystem())
            return int(msg.get_srcSystem())
    raise HeartbeatTimeout(
        f"no autopilot HEARTBEAT within {timeout_s:g} s ({no_heartbeat_hint(getattr(link, 'spec', None))})"
    )


def wait_home(link: Link, target_system: int, timeout_s: float = 5.0) -> Home:
    """The autopilot's HOME_POSITION (asked for with REQUEST_MESSAGE, and taken from its
    stream)."""
    link.send(
        messages.command_long(
            target_system, px4.MAV_COMP_ID_AUTOPILOT1, MAV_CMD_REQUEST_MESSAGE, 0, (MSG_ID_HOME_POSITION,)
        )
    )
    deadline = link.now() + timeout_s
    while link.now() < deadline:
        for msg, _t in link.poll(min(0.1, max(0.0, deadline - link.now()))):
            if msg.get_type() == "HOME_POSITION" and msg.get_srcSystem() == target_system:
                return home_from_message(msg)
    raise LinkError(
        f"no HOME_POSITION from system {target_system} within {timeout_s:g} s: the "
        "autopilot has no home yet (GPS fix?), so its global plan cannot be placed"
    )


def home_from_message(msg: Any) -> Home:
    return Home(
        msg.latitude / 1e7,
        msg.longitude / 1e7,
        msg.altitude / 1000.0,
        (float(msg.y), float(msg.x), -float(msg.z)),
    )


def transfer(
    link: Link, client: MissionClient, start: Sequence[Any], target_system: int, timeout_s: float = 30.0
) -> TransferResult:
    """Send `start` (the messages the client's download/upload/clear returned) and run the
    transfer to its end; raises the client's `MissionTransferError`."""
    for m in start:
        link.send(m)
    deadline = link.now() + timeout_s
    while client.busy:
        now = link.now()
        if now >= deadline:
            raise LinkError(f"mission transfer still running after {timeout_s:g} s")
        due = client.next_deadline_s()
        wait = 0.05 if due is None else min(0.05, max(0.0, due - now))
        for msg, t in link.poll(wait):
            if msg.get_type() in MISSION_MESSAGES and msg.get_srcSystem() == target_system:
                for out in client.on_message(msg, t):
                    link.send(out)
            if not client.busy:
                break
        for out in client.tick(link.now()):
            link.send(out)
    if client.error is not None:
        raise client.error
    assert client.result is not None
    return client.result


def _client(target_system: int, cfg: MissionTransferConfig | None) -> MissionClient:
    base = cfg or MissionTransferConfig()
    return MissionClient(
        MissionTransferConfig(
            target_system,
            px4.MAV_COMP_ID_AUTOPILOT1,
            base.ack_timeout_s,
            base.item_timeout_s,
            base.max_retries,
        )
    )


def download_plan(
    link: Link,
    target_system: int,
    home: Home,
    cfg: MissionTransferConfig | None = None,
    types: Sequence[int] = (MISSION_TYPE_MISSION, MISSION_TYPE_FENCE, MISSION_TYPE_RALLY),
) -> AutopilotPlan:
    got: dict[int, TransferResult] = {}
    for mtype in types:
        c = _client(target_system, cfg)
        got[mtype] = transfer(link, c, c.download(mtype, link.now()), target_system)

    def items(k):
        return got[k].items if k in got else ()

    def ident(k):
        return got[k].opaque_id if k in got else 0

    return AutopilotPlan(items(0), items(1), items(2), ident(0), ident(1), ident(2), home)


def plan_to_mission(plan: AutopilotPlan, target_system: int, limits: VehicleLimits | None = None) -> Mission:
    """Validate and route a downloaded plan exactly as a mission file (the same errors, items
    named ``mission[seq=N]`` / ``fence[seq=N]``)."""
    source = f"autopilot (system {target_system})"
    spec = spec_from_items(plan.mission, plan.fence, plan.rally, plan.home, source)
    return assemble(spec, source, limits or VehicleLimits())


def fetch_mission(
    link: Link,
    target_system: int,
    limits: VehicleLimits | None = None,
    cfg: MissionTransferConfig | None = None,
) -> tuple[Mission, AutopilotPlan]:
    home = wait_home(link, target_system)
    plan = download_plan(link, target_system, home, cfg)
    return plan_to_mission(plan, target_system, limits), plan


def upload_mission(
    link: Link, target_system: int, mission: Mission, cfg: MissionTransferConfig | None = None
) -> tuple[list[str], int, int]:
    """Upload `mission` as mission + fence items (an empty fence clears the autopilot's);
    returns (warnings, mission id, fence id) as the autopilot ACKed them."""
    home = wait_home(link, target_system)
    m_items, f_items, warnings = mission_to_items(mission, home)
    ids = []
    for mtype, items in ((MISSION_TYPE_MISSION, m_items), (MISSION_TYPE_FENCE, f_items)):
        c = _client(target_system, cfg)
        ids.append(transfer(link, c, c.upload(mtype, items, link.now()), target_system).opaque_id)
    return warnings, ids[0], ids[1]


def connect(
    connection: str, sysid: int | None = None, heartbeat_timeout_s: float = 10.0, tlog_path: Any = None
) -> tuple[Link, int]:
    """Open `connection` as the daemon does (source lock) and wait for the autopilot."""
    link = open_link(connection, DaemonOptions(heartbeat_timeout_s=heartbeat_timeout_s), tlog_path)
    try:
        return link, wait_autopilot(link, sysid, heartbeat_timeout_s)
    except BaseException:
        link.close()
        raise
