"""PX4's MAVLink conventions as named constants (docs/DESIGN.md section 4, docs/PX4-WIRE-FACTS.md).

Pure data and small pure functions: modes (custom_mode = main << 16 | sub << 24), commands,
COMMAND_ACK results, SET_ATTITUDE_TARGET type_mask bits, parameter decoding.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

# --- main modes (bits 16-23 of custom_mode) and AUTO sub modes (bits 24-31) -------------------
MAIN_MANUAL = 1
MAIN_ALTCTL = 2
MAIN_POSCTL = 3
MAIN_AUTO = 4
MAIN_ACRO = 5
MAIN_OFFBOARD = 6
MAIN_STABILIZED = 7

SUB_AUTO_READY = 1
SUB_AUTO_TAKEOFF = 2
SUB_AUTO_LOITER = 3
SUB_AUTO_MISSION = 4
SUB_AUTO_RTL = 5
SUB_AUTO_LAND = 6

_MAIN_NAMES = {
    MAIN_MANUAL: "MANUAL",
    MAIN_ALTCTL: "ALTCTL",
    MAIN_POSCTL: "POSCTL",
    MAIN_AUTO: "AUTO",
    MAIN_ACRO: "ACRO",
    MAIN_OFFBOARD: "OFFBOARD",
    MAIN_STABILIZED: "STABILIZED",
}
_AUTO_SUB_NAMES = {
    SUB_AUTO_READY: "READY",
    SUB_AUTO_TAKEOFF: "TAKEOFF",
    SUB_AUTO_LOITER: "LOITER",
    SUB_AUTO_MISSION: "MISSION",
    SUB_AUTO_RTL: "RTL",
    SUB_AUTO_LAND: "LAND",
}

# --- HEARTBEAT fields ------------------------------------------------------------------------
MAV_AUTOPILOT_INVALID = 8
MAV_AUTOPILOT_PX4 = 12
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_COMP_ID_AUTOPILOT1 = 1
MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_STATE_ACTIVE = 4
#: system_status of a booting autopilot (a flying one never reports these)
MAV_STATE_UNINIT = 0
MAV_STATE_BOOT = 1

# --- commands and results --------------------------------------------------------------------
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_REQUEST_MESSAGE = 512

MAV_RESULT_ACCEPTED = 0
MAV_RESULT_TEMPORARILY_REJECTED = 1
MAV_RESULT_DENIED = 2
MAV_RESULT_UNSUPPORTED = 3
MAV_RESULT_FAILED = 4
MAV_RESULT_IN_PROGRESS = 5
MAV_RESULT_CANCELLED = 6

RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}
COMMAND_NAMES = {
    MAV_CMD_DO_SET_MODE: "DO_SET_MODE",
    MAV_CMD_COMPONENT_ARM_DISARM: "COMPONENT_ARM_DISARM",
    MAV_CMD_SET_MESSAGE_INTERVAL: "SET_MESSAGE_INTERVAL",
}

# --- message ids used with SET_MESSAGE_INTERVAL ---------------------------------------------
MSG_ID_ATTITUDE_QUATERNION = 31
MSG_ID_LOCAL_POSITION_NED = 32
MSG_ID_ODOMETRY = 331
MSG_ID_GPS_GLOBAL_ORIGIN = 49
#: the SIH plant's ground truth (PX4 fills it from the *_groundtruth topics; PX4-WIRE-FACTS.md)
MSG_ID_HIL_STATE_QUATERNION = 115

# --- SET_ATTITUDE_TARGET.type_mask bits ------------------------------------------------------
ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE = 1
ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE = 2
ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE = 4
ATTITUDE_TARGET_TYPEMASK_THRUST_BODY_SET = 32
ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE = 64
ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE = 128

#: Attitude + thrust, body rates ignored (= 7, what MAVSDK's set_attitude sends).
TYPE_MASK_ATTITUDE_THRUST = (
    ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
    | ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    | ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
)

# --- SET_POSITION_TARGET_LOCAL_NED ------------------------------------------------------------
MAV_FRAME_LOCAL_NED = 1
POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE = 2048

#: Position + velocity + acceleration feed-forward + yaw, yaw rate ignored (= 2048): what a PX4
#: user streams to fly a trajectory with PX4's own position controller.
TYPE_MASK_POSITION_VELOCITY_ACCEL_YAW = POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE

# --- parameter types -------------------------------------------------------------------------
MAV_PARAM_TYPE_UINT8 = 1
MAV_PARAM_TYPE_INT8 = 2
MAV_PARAM_TYPE_UINT16 = 3
MAV_PARAM_TYPE_INT16 = 4
MAV_PARAM_TYPE_UINT32 = 5
MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9

# --- EXTENDED_SYS_STATE.landed_state ---------------------------------------------------------
LANDED_STATE_NAMES = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}


@dataclass(frozen=True, slots=True)
class Px4Mode:
    """A PX4 flight mode as (main, sub); sub is 0 outside AUTO."""

    main: int
    sub: int = 0

    @property
    def custom_mode(self) -> int:
        return (self.main << 16) | (self.sub << 24)

    @property
    def name(self) -> str:
        main = _MAIN_NAMES.get(self.main, f"MAIN{self.main}")
        if self.main == MAIN_AUTO:
            return f"AUTO.{_AUTO_SUB_NAMES.get(self.sub, f'SUB{self.sub}')}"
        return main

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode:
        main = (int(custom_mode) >> 16) & 0xFF
        sub = (int(custom_mode) >> 24) & 0xFF
        return cls(main, sub if main == MAIN_AUTO else 0)


MODE_OFFBOARD = Px4Mode(MAIN_OFFBOARD)
MODE_HOLD = Px4Mode(MAIN_AUTO, SUB_AUTO_LOITER)
MODE_LAND = Px4Mode(MAIN_AUTO, SUB_AUTO_LAND)
MODE_RTL = Px4Mode(MAIN_AUTO, SUB_AUTO_RTL)


def decode_param_value(value: float, param_type: int) -> float:
    """A PARAM_VALUE's value as a number. PX4 encodes integers bytewise (the int's bits sent as
    a float; docs/PX4-WIRE-FACTS.md section 2), so integers are re-read from the float's bytes."""
    if param_type == MAV_PARAM_TYPE_REAL32:
        return float(value)
    raw = struct.pack("<f", value)
    fmt = {
        MAV_PARAM_TYPE_UINT8: "<B3x",
        MAV_PARAM_TYPE_INT8: "<b3x",
        MAV_PARAM_TYPE_UINT16: "<H2x",
        MAV_PARAM_TYPE_INT16: "<h2x",
        MAV_PARAM_TYPE_UINT32: "<I",
        MAV_PARAM_TYPE_INT32: "<i",
    }.get(param_type)
    if fmt is None:
        return float(value)
    return float(struct.unpack(fmt, raw)[0])
