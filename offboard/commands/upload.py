"""`offboard upload MISSION --connect URL`: put a mission file on the autopilot.

The mission (.toml, .plan or a bundled name) is loaded and validated as `offboard check` does,
then uploaded with the MAVLink mission protocol: waypoints as mission items (NAV_TAKEOFF to the
start, NAV_WAYPOINT with hold and yaw, DO_CHANGE_SPEED, NAV_LAND when it lands), no-fly zones as
exclusion fences (spheres as circles over their widest cross-section, with a warning) and the
geofence as inclusion fences, placed around the autopilot's HOME_POSITION with PX4's projection,
so QGroundControl shows them on its map and `offboard run --mission autopilot` flies them.
"""

from __future__ import annotations

import argparse
import sys

from offboard.daemon.autopilot_plan import connect, upload_mission
from offboard.link.address import DEFAULT_CONNECTION
from offboard.mission import load_mission


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "upload",
        help="upload a mission and its no-fly zones to the autopilot (mission protocol)",
        description=__doc__.split("\n\n", 1)[1].strip(),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("mission", help="mission file (.toml or .plan) or bundled mission name")
    p.add_argument(
        "--connect",
        default=DEFAULT_CONNECTION,
        metavar="URL",
        help="where the autopilot is (as for offboard run); default: %(default)s",
    )
    p.add_argument(
        "--sysid",
        type=int,
        default=None,
        metavar="N",
        help="system id of the autopilot; default: the first one heard",
    )
    p.add_argument(
        "--heartbeat-timeout-s",
        type=float,
        default=10.0,
        metavar="S",
        help="how long to wait for the autopilot, seconds; default: %(default)s",
    )
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    mission = load_mission(args.mission)
    link, sysid = connect(args.connect, args.sysid, args.heartbeat_timeout_s)
    try:
        warnings, mission_id, fence_id = upload_mission(link, sysid, mission)
    finally:
        link.close()
    for w in warnings:
        print(f"  warning: {w}", file=sys.stderr)
    print(
        f"offboard upload: '{mission.name}' to system {sysid}: mission id {mission_id}, "
        f"fence id {fence_id}; {len(mission.zones)} zone(s)"
    )
    return 0
