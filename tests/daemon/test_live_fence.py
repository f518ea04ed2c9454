"""Live fence updates (issue 11): a second client on the SITL's ground-station link (as
QGroundControl would, with the mission-protocol client) uploads a fence while `offboard run
--mission autopilot --arm` flies; the daemon re-downloads it between control steps, keeps out of
the new zone, re-plans the rest of the route, refuses a new mission, and holds (exit 5) when the
new zone is around the vehicle.

Independent evidence: the SITL plant's true position (`sitl.sim.state`, sampled by the ground
client's thread on every ground-station message) against the uploaded zone's geometry, the
SITL's own mode, and the daemon's events.log / flight.csv."""

from __future__ import annotations

import csv
import itertools
import math

import pytest

from offboard.cli import main
from offboard.daemon.autopilot_plan import upload_mission
from offboard.geometry import CylinderZone, signed_distance
from offboard.link.mission_protocol import (
    MISSION_TYPE_FENCE,
    MISSION_TYPE_MISSION,
    MissionItem,
)
from offboard.mission import loads_mission
from offboard.mission.items import Home, mission_to_items
from tests.daemon.ground import sitl_with_ground

pytestmark = pytest.mark.e2e

ROUTE = """
name = "live"
frame = "enu"
on_complete = "hold"
speed_m_s = 2.0
[[waypoints]]
position_m = [0.0, 0.0, 2.0]
[[waypoints]]
position_m = [12.0, 0.0, 2.0]
[[waypoints]]
position_m = [12.0, 10.0, 2.0]
"""
#: over the middle of the second leg (12, 0) -> (12, 10)
NEW_ZONE = CylinderZone((12.0, 5.0), 1.5, -1e4, 1e4)


@pytest.fixture
def flight():
    with sitl_with_ground(true_positions=True) as (sitl, ground, url):
        upload_mission(ground.link, ground.sysid, loads_mission(ROUTE))
        home = Home(sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg, sitl.cfg.home_alt_m)
        yield sitl, ground, home, url


def _circle(seq: int, home: Home, center_enu_m, radius_m: float) -> MissionItem:
    lat, lon = home.geodetic(*center_enu_m)
    return MissionItem(
        seq,
        6,
        5004,
        (radius_m, 0.0, 0.0, 0.0),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        0.0,
        MISSION_TYPE_FENCE,
    )


def _events(tmp_path) -> list[str]:
    (run_dir,) = tmp_path.iterdir()
    return (run_dir / "events.log").read_text().splitlines()


@pytest.mark.timeout(120)
def test_fence_uploaded_over_the_next_leg_is_kept_out_of_and_the_mission_completes(flight, tmp_path, capsys):
    """At x = 4 m on the first leg the ground station uploads a new mission (refused: logged,
    the flight goes on) and then a fence circle of radius 1.5 m over the middle of the second
    leg. The plant never enters it (true position, every sample after the upload), the rest of
    the route is re-planned around it (events.log), the flight ends at the last waypoint
    (exit 0), and the setpoint stream kept answering every telemetry sample through the update
    (flight.csv: no gap above 1.5 samples)."""
    sitl, ground, home, url = flight
    other = loads_mission(ROUTE.replace("[12.0, 10.0, 2.0]", "[0.0, 10.0, 2.0]"))
    m_items, _f, _w = mission_to_items(other, home)
    ground.uploads = [
        (MISSION_TYPE_MISSION, m_items),
        (MISSION_TYPE_FENCE, [_circle(0, home, NEW_ZONE.center_enu_m, NEW_ZONE.radius_m)]),
    ]
    ground.trigger_x_m = 4.0
    ground.start()
    code = main(["run", "--connect", url, "--mission", "autopilot", "--arm", "--log-dir", str(tmp_path)])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert len(ground.upload_results) == 2 and all(getattr(r, "opaque_id", 0) for r in ground.upload_results)
    assert math.dist(sitl.sim.state.p_enu_m, (12.0, 10.0, 2.0)) < 0.3
    after = ground.samples[ground.uploaded_at :]
    assert len(after) > 200
    worst_true = min(signed_distance(NEW_ZONE, p)[0] for _gcs, p in after)
    worst_gcs = min(signed_distance(NEW_ZONE, g)[0] for g, _p in after)
    assert worst_true > 0.0 and worst_gcs > 0.0, (worst_true, worst_gcs)
    # it went around the zone, not through the middle of the old leg
    assert max(abs(p[0] - 12.0) for _g, p in after if 3.5 <= p[1] <= 6.5) > NEW_ZONE.radius_m
    ev = _events(tmp_path)
    refused = [e for e in ev if "mission changed on the autopilot" in e]
    assert len(refused) == 1 and "refused" in refused[0]
    assert any("fence changed on the autopilot" in e for e in ev)
    assert any("no-fly zone(s), added fence[seq=0], removed none" in e for e in ev)
    assert any("re-planned from the vehicle's position" in e and "1 detour(s)" in e for e in ev), ev
    (run_dir,) = tmp_path.iterdir()
    with open(run_dir / "flight.csv") as f:
        t = [float(r["t_s"]) for r in csv.DictReader(f) if r["phase"] == "flying"]
    gaps = [b - a for a, b in itertools.pairwise(t)]
    assert max(gaps) < 0.015, max(gaps)


@pytest.mark.timeout(90)
def test_fence_uploaded_around_the_vehicle_holds_and_exits_5(flight, tmp_path, capsys):
    """A circle of radius 2 m uploaded around the first leg at x = 5 m when the plant passes
    x = 4.5 m: the vehicle is inside it when the fence arrives: hold (the SITL in AUTO.LOITER,
    still armed), exit 5, one stderr line naming the zone."""
    sitl, ground, home, url = flight
    ground.uploads = [(MISSION_TYPE_FENCE, [_circle(0, home, (5.0, 0.0), 2.0)])]
    ground.trigger_x_m = 4.5
    ground.start()
    code = main(["run", "--connect", url, "--mission", "autopilot", "--arm", "--log-dir", str(tmp_path)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 5
    line = [e for e in err if "inside a new no-fly zone" in e]
    assert len(line) == 1 and "fence[seq=0]" in line[0] and "holding rather than crossing it" in line[0]
    assert sitl.sim.mode == (4, 3) and sitl.sim.armed
    ev = _events(tmp_path)
    assert any("failsafe: inside a new no-fly zone" in e for e in ev)
