"""The offboard protocol's vocabulary (`offboard.link.protocol`): its phases, why it stopped (and
the exit code each reason gives), what a PX4 HEARTBEAT says, the configuration, the HEARTBEATs
that confirm a mode or arm command, and the records of a pending command or parameter read."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import Enum

from offboard.link import px4
from offboard.link.messages import MAVLinkMessage


class Phase(str, Enum):
    SETUP = "setup"
    WAIT_STATE = "wait_state"
    STREAM = "stream"
    REQUEST_OFFBOARD = "request_offboard"
    CONFIRM_OFFBOARD = "confirm_offboard"
    ARMING = "arming"
    WAIT_ARMED = "wait_armed"
    FLYING = "flying"
    PAUSED = "paused"
    FINISHING = "finishing"
    WAIT_DISARM = "wait_disarm"
    FAILSAFE = "failsafe"
    DONE = "done"


class ExitReason(str, Enum):
    """Why the daemon stopped. `exit_code` is what `offboard run` exits with."""

    COMPLETED = "completed"
    INTERRUPTED = "interrupted"
    TELEMETRY_LOST = "telemetry lost"
    PILOT_TAKEOVER = "pilot takeover"
    DISARMED = "disarmed externally"
    INFEASIBLE = "constraint infeasible"
    GEOFENCE = "geofence breach"
    LOW_BATTERY = "low battery"
    CONTROLLER_ERROR = "controller error"
    COMMAND_FAILED = "command failed"
    AUTOPILOT_RESTARTED = "autopilot restarted"
    #: a fence uploaded during the flight has a zone around the vehicle: it holds there
    INSIDE_ZONE = "inside a new no-fly zone"
    #: a fence uploaded during the flight leaves no route for the rest of the mission
    REROUTE_FAILED = "no route with the new fence"
    #: a fence uploaded during the flight could not be downloaded for `fence_stale_s`
    FENCE_STALE = "new fence not downloaded"

    @property
    def exit_code(self) -> int:
        return _EXIT_CODES[self]

    @property
    def is_failsafe(self) -> bool:
        return self not in (ExitReason.COMPLETED, ExitReason.INTERRUPTED)


_EXIT_CODES = {
    ExitReason.COMPLETED: 0,
    ExitReason.INTERRUPTED: 0,
    ExitReason.COMMAND_FAILED: 4,
    ExitReason.TELEMETRY_LOST: 5,
    ExitReason.INFEASIBLE: 5,
    ExitReason.GEOFENCE: 5,
    ExitReason.LOW_BATTERY: 5,
    ExitReason.CONTROLLER_ERROR: 5,
    ExitReason.PILOT_TAKEOVER: 6,
    ExitReason.DISARMED: 6,
    ExitReason.AUTOPILOT_RESTARTED: 5,
    ExitReason.INSIDE_ZONE: 5,
    ExitReason.REROUTE_FAILED: 5,
    ExitReason.FENCE_STALE: 5,
}


def shows_mode(mode: px4.Px4Mode) -> Callable[[VehicleStatus], bool]:
    """A HEARTBEAT confirming a DO_SET_MODE `mode`."""
    return lambda st: st.mode == mode


def shows_armed(st: VehicleStatus) -> bool:
    """A HEARTBEAT confirming an ARM."""
    return st.armed


def shows_landing(st: VehicleStatus) -> bool:
    """A HEARTBEAT confirming DO_SET_MODE AUTO.LAND: landing, or landed already (disarmed; PX4
    then leaves AUTO.LAND)."""
    return st.mode == px4.MODE_LAND or not st.armed


#: Failsafe actions -> the PX4 mode asked for.
ACTION_MODES = {"hold": px4.MODE_HOLD, "land": px4.MODE_LAND, "return": px4.MODE_RTL}


@dataclass(frozen=True, slots=True)
class VehicleStatus:
    """What a PX4 HEARTBEAT says."""

    armed: bool
    mode: px4.Px4Mode
    system_status: int

    @classmethod
    def from_heartbeat(cls, base_mode: int, custom_mode: int, system_status: int) -> VehicleStatus:
        return cls(
            bool(base_mode & px4.MAV_MODE_FLAG_SAFETY_ARMED),
            px4.Px4Mode.from_custom_mode(custom_mode),
            int(system_status),
        )


@dataclass(frozen=True, slots=True)
class ProtocolConfig:
    """Timing and behaviour of the protocol. Times in seconds (wall clock unless noted)."""

    target_system: int = 1
    target_component: int = px4.MAV_COMP_ID_AUTOPILOT1
    arm: bool = False
    gcs_heartbeat: bool = False
    heartbeat_period_s: float = 1.0
    telemetry_rate_hz: float = 100.0
    stream_messages: tuple[int, ...] = (px4.MSG_ID_LOCAL_POSITION_NED, px4.MSG_ID_ATTITUDE_QUATERNION)
    params: tuple[str, ...] = ("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "COM_OF_LOSS_T")
    param_timeout_s: float = 1.0
    param_attempts: int = 2
    #: vehicle time (s) of setpoint streaming before OFFBOARD is requested
    stream_before_offboard_s: float = 1.0
    #: the first wait for a COMMAND_ACK (vehicle time); each next one `ack_backoff` times
    #: longer, at most `ack_timeout_max_s`; `command_attempts` transmissions in all
    ack_timeout_s: float = 1.0
    ack_backoff: float = 2.0
    ack_timeout_max_s: float = 3.0
    command_attempts: int = 5
    #: a wait on the vehicle's clock also ends after this many times as long in wall time (the
    #: vehicle's clock unknown, or standing still because telemetry stopped)
    vehicle_clock_stall_factor: float = 4.0
    #: HEARTBEATs showing the old state before a confirmation (CONFIRM_OFFBOARD, WAIT_ARMED) may
    #: time out
    confirm_heartbeats: int = 2
    rejected_retry_s: float = 1.0
    rejected_attempts: int = 5
    mode_confirm_timeout_s: float = 3.0
    #: wall time to wait for a human to arm; None = wait indefinitely
    arm_wait_timeout_s: float | None = None
    arm_confirm_timeout_s: float = 3.0
    watchdog_period_s: float = 0.05
    #: wall time to wait for the disarm after asking for AUTO.LAND
    land_timeout_s: float = 120.0
    #: after someone else changed the mode: pause (no commands; setpoints keep streaming, which
    #: PX4 ignores outside OFFBOARD) and resume when OFFBOARD is selected again, instead of exiting
    resume_after_takeover: bool = False


@dataclass(slots=True)
class PendingCommand:
    label: str
    command: int
    params: tuple[float, ...]
    on_result: Callable[[bool, str, float], list[MAVLinkMessage]]
    #: a HEARTBEAT's status that shows the command took effect (mode and arm commands)
    confirm: Callable[[VehicleStatus], bool] | None = None
    attempts: int = 0
    rejected: int = 0
    transmissions: int = 0
    sent_at_s: float = 0.0
    #: the vehicle's clock when it was last sent (None: not known then)
    sent_vehicle_s: float | None = None
    #: vehicle seconds waited in all, over the attempts so far
    waited_s: float = 0.0
    retry_at_s: float | None = None
    #: the waits run on the wall clock, `attempts_max` transmissions at most (a failsafe after
    #: the telemetry was lost: the vehicle's clock stands still, so it cannot time them)
    wall_clock: bool = False
    attempts_max: int | None = None


@dataclass(slots=True)
class ParamRead:
    name: str
    attempts: int = 0
    sent_at_s: float = 0.0


@dataclass(slots=True)
class ProtocolStats:
    setpoints_sent: int = 0
    watchdog_resends: int = 0
    heartbeats_sent: int = 0
    commands_sent: int = 0
    acks_ignored: int = 0
