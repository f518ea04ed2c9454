"""One plan item (mission, fence or rally) in MAVLink's terms, as plain data.

It lives at the package root because both the mission layer (which turns a mission into items
and knows no wire) and the link's mission protocol (which moves items over the wire) use it.
The conversion to and from MAVLink messages is the link's (`offboard.link.mission_protocol`:
`item_from_message`, `item_to_message`).
"""

from __future__ import annotations

from dataclasses import dataclass

MISSION_TYPE_MISSION = 0
MISSION_TYPE_FENCE = 1
MISSION_TYPE_RALLY = 2


@dataclass(frozen=True, slots=True)
class MissionItem:
    """One plan item as on the wire (MISSION_ITEM_INT): `x_e7` / `y_e7` latitude / longitude in
    degrees * 1e7 for global frames (local frames: metres * 1e4, as MAVLink defines), `z_m`
    altitude in metres, `params` param1-param4."""

    seq: int
    frame: int
    command: int
    params: tuple[float, float, float, float]
    x_e7: int
    y_e7: int
    z_m: float
    mission_type: int = MISSION_TYPE_MISSION
    current: int = 0
    autocontinue: int = 1

    @property
    def lat_deg(self) -> float:
        return self.x_e7 / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y_e7 / 1e7
