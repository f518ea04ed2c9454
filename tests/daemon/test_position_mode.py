"""The daemon's position mode (`DaemonOptions.setpoint = "position"`, `offboard run --controller
px4`): the mission's reference streamed as SET_POSITION_TARGET_LOCAL_NED for PX4's own position
controller, the baseline row "PX4 (own controller)" of the real-PX4 suite.

Evidence: the scripted fake PX4 (tests/daemon/fake_px4.py) decodes the real MAVLink bytes and
flies its own idealised position follower on them; assertions are on the messages it received
and on where its vehicle ended up."""

import itertools
import math

import pytest

from offboard.daemon import Daemon, DaemonOptions
from offboard.errors import ConfigError
from offboard.link.protocol import ExitReason
from tests.daemon.fake_px4 import FakeLink, FakePx4
from tests.daemon.helpers import waypoint_mission

LINE = [(0.0, 0.0, 3.0), (4.0, 0.0, 3.0)]


def fly_position(**opts):
    px = FakePx4(telemetry_hz=100.0)
    options = DaemonOptions(arm=True, heartbeat_timeout_s=3.0, setpoint="position", **opts)
    result = Daemon(FakeLink(px), waypoint_mission(LINE), options=options).run()
    return result, px


def test_position_mode_flies_the_mission_on_the_autopilots_controller():
    """The fake's vehicle, moved only by the position targets, ends within 5 cm of the last
    waypoint and the daemon reports the mission completed."""
    result, px = fly_position()
    assert result.exit_reason is ExitReason.COMPLETED
    assert math.dist(px.p, LINE[-1]) < 0.05


def test_position_mode_sends_no_attitude_setpoints_at_50_hz_in_ned():
    """Only SET_POSITION_TARGET_LOCAL_NED, frame LOCAL_NED, type mask 2048 (yaw rate ignored), at
    most 50 Hz by vehicle time (telemetry at 100 Hz), and NED: up is negative z."""
    _, px = fly_position()
    kinds = {m.get_type() for _, m in px.sent}
    assert "SET_ATTITUDE_TARGET" not in kinds
    sps = [m for _, m in px.sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sps) > 100
    assert {(m.coordinate_frame, m.type_mask) for m in sps} == {(1, 2048)}
    stamps = [m.time_boot_ms for m in sps]
    gaps = [b - a for a, b in itertools.pairwise(stamps)]
    assert min(gaps) >= 19  # ms
    assert min(m.z for m in sps) == pytest.approx(-3.0, abs=0.05)  # the mission's 3 m up


def test_unknown_setpoint_kind_is_a_config_error():
    """A setpoint kind other than attitude/position names the field and the choices."""
    with pytest.raises(ConfigError, match=r"setpoint.*attitude, position"):
        DaemonOptions(setpoint="velocity")
