"""Traffic reports from the wire: other aircraft's positions in the messages that carry them.

* GLOBAL_POSITION_INT of any system but the daemon's own vehicle (another vehicle's autopilot,
  seen through a MAVLink router or a ground-station bus): its id is the system id.
* ADSB_VEHICLE (PX4 forwards a transponder's traffic; QGroundControl shows it): the ICAO
  address; only with valid coordinates and altitude (ADSB_FLAGS_VALID_COORDS / _ALTITUDE);
  heading and horizontal speed used when ADSB_FLAGS_VALID_HEADING / _VELOCITY say so (else
  a still aircraft), the vertical speed with ADSB_FLAGS_VERTICAL_VELOCITY_VALID; `tslc` (time
  since last contact) is the report's age.
* OPEN_DRONE_ID_LOCATION (Remote ID): the id_or_mac bytes; the geodetic altitude (-1000 m is
  "unknown": the report is dropped), direction and speeds when not at their "unknown" codes. An
  empty id_or_mac is the sender's own location (PX4 sends its own to a Remote ID transponder):
  it is that system's track ("sys:<id>"), so the vehicle's own is ignored and another vehicle's
  is not tracked twice.

Each decoder returns a `TrafficReport` (geodetic, NED velocity) or None for a report that says
nothing usable (non-finite or out-of-range fields, invalid flags). The conversion to the local
frame is `offboard.frames.project_ne`'s, done by the daemon. No I/O: messages in, reports out.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

#: message ids the traffic intake reads
MSG_GLOBAL_POSITION_INT = 33
MSG_ADSB_VEHICLE = 246
MSG_OPEN_DRONE_ID_LOCATION = 12901
TRAFFIC_MESSAGE_IDS = frozenset({MSG_GLOBAL_POSITION_INT, MSG_ADSB_VEHICLE, MSG_OPEN_DRONE_ID_LOCATION})

_ADSB_VALID_COORDS = 1
_ADSB_VALID_ALTITUDE = 2
_ADSB_VALID_HEADING = 4
_ADSB_VALID_VELOCITY = 8
_ADSB_VERTICAL_VELOCITY_VALID = 512


class TrafficReport(NamedTuple):
    """One aircraft's report: `key` ("sys:<id>", "adsb:<icao hex>", "odid:<id>"), position
    (degrees, AMSL metres), velocity (NED, m/s), `age_s` at reception (ADS-B's tslc, else 0),
    `radius_m` if the source announces one (none of these three does: None), `sysid` (the
    MAVLink system id for GLOBAL_POSITION_INT, else None)."""

    key: str
    lat_deg: float
    lon_deg: float
    alt_amsl_m: float
    v_ned_m_s: tuple[float, float, float]
    age_s: float = 0.0
    radius_m: float | None = None
    sysid: int | None = None


def _geo_ok(lat_deg: float, lon_deg: float, alt_m: float) -> bool:
    return (
        math.isfinite(lat_deg + lon_deg + alt_m)
        and -90.0 <= lat_deg <= 90.0
        and -180.0 <= lon_deg <= 180.0
        and -1000.0 < alt_m < 100000.0
        and not (lat_deg == 0.0 and lon_deg == 0.0)
    )


def from_global_position_int(msg: Any) -> TrafficReport | None:
    """Another vehicle's GLOBAL_POSITION_INT (lat/lon degE7, alt mm AMSL, v cm/s NED)."""
    lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
    v = (msg.vx * 0.01, msg.vy * 0.01, msg.vz * 0.01)
    if not _geo_ok(lat, lon, alt) or not all(math.isfinite(x) for x in v):
        return None
    sysid = int(msg.get_srcSystem())
    return TrafficReport(f"sys:{sysid}", lat, lon, alt, v, 0.0, None, sysid)


def from_adsb_vehicle(msg: Any) -> TrafficReport | None:
    """ADSB_VEHICLE (lat/lon degE7, altitude mm, heading cdeg, speeds cm/s, vertical up)."""
    flags = int(msg.flags)
    if not (flags & _ADSB_VALID_COORDS and flags & _ADSB_VALID_ALTITUDE):
        return None
    lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.altitude * 1e-3
    if not _geo_ok(lat, lon, alt):
        return None
    vn = ve = vd = 0.0
    if flags & _ADSB_VALID_HEADING and flags & _ADSB_VALID_VELOCITY:
        hdg = math.radians(msg.heading * 0.01)
        spd = msg.hor_velocity * 0.01
        vn, ve = spd * math.cos(hdg), spd * math.sin(hdg)
    if flags & _ADSB_VERTICAL_VELOCITY_VALID:
        vd = -msg.ver_velocity * 0.01
    age = float(msg.tslc)
    if not (math.isfinite(vn + ve + vd) and 0.0 <= age < 256.0):
        return None
    return TrafficReport(f"adsb:{int(msg.ICAO_address):06x}", lat, lon, alt, (vn, ve, vd), age)


def from_open_drone_id_location(msg: Any) -> TrafficReport | None:
    """OPEN_DRONE_ID_LOCATION (lat/lon degE7, geodetic altitude m, direction cdeg from north,
    horizontal speed cm/s, vertical speed cm/s up; unknown codes as in the MAVLink spec)."""
    lat, lon, alt = msg.latitude * 1e-7, msg.longitude * 1e-7, float(msg.altitude_geodetic)
    if alt <= -1000.0 or not _geo_ok(lat, lon, alt):
        return None
    vn = ve = vd = 0.0
    if msg.direction <= 36000 and msg.speed_horizontal < 25500:
        d = math.radians(msg.direction * 0.01)
        spd = msg.speed_horizontal * 0.01
        vn, ve = spd * math.cos(d), spd * math.sin(d)
    if abs(msg.speed_vertical) < 6300:
        vd = -msg.speed_vertical * 0.01
    raw = bytes(msg.id_or_mac) if not isinstance(msg.id_or_mac, str) else msg.id_or_mac.encode()
    ident = raw.rstrip(b"\x00").hex()
    if not ident:
        # no id: the sender's own location (an autopilot feeding its Remote ID transponder, as
        # PX4 does), i.e. the same aircraft as that system's GLOBAL_POSITION_INT
        sysid = int(msg.get_srcSystem())
        return TrafficReport(f"sys:{sysid}", lat, lon, alt, (vn, ve, vd), 0.0, None, sysid)
    return TrafficReport(f"odid:{ident}", lat, lon, alt, (vn, ve, vd))


DECODERS = {
    "GLOBAL_POSITION_INT": from_global_position_int,
    "ADSB_VEHICLE": from_adsb_vehicle,
    "OPEN_DRONE_ID_LOCATION": from_open_drone_id_location,
}

__all__ = [
    "DECODERS",
    "TRAFFIC_MESSAGE_IDS",
    "TrafficReport",
    "from_adsb_vehicle",
    "from_global_position_int",
    "from_open_drone_id_location",
]
