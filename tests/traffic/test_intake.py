"""Traffic from the wire: the decoders (offboard.link.traffic) and the daemon's picture
(offboard.daemon.traffic).

Evidence: messages built and packed by pymavlink (an independent encoder) and parsed back by
it, positions made with `offboard.frames.unproject_ne` about a known origin (PX4's projection)
and checked after the round trip; the SITL's GLOBAL_POSITION_INT (the same projection, as PX4
sends it) decoded by pymavlink."""

from __future__ import annotations

import math

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from offboard.control.traffic import TrafficParams
from offboard.daemon.traffic import TrafficPicture
from offboard.frames import project_ne, unproject_ne
from offboard.link.traffic import (
    TrafficReport,
    from_adsb_vehicle,
    from_global_position_int,
    from_open_drone_id_location,
)

LAT0, LON0, ALT0 = 47.397742, 8.545594, 488.0


def _wire(msg, sysid: int = 7):
    """Pack with pymavlink as system `sysid`, parse back: what a real link delivers."""
    enc = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=1)
    buf = msg.pack(enc)
    dec = mavlink2.MAVLink(None)
    return dec.parse_char(buf)


def _gpi(north_m: float, east_m: float, up_m: float, v_ned=(0.0, 0.0, 0.0), sysid: int = 7):
    lat, lon = unproject_ne(north_m, east_m, LAT0, LON0)
    return _wire(
        mavlink2.MAVLink_global_position_int_message(
            1000,
            round(lat * 1e7),
            round(lon * 1e7),
            round((ALT0 + up_m) * 1000),
            round(up_m * 1000),
            round(v_ned[0] * 100),
            round(v_ned[1] * 100),
            round(v_ned[2] * 100),
            65535,
        ),
        sysid,
    )


def test_global_position_int_decodes_position_velocity_and_system_id():
    """GLOBAL_POSITION_INT of system 7 at 30 m north, 40 m east, 12 m up, moving 2 m/s north and
    1 m/s up: the report's key, geodetic position (to the wire's 1e-7 deg) and NED velocity."""
    rep = from_global_position_int(_gpi(30.0, 40.0, 12.0, (2.0, 0.0, -1.0)))
    assert rep is not None and rep.key == "sys:7" and rep.sysid == 7
    n, e = project_ne(rep.lat_deg, rep.lon_deg, LAT0, LON0)
    assert (n, e, rep.alt_amsl_m - ALT0) == pytest.approx((30.0, 40.0, 12.0), abs=0.02)
    assert rep.v_ned_m_s == pytest.approx((2.0, 0.0, -1.0))


def test_a_zero_position_is_no_report():
    """lat = lon = 0 (a vehicle without a fix) decodes to None."""
    msg = _wire(mavlink2.MAVLink_global_position_int_message(0, 0, 0, 0, 0, 0, 0, 0, 65535))
    assert from_global_position_int(msg) is None


def _adsb(flags: int, heading_cdeg: int = 9000, speed_cm_s: int = 500, tslc: int = 1):
    lat, lon = unproject_ne(100.0, 0.0, LAT0, LON0)
    return _wire(
        mavlink2.MAVLink_adsb_vehicle_message(
            0xABCDEF,
            round(lat * 1e7),
            round(lon * 1e7),
            1,
            round((ALT0 + 20.0) * 1000),
            heading_cdeg,
            speed_cm_s,
            -100,
            b"TEST",
            14,
            tslc,
            flags,
            0,
        ),
        1,
    )


def test_adsb_vehicle_decodes_heading_speed_climb_and_age():
    """ADSB_VEHICLE heading 90 deg at 5 m/s, descending 1 m/s, 1 s since last contact, all valid:
    v_ned = (0, 5, 1), age 1 s, key from the ICAO address."""
    rep = from_adsb_vehicle(_adsb(1 | 2 | 4 | 8 | 512))
    assert rep is not None and rep.key == "adsb:abcdef" and rep.age_s == 1.0
    assert rep.v_ned_m_s == pytest.approx((0.0, 5.0, 1.0), abs=1e-9)


def test_adsb_without_valid_coordinates_is_dropped_and_without_velocity_is_still():
    """No ADSB_FLAGS_VALID_COORDS: None. Coordinates and altitude valid but no heading/velocity
    flags: a still aircraft (velocity 0), not a guessed one."""
    assert from_adsb_vehicle(_adsb(2 | 4 | 8)) is None
    rep = from_adsb_vehicle(_adsb(1 | 2))
    assert rep is not None and rep.v_ned_m_s == (0.0, 0.0, 0.0)


def test_open_drone_id_location_with_unknown_altitude_is_dropped():
    """OPEN_DRONE_ID_LOCATION: the geodetic altitude -1000 m means unknown (None); a valid one
    decodes with its direction (180 deg) and speed (3 m/s) as v_ned = (-3, 0, 0)."""
    lat, lon = unproject_ne(0.0, 50.0, LAT0, LON0)

    def odid(alt_m: float):
        return _wire(
            mavlink2.MAVLink_open_drone_id_location_message(
                0,
                0,
                bytes(20),
                2,
                18000,
                300,
                0,
                round(lat * 1e7),
                round(lon * 1e7),
                0.0,
                alt_m,
                0,
                0.0,
                0,
                0,
                0,
                0,
                0,
                0,
            )
        )

    assert from_open_drone_id_location(odid(-1000.0)) is None
    rep = from_open_drone_id_location(odid(ALT0 + 10.0))
    assert rep is not None and rep.v_ned_m_s == pytest.approx((-3.0, 0.0, 0.0), abs=1e-9)


def test_open_drone_id_without_an_id_is_its_senders_own_location():
    """PX4 sends its own OPEN_DRONE_ID_LOCATION (empty id_or_mac) for a Remote ID transponder:
    it is the sending system's track (key sys:<id>), so a vehicle's own is ignored by its
    picture and another vehicle's refreshes the same track as its GLOBAL_POSITION_INT (seen on
    the real PX4 752ecd3d: without this each vehicle saw itself as an intruder at take-off)."""
    lat, lon = unproject_ne(0.0, 0.0, LAT0, LON0)
    fields = (
        0,
        0,
        bytes(20),
        2,
        0,
        0,
        0,
        round(lat * 1e7),
        round(lon * 1e7),
        0.0,
        ALT0,
        0,
        0.0,
        0,
        0,
        0,
        0,
        0,
        0,
    )
    own = from_open_drone_id_location(
        _wire(mavlink2.MAVLink_open_drone_id_location_message(*fields), sysid=1)
    )
    other = from_open_drone_id_location(
        _wire(mavlink2.MAVLink_open_drone_id_location_message(*fields), sysid=2)
    )
    assert own is not None and own.key == "sys:1" and own.sysid == 1
    assert other is not None and other.key == "sys:2"
    pic = _picture()
    pic.report(own, 1.0)
    pic.report(other, 1.0)
    pic.report(from_global_position_int(_gpi(0.0, 0.0, 0.0, sysid=2)), 1.1)
    assert [t.label for t in pic.tracks(1.1)] == ["traffic:sys:2"]
    assert pic.counters == {"own vehicle": 1}


def _picture(**kw) -> TrafficPicture:
    pic = TrafficPicture(TrafficParams(**kw), own_sysid=1, cooperative=(2,))
    # the vehicle stands 5 m east of its origin: its GLOBAL_POSITION_INT says where that is
    lat, lon = unproject_ne(0.0, 5.0, LAT0, LON0)
    pic.own_position(lat, lon, ALT0, (5.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    return pic


def test_the_origin_comes_from_the_vehicles_own_position_and_reports_land_in_its_frame():
    """The own GLOBAL_POSITION_INT at local (5, 0, 0) gives back the origin (to 1e-9 deg); a
    report 30 m north / 40 m east / 12 m up of it becomes the track at ENU (40, 30, 12)."""
    pic = _picture()
    assert pic.origin is not None
    assert pic.origin[0] == pytest.approx(LAT0, abs=1e-9) and pic.origin[1] == pytest.approx(LON0, abs=1e-9)
    pic.report(from_global_position_int(_gpi(30.0, 40.0, 12.0)), 10.0)
    (tr,) = pic.tracks(10.0)
    assert tr.p_enu_m == pytest.approx((40.0, 30.0, 12.0), abs=0.02)


def test_a_vehicle_that_reports_itself_and_unusable_reports_are_counted_not_tracked():
    """The own system id's GLOBAL_POSITION_INT (e.g. echoed by a router) and a None report are
    counted, and no track results."""
    pic = _picture()
    pic.report(from_global_position_int(_gpi(10.0, 0.0, 5.0, sysid=1)), 1.0)
    pic.report(None, 1.0)
    assert pic.tracks(1.0) == ()
    assert pic.counters == {"own vehicle": 1, "unusable": 1}


def test_reports_before_the_origin_are_held_off():
    """Without the vehicle's own position there is no local frame: the report is counted."""
    pic = TrafficPicture(TrafficParams(), own_sysid=1)
    pic.report(from_global_position_int(_gpi(10.0, 0.0, 5.0)), 1.0)
    assert pic.tracks(1.0) == () and pic.counters == {"before the local origin": 1}


def test_a_stale_track_is_dropped_with_a_log_line():
    """A track last reported at t = 1 s is kept at 3.9 s and dropped at 4.1 s (timeout 3 s),
    with a line naming it and the silence."""
    pic = _picture(timeout_s=3.0)
    pic.report(from_global_position_int(_gpi(10.0, 0.0, 5.0)), 1.0)
    pic.events.clear()
    assert len(pic.tracks(3.9)) == 1
    assert pic.tracks(4.1) == ()
    assert any("dropped sys:7" in e and "3.1 s" in e for e in pic.events)


def test_cooperative_vehicles_share_and_others_are_avoided_in_full():
    """System 2 (declared cooperative) gets share 1/2, system 7 share 1; with reciprocal off
    both get 1. The required distance is separation + margin + the announced radius."""
    pic = _picture(separation_m=3.0, margin_m=1.0)
    pic.report(from_global_position_int(_gpi(10.0, 0.0, 5.0, sysid=2)), 1.0)
    pic.report(from_global_position_int(_gpi(20.0, 0.0, 5.0, sysid=7)), 1.0)
    pic.report(
        TrafficReport("adsb:1", *unproject_ne(0.0, 30.0, LAT0, LON0), ALT0, (0.0, 0.0, 0.0), 0.0, 2.0), 1.0
    )
    shares = {t.label: (t.share, t.radius_m) for t in pic.tracks(1.0)}
    assert shares == {"traffic:sys:2": (0.5, 4.0), "traffic:sys:7": (1.0, 4.0), "traffic:adsb:1": (1.0, 6.0)}
    pic2 = _picture(reciprocal=False)
    pic2.report(from_global_position_int(_gpi(10.0, 0.0, 5.0, sysid=2)), 1.0)
    assert pic2.tracks(1.0)[0].share == 1.0


def test_an_older_report_never_replaces_a_newer_one():
    """ADS-B's age: a report received later but 2 s old (tslc) is older than the track: kept."""
    pic = _picture()
    fresh = TrafficReport("adsb:1", *unproject_ne(0.0, 30.0, LAT0, LON0), ALT0, (0.0, 0.0, 0.0), 0.0)
    old = fresh._replace(lat_deg=fresh.lat_deg + 1e-4, age_s=2.0)
    pic.report(fresh, 5.0)
    pic.report(old, 6.0)
    (tr,) = pic.tracks(6.0)
    assert tr.t_s == 5.0 and pic.counters == {"older than the track": 1}


def test_the_sitl_sends_positions_in_px4s_projection():
    """The bundled SITL's GLOBAL_POSITION_INT for a plant at ENU (300, 400, 10) m, decoded by
    pymavlink and projected back with PX4's map projection about the SITL's home, gives the
    plant's position to 2 cm (a flat-earth conversion with another radius is off by ~0.5 m)."""
    from sitl.server import Sitl, SitlConfig

    sitl = Sitl(SitlConfig(offboard_port=0, gcs_port=0))
    geo = sitl._geo((300.0, 400.0, 10.0))
    n, e = project_ne(geo[0] * 1e-7, geo[1] * 1e-7, sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg)
    assert math.hypot(n - 400.0, e - 300.0) < 0.02


def test_the_sitls_remote_id_location_is_its_own_and_matches_its_position():
    """The bundled SITL sends OPEN_DRONE_ID_LOCATION (1 Hz, as PX4 does) of itself: pymavlink
    decodes the SITL's frame; the decoder makes it the sender's own track (sys:1), at the
    SITL's estimated position (PX4's projection, 2 cm) and geodetic altitude."""
    from sitl.server import Sitl, SitlConfig

    sitl = Sitl(SitlConfig(offboard_port=0, gcs_port=0))
    sitl.start()
    try:
        frame = sitl._encode(sitl.offboard, "OPEN_DRONE_ID_LOCATION")
    finally:
        sitl.stop()
    msg = mavlink2.MAVLink(None).parse_char(frame)
    rep = from_open_drone_id_location(msg)
    assert rep is not None and rep.key == "sys:1"
    w = sitl.sim.wire_state.p_enu_m
    n, e = project_ne(rep.lat_deg, rep.lon_deg, sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg)
    assert math.hypot(n - w[1], e - w[0]) < 0.02
    assert rep.alt_amsl_m == pytest.approx(sitl.cfg.home_alt_m + w[2], abs=0.01)
