"""A fence uploaded to the autopilot during the flight: the new constraint set and the re-planned
rest of the route. Pure (the daemon passes the vehicle's position and where it is in the plan).

`fence_change` converts the downloaded fence items with the same code as the first download
(`offboard.mission.items.spec_from_items`: exclusion -> no-fly zones at all altitudes, inclusion
-> the geofence, projected around the same HOME_POSITION), then:

* the vehicle inside one of the new zones -> `failsafe` (hold, exit 5, one line naming the zone
  and the depth): holding where it is beats crossing the zone to get out of it;
* otherwise the rest of the route is validated and routed exactly as a mission file
  (`offboard.mission.loader.assemble`): from the vehicle's position (a waypoint at rest, with
  its current heading) through the waypoint it was flying to and the ones after it. Before the
  mission's first leg (not flying yet, or still taking off) the whole mission is re-assembled
  instead (the daemon's take-off joins it as usual). A waypoint of the rest inside or too close
  to a new zone, or no path around the zones, -> `failsafe` (hold, exit 5) with the mission
  error's sentence (it names the item, ``mission[seq=N]``).
* the vehicle closer to a new zone than the mission's margin (but outside it): the rest is
  routed with the margin lowered to half the vehicle's clearance (said in `notes`), since the
  route must start where the vehicle is; the law's own zone constraint keeps it out regardless.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

from offboard.daemon.supervisor import Failsafe
from offboard.errors import MissionError
from offboard.frames import Vec3, vec3
from offboard.geometry import Zone, signed_distance
from offboard.link.mission_protocol import MissionItem
from offboard.link.protocol import ExitReason
from offboard.mission.items import spec_from_items
from offboard.mission.loader import assemble
from offboard.mission.model import Geofence, Mission, Waypoint

#: the join waypoint's label in errors (it is no item of the uploaded mission)
JOIN_ITEM = "the vehicle's position"


@dataclass(frozen=True, slots=True)
class FenceChange:
    """What a new fence means for the flight. `mission`: the re-planned mission to fly from here
    (None with a failsafe, or when the mission is already flown); `added` / `removed`: labels of
    the zones that are new / gone (compared by geometry, not by item number)."""

    fence_id: int
    zones: tuple[Zone, ...]
    geofence: Geofence | None
    added: tuple[str, ...]
    removed: tuple[str, ...]
    mission: Mission | None
    failsafe: Failsafe | None
    notes: tuple[str, ...] = ()

    def summary(self) -> str:
        def names(v: tuple[str, ...]) -> str:
            return ", ".join(v) if v else "none"

        return (
            f"fence {self.fence_id} in force: {len(self.zones)} no-fly zone(s), added "
            f"{names(self.added)}, removed {names(self.removed)}"
        )


def _shape(zone: Zone) -> Zone:
    return dataclasses.replace(zone, name="")


def _labels(zones: Sequence[Zone]) -> tuple[str, ...]:
    return tuple(z.name or f"zone {i}" for i, z in enumerate(zones))


def fence_change(
    plan,
    fence_items: Sequence[MissionItem],
    fence_id: int,
    mission: Mission,
    p_enu_m: Vec3 | None,
    yaw_enu_rad: float,
    next_waypoint: int | None,
) -> FenceChange:
    """`plan`: the `AutopilotPlan` the flight started from (its mission items and home);
    `mission`: the mission being flown (its zones are the current constraint set);
    `next_waypoint`: 0-based index (into the mission's waypoints) of the waypoint being flown
    to, 0 before the first leg, None when the mission is flown to its end; `p_enu_m` None: no
    state sample yet (no inside test; the whole mission is re-assembled)."""
    source = f"autopilot fence {fence_id}"
    try:
        spec = spec_from_items(plan.mission, fence_items, plan.rally, plan.home, source)
    except MissionError as exc:
        return FenceChange(
            fence_id,
            tuple(mission.zones),
            mission.geofence,
            (),
            (),
            None,
            Failsafe(ExitReason.REROUTE_FAILED, "hold", f"the new fence is unusable: {exc}"),
        )
    zones = tuple(spec.zones)
    old = {_shape(z) for z in mission.zones}
    new = {_shape(z) for z in zones}
    added = _labels([z for z in zones if _shape(z) not in old])
    removed = _labels([z for z in mission.zones if _shape(z) not in new])

    def result(m: Mission | None, fs: Failsafe | None, notes: tuple[str, ...] = ()) -> FenceChange:
        return FenceChange(fence_id, zones, spec.geofence, added, removed, m, fs, notes)

    for i, zone in enumerate(zones):
        if p_enu_m is None:  # where the vehicle is is not known yet: nothing to be inside of
            break
        d = signed_distance(zone, p_enu_m)[0]
        if d < 0.0:
            name = zone.name or f"zone {i}"
            return result(
                None,
                Failsafe(
                    ExitReason.INSIDE_ZONE,
                    "hold",
                    f"the vehicle at ({p_enu_m[0]:.2f}, {p_enu_m[1]:.2f}, {p_enu_m[2]:.2f}) m ENU is "
                    f"{-d:.2f} m inside no-fly zone {name} of fence {fence_id}, uploaded during the "
                    "flight: holding rather than crossing it",
                ),
            )
    if next_waypoint is None or not spec.waypoints:
        return result(None, None)
    notes: list[str] = []
    if next_waypoint > 0 and p_enu_m is not None:
        k = min(next_waypoint, len(spec.waypoints) - 1)
        start = Waypoint(vec3(p_enu_m), None, 0.0, yaw_enu_rad)
        spec.waypoints = [start] + list(spec.waypoints[k:])
        spec.waypoint_items = [JOIN_ITEM] + list(spec.waypoint_items[k:])
        clearance = min((signed_distance(z, p_enu_m)[0] for z in zones), default=math.inf)
        if spec.route and clearance < spec.margin_m:
            spec.margin_m = 0.5 * clearance
            notes.append(
                f"the vehicle is {clearance:.2f} m from the nearest zone: the rest is "
                f"routed with margin_m {spec.margin_m:.2f} m"
            )
    try:
        replanned = assemble(spec, source, mission.limits)
    except MissionError as exc:
        return result(
            None,
            Failsafe(
                ExitReason.REROUTE_FAILED,
                "hold",
                f"no route for the rest of the mission with the new fence: {exc}",
            ),
            tuple(notes),
        )
    return result(replanned, None, tuple(notes))
