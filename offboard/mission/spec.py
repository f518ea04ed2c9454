"""The intermediate, frame-resolved description of a mission that both loaders produce (the
native TOML one in `offboard.mission.loader`, the QGroundControl one in `offboard.mission.qgc`, and
the autopilot download in `offboard.mission.items`) and `loader.assemble` turns into a `Mission`.

Its own module so that the loader can import the `.plan` importer at module level while the
importer and the item conversion build `MissionSpec`s without importing the loader.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from offboard.geometry import Zone
from offboard.mission.model import Geofence, Waypoint

#: Defaults of the optional top-level keys.
DEFAULT_MARGIN_M = 1.0
DEFAULT_CORNER_CUT_M = 0.5
DEFAULT_SPEED_M_S = 5.0  # PX4 MPC_XY_CRUISE
#: Height band given to zones that have none (QGroundControl fence areas): all altitudes.
ALL_ALTITUDES_M = (-10000.0, 10000.0)
#: Largest magnitude any number in a mission may have (beyond it: a typo, and overflow risk).
MAX_MAGNITUDE = 1e7


@dataclass
class MissionSpec:
    """A parsed mission in ENU before assembly. `waypoint_items` names each waypoint's item in
    the source file (for error messages)."""

    name: str
    frame: str
    waypoints: list[Waypoint] = field(default_factory=list)
    waypoint_items: list[str] = field(default_factory=list)
    zones: list[Zone] = field(default_factory=list)
    zone_items: list[str] = field(default_factory=list)
    trajectory: dict[str, Any] | None = None
    on_complete: str = "hold"
    geofence: Geofence | None = None
    route: bool = True
    margin_m: float = DEFAULT_MARGIN_M
    corner_cut_m: float = DEFAULT_CORNER_CUT_M
    speed_m_s: float = DEFAULT_SPEED_M_S
    accel_m_s2: float | None = None
    warnings: list[str] = field(default_factory=list)
