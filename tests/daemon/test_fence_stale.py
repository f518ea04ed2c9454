"""A fence uploaded in flight that cannot be downloaded (`failsafe.fence_stale_s`), and an
inclusion fence uploaded in flight. As in test_live_fence.py: a ground station on the SITL's GCS
link uploads while `offboard run --mission autopilot --arm` flies, in lockstep.

Independent evidence: the SITL's own mode, armed state and true plant position, the ground
station's upload results, and the daemon's exit code and stderr line."""

from __future__ import annotations

import pytest

from offboard.cli import main
from offboard.daemon.autopilot_plan import upload_mission
from offboard.link.mission_protocol import MISSION_TYPE_FENCE, MissionItem
from offboard.mission import loads_mission
from offboard.mission.items import FENCE_CIRCLE_EXCLUSION, FENCE_CIRCLE_INCLUSION, Home
from tests.daemon.ground import sitl_with_ground

pytestmark = pytest.mark.e2e

LONG = """
name = "long-leg"
frame = "enu"
on_complete = "hold"
speed_m_s = 2.0
[[waypoints]]
position_m = [0.0, 0.0, 2.0]
[[waypoints]]
position_m = [30.0, 0.0, 2.0]
"""


#: 200 m at 2 m/s: the stale-fence failsafe counts wall seconds (as on a vehicle), and lockstep
#: flies many simulated seconds a wall second (30x on the 2-core VM on 2026-12-24, where the
#: 30 m leg's 13.5 s took 0.5 s and ended before a 1 s failsafe could); 100 s of route outlasts
#: it on any machine slower than 100x, and the test still ends ~1 s after the upload
VERY_LONG = LONG.replace("position_m = [30.0, 0.0, 2.0]", "position_m = [200.0, 0.0, 2.0]")


def _flight(text: str):
    with sitl_with_ground(true_positions=True) as (sitl, ground, url):
        upload_mission(ground.link, ground.sysid, loads_mission(text))
        home = Home(sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg, sitl.cfg.home_alt_m)
        yield sitl, ground, home, url


@pytest.fixture
def flight():
    """The SITL with the 30 m leg on the autopilot, a ground station on its GCS link."""
    yield from _flight(LONG)


@pytest.fixture
def long_flight():
    """The same with the 200 m leg (VERY_LONG)."""
    yield from _flight(VERY_LONG)


def _circle(home: Home, center_enu_m, radius_m: float, command: int) -> MissionItem:
    lat, lon = home.geodetic(*center_enu_m)
    return MissionItem(
        0,
        6,
        command,
        (radius_m, 0.0, 0.0, 0.0),
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        0.0,
        MISSION_TYPE_FENCE,
    )


@pytest.mark.timeout(120)
def test_a_fence_that_cannot_be_downloaded_holds_after_fence_stale_s(long_flight, tmp_path, capsys):
    """A harmless exclusion circle far off the route is uploaded at x = 3 m; from then on the
    SITL answers none of the daemon's mission-protocol messages (its fence re-downloads all
    fail). With failsafe.fence_stale_s = 1 s: exit 5, one stderr line naming the stale fence and
    the key, the SITL holding (AUTO.LOITER, armed) short of the route's end (x < 198 m)."""
    sitl, ground, home, url = long_flight
    ground.uploads = [(MISSION_TYPE_FENCE, [_circle(home, (0.0, 60.0), 2.0, FENCE_CIRCLE_EXCLUSION)])]
    ground.trigger_x_m = 3.0
    missions = sitl.missions
    handle = missions.handle

    def deaf_to_the_daemon(msg, link_name, now_s):
        # deaf from the moment the SITL holds the new fence (not from when the ground station
        # hears its MISSION_ACK: between the two, the daemon may already have downloaded it)
        if link_name == "offboard" and missions.plans[MISSION_TYPE_FENCE]:
            return []  # the daemon's downloads after the upload go unanswered
        return handle(msg, link_name, now_s)

    sitl.missions.handle = deaf_to_the_daemon
    cfg = tmp_path / "run.toml"
    cfg.write_text("[failsafe]\nfence_stale_s = 1.0\n")
    ground.start()
    code = main(["run", "--connect", url, "--mission", "autopilot", "--arm", "--config", str(cfg)])
    err = capsys.readouterr().err.strip().splitlines()
    assert len(ground.upload_results) == 1 and getattr(ground.upload_results[0], "opaque_id", 0)
    assert code == 5, err
    line = [e for e in err if "could not be downloaded" in e]
    assert len(line) == 1 and "failsafe.fence_stale_s = 1 s" in line[0], err
    assert sitl.sim.mode == (4, 3) and sitl.sim.armed
    assert sitl.sim.state.p_enu_m[0] < 198.0


@pytest.mark.timeout(120)
def test_an_inclusion_fence_that_leaves_out_the_rest_of_the_route_holds(flight, capsys):
    """An inclusion circle of radius 12 m around home uploaded at x = 3 m (the vehicle inside
    it, the last waypoint at x = 30 m outside): the daemon takes it as the new geofence and,
    with no route left inside it, holds: exit 5, one stderr line naming the waypoint and the
    geofence, the SITL in AUTO.LOITER, armed, inside the circle (true position)."""
    sitl, ground, home, url = flight
    ground.uploads = [(MISSION_TYPE_FENCE, [_circle(home, (0.0, 0.0), 12.0, FENCE_CIRCLE_INCLUSION)])]
    ground.trigger_x_m = 3.0
    ground.start()
    code = main(["run", "--connect", url, "--mission", "autopilot", "--arm"])
    err = capsys.readouterr().err.strip()
    assert code == 5, err
    assert "no route for the rest of the mission with the new fence" in err
    assert "geofence" in err
    assert sitl.sim.mode == (4, 3) and sitl.sim.armed
    x, y, _z = sitl.sim.state.p_enu_m
    assert (x * x + y * y) ** 0.5 < 12.0
