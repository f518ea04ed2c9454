"""PX4 conventions: mode encoding and parameter decoding, against values recorded from a real
PX4 (docs/PX4-WIRE-FACTS.md sections 1, 2, 5, 7, 8)."""

import struct

import pytest
from pymavlink.dialects.v20 import common as mavlink2

from offboard.daemon.core import HANDLED_MESSAGE_IDS, PLAN_MESSAGE_IDS, Daemon
from offboard.link import px4


@pytest.mark.parametrize(
    "custom_mode, name",
    [
        (50593792, "AUTO.LOITER"),
        (393216, "OFFBOARD"),
        (196608, "POSCTL"),
        (100925440, "AUTO.LAND"),
    ],
)
def test_recorded_custom_modes(custom_mode, name):
    """The custom_mode values the recorded PX4 sent decode to these modes and encode back."""
    mode = px4.Px4Mode.from_custom_mode(custom_mode)
    assert mode.name == name and mode.custom_mode == custom_mode


def test_int32_parameter_is_bytewise():
    """SYS_AUTOSTART = 10040 arrives as the float with the int's bits (1.4069e-41): decoded 10040."""
    as_float = struct.unpack("<f", struct.pack("<i", 10040))[0]
    assert as_float == pytest.approx(1.4069e-41, rel=1e-4)
    assert px4.decode_param_value(as_float, px4.MAV_PARAM_TYPE_INT32) == 10040.0
    assert px4.decode_param_value(0.5, px4.MAV_PARAM_TYPE_REAL32) == 0.5


def test_type_mask_is_mavsdk_attitude():
    """Attitude + thrust with the three body-rate ignore bits: 7, what MAVSDK sends."""
    assert px4.TYPE_MASK_ATTITUDE_THRUST == 7


def test_message_filter_covers_every_handler():
    """The ids the transport decodes are exactly those the daemon has handlers for (the plan
    messages only when the mission came from the autopilot)."""
    ids = {getattr(mavlink2, f"MAVLINK_MSG_ID_{name}") for name in Daemon._handlers}
    assert ids == set(HANDLED_MESSAGE_IDS) | set(PLAN_MESSAGE_IDS)
    assert not HANDLED_MESSAGE_IDS & PLAN_MESSAGE_IDS
