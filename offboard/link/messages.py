"""Builders for the MAVLink messages the daemon sends (pymavlink MAVLink 2 `common` classes).

Pure constructors: no sockets. The transport packs them (sequence numbers, ids, CRC).
"""

from __future__ import annotations

from collections.abc import Sequence

from pymavlink.dialects.v20 import common as mavlink2

from offboard.link import px4

MAVLinkMessage = mavlink2.MAVLink_message


def heartbeat(gcs: bool = False) -> mavlink2.MAVLink_heartbeat_message:
    """The daemon's own HEARTBEAT: an onboard controller (type 18, autopilot INVALID), or a
    ground station (type 6) when `gcs` (PX4 then also sends STATUSTEXT to this link)."""
    return mavlink2.MAVLink_heartbeat_message(
        type=px4.MAV_TYPE_GCS if gcs else px4.MAV_TYPE_ONBOARD_CONTROLLER,
        autopilot=px4.MAV_AUTOPILOT_INVALID,
        base_mode=0,
        custom_mode=0,
        system_status=px4.MAV_STATE_ACTIVE,
        mavlink_version=3,
    )


def command_long(
    target_system: int, target_component: int, command: int, confirmation: int, params: Sequence[float]
) -> mavlink2.MAVLink_command_long_message:
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(
        target_system, target_component, command, confirmation, *p[:7]
    )


def set_mode_params(mode: px4.Px4Mode, armed: bool) -> tuple[float, float, float]:
    """DO_SET_MODE params 1-3: base mode (CUSTOM_MODE_ENABLED, + SAFETY_ARMED when armed),
    main mode, sub mode."""
    base = px4.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (px4.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    return (float(base), float(mode.main), float(mode.sub))


def set_message_interval_params(message_id: int, rate_hz: float) -> tuple[float, float]:
    """SET_MESSAGE_INTERVAL params 1-2: message id, interval in microseconds."""
    return (float(message_id), float(round(1e6 / rate_hz)))


def set_attitude_target(
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    q_ned_frd: Sequence[float],
    thrust_norm: float,
) -> mavlink2.MAVLink_set_attitude_target_message:
    """Attitude (body FRD -> local NED, [w, x, y, z]) + normalized thrust; body rates ignored."""
    return mavlink2.MAVLink_set_attitude_target_message(
        time_boot_ms & 0xFFFFFFFF,
        target_system,
        target_component,
        px4.TYPE_MASK_ATTITUDE_THRUST,
        [float(q_ned_frd[0]), float(q_ned_frd[1]), float(q_ned_frd[2]), float(q_ned_frd[3])],
        0.0,
        0.0,
        0.0,
        float(thrust_norm),
    )


def set_position_target_local_ned(
    time_boot_ms: int,
    target_system: int,
    target_component: int,
    p_ned_m: Sequence[float],
    v_ned_m_s: Sequence[float],
    a_ned_m_s2: Sequence[float],
    yaw_ned_rad: float,
) -> mavlink2.MAVLink_set_position_target_local_ned_message:
    """A trajectory point for PX4's own position controller: position, velocity and
    acceleration feed-forward (local NED) and yaw (NED, rad); yaw rate ignored."""
    return mavlink2.MAVLink_set_position_target_local_ned_message(
        time_boot_ms & 0xFFFFFFFF,
        target_system,
        target_component,
        px4.MAV_FRAME_LOCAL_NED,
        px4.TYPE_MASK_POSITION_VELOCITY_ACCEL_YAW,
        float(p_ned_m[0]),
        float(p_ned_m[1]),
        float(p_ned_m[2]),
        float(v_ned_m_s[0]),
        float(v_ned_m_s[1]),
        float(v_ned_m_s[2]),
        float(a_ned_m_s2[0]),
        float(a_ned_m_s2[1]),
        float(a_ned_m_s2[2]),
        float(yaw_ned_rad),
        0.0,
    )


def param_request_read(
    target_system: int, target_component: int, name: str
) -> mavlink2.MAVLink_param_request_read_message:
    """Read one parameter by name (param_index -1)."""
    return mavlink2.MAVLink_param_request_read_message(
        target_system, target_component, name.encode("ascii"), -1
    )


def param_name(param_id: bytes | str) -> str:
    """PARAM_VALUE.param_id (16 chars, NUL-padded) as a str."""
    if isinstance(param_id, bytes):
        param_id = param_id.decode("ascii", errors="replace")
    return param_id.split("\x00", 1)[0]
