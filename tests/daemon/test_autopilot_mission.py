"""`offboard run --mission autopilot` / `offboard check autopilot` against the bundled SITL: a
ground station uploads the plan on the SITL's ground-station link (as QGroundControl would), the
daemon downloads it on the offboard link and flies it, or refuses bad items (exit 2, one line
naming the item's sequence number) before anything is armed.

Independent evidence: the SITL's own plant state and arming, and the ground-station link's
LOCAL_POSITION_NED stream (the SITL's telemetry, not the daemon's records)."""

from __future__ import annotations

import math

import pytest

from offboard.cli import main
from offboard.daemon.autopilot_plan import (
    AutopilotPlan,
    plan_to_mission,
    transfer,
    upload_mission,
)
from offboard.errors import MissionError
from offboard.geometry import signed_distance
from offboard.link.mission_protocol import MissionClient, MissionItem, MissionTransferConfig
from offboard.mission import loads_mission
from offboard.mission.items import Home, mission_to_items
from tests.daemon.ground import Ground, sitl_with_ground

pytestmark = pytest.mark.e2e

TWO_FENCES = """
name = "two-fences"
frame = "enu"
on_complete = "hold"
speed_m_s = 2.0
[[waypoints]]
position_m = [0.0, 0.0, 2.0]
[[waypoints]]
position_m = [14.0, 0.0, 2.0]
[[waypoints]]
position_m = [14.0, 10.0, 2.0]
[[zones]]
kind = "cylinder"
name = "a"
center_m = [7.0, 0.0]
radius_m = 1.5
z_range_m = [-10000.0, 10000.0]
[[zones]]
kind = "cylinder"
name = "b"
center_m = [14.0, 5.0]
radius_m = 1.5
z_range_m = [-10000.0, 10000.0]
"""


@pytest.fixture
def sitl_gcs():
    with sitl_with_ground() as (sitl, ground, url):
        yield sitl, ground, ground.sysid, url


@pytest.mark.timeout(150)
def test_run_flies_the_uploaded_mission_and_keeps_out_of_its_fences(sitl_gcs, capsys):
    """A ground station uploads 3 waypoints and 2 exclusion circles; `offboard run --mission
    autopilot --arm` prints the summary, flies it (exit 0): the SITL's plant ends within 0.3 m
    of the last waypoint and no ground-station sample is inside either fence."""
    sitl, ground, sysid, url = sitl_gcs
    mission = loads_mission(TWO_FENCES)
    upload_mission(ground.link, sysid, mission)
    ground.start()
    code = main(["run", "--connect", url, "--mission", "autopilot", "--arm"])
    out = capsys.readouterr()
    assert code == 0, out.err
    assert "fence[seq=0]" in out.out and "fence[seq=1]" in out.out  # the check summary
    assert math.dist(sitl.sim.state.p_enu_m, (14.0, 10.0, 2.0)) < 0.3
    seen = ground.positions_enu_m()
    assert len(seen) > 100
    worst = min(signed_distance(z, p)[0] for z in mission.zones for p in seen)
    assert worst > 0.0, worst


def _upload_raw(ground: Ground, sysid: int, mtype: int, items: list[MissionItem]) -> None:
    c = MissionClient(MissionTransferConfig(sysid, 1))
    transfer(ground.link, c, c.upload(mtype, items, ground.link.now()), sysid)


@pytest.mark.timeout(60)
def test_unsupported_command_exit_2_names_the_seq_and_nothing_is_armed(sitl_gcs, capsys):
    """Mission item seq 2 is MAV_CMD 31 (LOITER_TO_ALT, accepted by PX4, not by this planner):
    exit 2, one stderr line naming mission[seq=2], the SITL never armed."""
    sitl, ground, sysid, url = sitl_gcs
    home = Home(sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg, sitl.cfg.home_alt_m)
    items, _f, _w = mission_to_items(loads_mission(TWO_FENCES.split("[[zones]]")[0]), home)
    bad = items[:2] + [MissionItem(2, 6, 31, (0.0, 0.0, 0.0, 0.0), items[2].x_e7, items[2].y_e7, 2.0)]
    _upload_raw(ground, sysid, 0, bad)
    code = main(["run", "--connect", url, "--mission", "autopilot", "--arm"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "mission[seq=2]" in err[-1] and "MAV_CMD 31 is not supported" in err[-1]
    assert not sitl.sim.armed


@pytest.mark.timeout(60)
def test_waypoint_inside_an_exclusion_fence_exit_2(sitl_gcs, capsys):
    """A fence circle uploaded over the second waypoint: `offboard check autopilot` exits 2 with
    one line naming that waypoint's item mission[seq=2] and the fence fence[seq=0]."""
    sitl, ground, sysid, url = sitl_gcs
    m = loads_mission(TWO_FENCES.split("[[zones]]")[0])
    home = Home(sitl.cfg.home_lat_deg, sitl.cfg.home_lon_deg, sitl.cfg.home_alt_m)
    m_items, _f, _w = mission_to_items(m, home)
    _upload_raw(ground, sysid, 0, m_items)
    fence = MissionItem(0, 5, 5004, (2.0, 0.0, 0.0, 0.0), m_items[2].x_e7, m_items[2].y_e7, 0.0, 1)
    _upload_raw(ground, sysid, 1, [fence])
    code = main(["check", "autopilot", "--connect", url])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert "mission[seq=2]" in err[-1] and "fence[seq=0]" in err[-1] and "inside" in err[-1]


def test_two_vertex_polygon_from_the_wire_is_a_mission_error_naming_the_seq():
    """A fence polygon announcing 2 vertices (PX4 itself refuses its upload; an autopilot that
    stored it anyway): MissionError (exit 2) naming fence[seq=0].param1."""
    home = Home(47.397742, 8.545594, 488.0)
    m = loads_mission(TWO_FENCES.split("[[zones]]")[0])
    m_items, _f, _w = mission_to_items(m, home)
    poly = tuple(
        MissionItem(i, 5, 5002, (2.0, 0.0, 0.0, 0.0), 473980000 + 10 * i, 85460000, 0.0, 1) for i in range(2)
    )
    plan = AutopilotPlan(tuple(m_items), poly, (), 0, 0, 0, home)
    with pytest.raises(MissionError) as e:
        plan_to_mission(plan, 1)
    assert e.value.exit_code == 2 and "fence[seq=0].param1" in str(e.value)
    assert "2 vertices" in str(e.value)
