"""What the daemon is asked to do (`DaemonOptions`) and the autopilot values it reads."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from offboard.control.traffic import TrafficParams
from offboard.daemon.plan import TakeoffSettings
from offboard.daemon.supervisor import SupervisorConfig
from offboard.errors import ConfigError
from offboard.link.protocol import ProtocolConfig

#: Parameters read from the autopilot, and what each one sets.
AUTOPILOT_PARAMS = ("MPC_THR_HOVER", "MPC_TILTMAX_AIR", "COM_OF_LOSS_T")

STATE_SOURCES = ("local", "odometry")
#: what the daemon streams: SET_ATTITUDE_TARGET from its own position law (attitude), or the
#: mission's reference as SET_POSITION_TARGET_LOCAL_NED for PX4's own position controller
#: (position: what a PX4 user flies without this project; the law is not used)
SETPOINT_KINDS = ("attitude", "position")


@dataclass(frozen=True, slots=True)
class DaemonOptions:
    """Everything `run_mission` needs besides the link, the mission and the controller.
    Times in seconds (wall clock unless noted), rates in Hz."""

    arm: bool = False
    sysid: int | None = None
    source_system: int = 254
    source_component: int = 191
    heartbeat_timeout_s: float = 10.0
    telemetry_rate_hz: float = 100.0
    state_source: str = "local"
    first_state_timeout_s: float = 5.0
    gcs_heartbeat: bool = False
    read_params: bool = True
    #: thrust of the level setpoints streamed while the vehicle is disarmed (PX4 ignores them
    #: until armed; they let PX4 accept OFFBOARD and arming)
    ground_idle_thrust: float = 0.1
    takeoff: TakeoffSettings = field(default_factory=TakeoffSettings)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    protocol: ProtocolConfig = field(default_factory=ProtocolConfig)
    log_dir: Path | None = None
    status_line: bool | None = None
    echo_events: bool = False
    keep_records: bool = False
    #: wall-clock cap on the whole run (None: none); hitting it is an interrupt (hold, exit 0)
    max_wall_s: float | None = None
    #: after a pilot takeover, pause instead of exiting and resume when OFFBOARD is selected again
    resume_after_takeover: bool = False
    #: MAVLink 2 signing key (offboard.link.signing.SigningKey; repr hidden) for `open_link`
    signing_key: Any = field(default=None, repr=False)
    #: "attitude" (the position law, SET_ATTITUDE_TARGET at the telemetry rate) or "position"
    #: (the reference as SET_POSITION_TARGET_LOCAL_NED at `position_setpoint_rate_hz`, flown by
    #: PX4's own position controller)
    setpoint: str = "attitude"
    position_setpoint_rate_hz: float = 50.0
    #: other aircraft as moving zones (`offboard.control.traffic`; None: traffic ignored):
    #: GLOBAL_POSITION_INT of other systems, ADSB_VEHICLE and OPEN_DRONE_ID_LOCATION on the
    #: autopilot link and on `traffic_connections`
    traffic: TrafficParams | None = None
    #: system ids of cooperative vehicles (other daemons of this project): they share the
    #: avoidance (1/2 each); every other aircraft is avoided in full
    cooperative_sysids: tuple[int, ...] = ()
    #: extra endpoints that carry traffic only (`offboard run --traffic URL`, e.g. a MAVLink
    #: router output or a ground-station bus): connection strings as --connect takes
    traffic_connections: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if self.setpoint not in SETPOINT_KINDS:
            raise ConfigError(
                "setpoint",
                f"{self.setpoint!r} is not a setpoint kind",
                "use one of: " + ", ".join(SETPOINT_KINDS),
            )
        rate = self.position_setpoint_rate_hz
        if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not 2.0 <= rate <= 1000.0:
            raise ConfigError(
                "position_setpoint_rate_hz",
                f"{rate!r} is not a rate in 2..1000 Hz",
                "PX4's offboard mode needs at least 2 Hz; 50 Hz is usual",
            )
