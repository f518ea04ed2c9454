"""Issue 11's evidence with a real third-party ground station: MAVSDK-Python 4.x (the native C++
library through ctypes) uploads a mission with its `mission_raw` plugin and two exclusion fences
(a polygon over the first leg, a circle over the second) with its `geofence` plugin to the SITL;
then `offboard run --mission autopilot --arm` downloads and flies them.

MAVSDK and the daemon do not share a link: the SITL latches the first client address it hears
per link (sitl.server), so MAVSDK takes the ground-station link (udpin on the SITL's GCS remote
port, as QGroundControl would) and the daemon the offboard link. Independent evidence: MAVSDK's
own telemetry plugin (position_velocity_ned, every LOCAL_POSITION_NED the ground-station link
carries) shows the last waypoint reached and no sample inside either fence, with the fence
geometry written here in ENU."""

from __future__ import annotations

import math
import threading

import pytest

mavsdk = pytest.importorskip("mavsdk")

from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.geofence import Circle, FenceType, Geofence, GeofenceData, Point, Polygon
from mavsdk.plugins.mission_raw import MissionItem as RawItem
from mavsdk.plugins.mission_raw import MissionRaw
from mavsdk.plugins.telemetry import Telemetry

from offboard.cli import main
from offboard.geometry import CylinderZone, PolygonZone, signed_distance
from offboard.mission.items import Home
from sitl.server import Sitl, SitlConfig
from tests.ports import free_udp_port
from tests.sitl.test_mavsdk import wait_until

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(150)]

#: ENU waypoints (m), altitude above home
WAYPOINTS = ((0.0, 0.0, 2.0), (14.0, 0.0, 2.0), (14.0, 10.0, 2.0))
SQUARE = ((5.8, -1.2), (8.2, -1.2), (8.2, 1.2), (5.8, 1.2))  # over the first leg
CIRCLE_CENTER, CIRCLE_RADIUS_M = (14.0, 5.0), 1.5  # over the second leg
ZONES = (PolygonZone(SQUARE, -1e4, 1e4), CylinderZone(CIRCLE_CENTER, CIRCLE_RADIUS_M, -1e4, 1e4))


def test_mavsdk_uploads_mission_and_fences_then_offboard_run_flies_them(capsys):
    gcs_port, daemon_port = free_udp_port(), free_udp_port()
    sitl = Sitl(
        SitlConfig(
            offboard_port=0,
            offboard_remote_port=daemon_port,
            gcs_port=0,
            gcs_remote_port=gcs_port,
            clock="lockstep",
        )
    )
    m = None
    try:
        sitl.start_thread()
        m = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        m.add_any_connection(f"udpin://127.0.0.1:{gcs_port}")
        system = m.first_autopilot(20.0)
        assert system is not None, "MAVSDK saw no autopilot"
        home = Home(sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg, sitl.cfg.home_alt_m)

        def e7(x: float, y: float) -> tuple[int, int]:
            lat, lon = home.geodetic(x, y)
            return int(round(lat * 1e7)), int(round(lon * 1e7))

        items = [
            RawItem(
                seq=i,
                frame=6,
                command=16,
                current=int(i == 0),
                autocontinue=1,
                param1=0.0,
                param2=0.0,
                param3=0.0,
                param4=float("nan"),
                x=e7(*p[:2])[0],
                y=e7(*p[:2])[1],
                z=p[2],
                mission_type=0,
            )
            for i, p in enumerate(WAYPOINTS)
        ]
        MissionRaw(system).upload_mission(items)  # raises MissionRawError unless ACCEPTED
        fence = GeofenceData(
            polygons=[Polygon([Point(*(v / 1e7 for v in e7(x, y))) for x, y in SQUARE], FenceType.EXCLUSION)],
            circles=[
                Circle(Point(*(v / 1e7 for v in e7(*CIRCLE_CENTER))), CIRCLE_RADIUS_M, FenceType.EXCLUSION)
            ],
        )
        Geofence(system).upload_geofence(fence)  # raises GeofenceError unless ACCEPTED
        assert len(sitl.missions.plans[0]) == 3 and len(sitl.missions.plans[1]) == 5

        samples: list[tuple[float, float, float]] = []
        lock = threading.Lock()

        def on_pv(pv, _ud) -> None:
            p = pv.position
            if p.north_m == p.north_m:
                with lock:
                    samples.append((p.east_m, p.north_m, -p.down_m))  # NED -> ENU

        tel = Telemetry(system)
        tel.subscribe_position_velocity_ned(on_pv)
        assert wait_until(lambda: samples, 10.0)

        code = main(
            ["run", "--connect", f"udpin://127.0.0.1:{daemon_port}", "--mission", "autopilot", "--arm"]
        )
        out = capsys.readouterr()
        assert code == 0, out.err
        assert "fence[seq=0]" in out.out and "fence[seq=4]" in out.out  # polygon + circle
        # MAVSDK's telemetry reaches the last waypoint (its last samples, within 0.3 m)
        assert wait_until(lambda: math.dist(samples[-1], WAYPOINTS[-1]) < 0.3, 5.0), samples[-1]
        with lock:
            got = list(samples)
        assert len(got) > 300
        worst = min(signed_distance(z, p)[0] for z in ZONES for p in got)
        assert worst > 0.0, worst
        # and it flew the route: it passed beside both zones (within 3 m of each)
        for z in ZONES:
            assert min(signed_distance(z, p)[0] for p in got) < 3.0
    finally:
        if m is not None:
            m.destroy()
        sitl.stop()
