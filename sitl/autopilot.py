"""Emulated PX4: modes, arming, offboard rules and failsafes, landed detection, the position
cascade for hold/land/takeoff, and the inner attitude loop, over the plant dynamics.

Pure: no sockets and no clocks. `Simulation.advance(dt)` moves simulated time; commands and
setpoints come in as calls; what PX4 would say comes out as `statustexts` (drained by the MAVLink
endpoint). Everything follows docs/PX4-WIRE-FACTS.md where it records a behaviour:

* HEARTBEAT: custom_mode = main << 16 | sub << 24; base_mode = CUSTOM (1) | STABILIZE (16) always,
  + GUIDED|AUTO (8|4) in AUTO modes, + MANUAL_INPUT (64) in manual modes, + ARMED (128); OFFBOARD
  while disarmed without a live setpoint stream is base_mode 1 and system_status UNINIT;
  system_status UNINIT during boot (`boot_s`), STANDBY disarmed, ACTIVE armed, CRITICAL after a
  failsafe until the user selects a mode.
* Any mode change is accepted while disarmed. Arming in OFFBOARD without a live stream (an
  accepted SET_ATTITUDE_TARGET within COM_OF_LOSS_T) is TEMPORARILY_REJECTED with "Arming denied:
  Resolve system health failures first"; switching to OFFBOARD while armed without a stream is
  TEMPORARILY_REJECTED with "Switching to Offboard is currently not available".
* Offboard loss: armed in OFFBOARD with no setpoint for COM_OF_LOSS_T -> "Failsafe activated"
  (CRITICAL) and the COM_OBL_RC_ACT action (default 0: POSCTL, which without RC descends at
  MPC_LAND_SPEED holding x/y; 4 Land, 5 Hold; 3 Return is flown as Land; 6/7 disarm).
* Landed state: ON_GROUND -> IN_AIR 0.15 s after arming ("Takeoff detected" at 0.1 s, as the
  recorded PX4 did even before lift-off) -> LANDING in AUTO.LAND -> ON_GROUND once the vehicle
  has rested on the ground for `land_detect_s` ("Landing detected"), and "Disarmed by landing"
  COM_DISARM_LAND s later; the mode then reverts to the last user-selected mode other than Land.
* Disarm in the air without force (21196): TEMPORARILY_REJECTED, "Disarming denied: not landed".

Inner loop: at `inner_hz` the attitude law (the paper's predictive law from
`offboard.control.attitude`, or the PX4-style attitude/rate controller) turns the attitude
setpoint into body torque, using the true attitude and a noisy gyro for the body rates. Setpoint
derivatives for the predictive law: finite differences of the received setpoints (xi_dot from
the last two, xi_ddot from the last three), extrapolated across the hold until the next setpoint
(xi_d + xi_dot tau + xi_ddot tau^2 / 2); `setpoint_derivatives="zero"` disables them.
"""

from __future__ import annotations

from sitl.inner_loop import InnerLoop
from sitl.px4_modes import (
    AUTO_LAND,
    AUTO_LOITER,
    AUTO_TAKEOFF,
    BASE_ARMED,
    BASE_AUTO,
    BASE_CUSTOM,
    BASE_GUIDED,
    BASE_MANUAL_INPUT,
    BASE_STABILIZE,
    FORCE_MAGIC,
    LANDED_IN_AIR,
    LANDED_LANDING,
    LANDED_ON_GROUND,
    LANDED_TAKEOFF,
    MAIN_ACRO,
    MAIN_ALTCTL,
    MAIN_AUTO,
    MAIN_MANUAL,
    MAIN_OFFBOARD,
    MAIN_POSCTL,
    MAIN_STABILIZED,
    MANUAL_MODES,
    MODE_NAMES,
    OFFBOARD,
    POSCTL,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_FAILED,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
    SEV_CRITICAL,
    SEV_INFO,
    STATUS_ACTIVE,
    STATUS_CRITICAL,
    STATUS_STANDBY,
    STATUS_UNINIT,
    SUB_LAND,
    SUB_LOITER,
    SUB_MISSION,
    SUB_READY,
    SUB_RTL,
    SUB_TAKEOFF,
    SUPPORTED_MODES,
    TEXT_ARM_DENIED,
    TM_ALL_RATES_IGNORE,
    TM_ATTITUDE_IGNORE,
    TM_BODY_PITCH_RATE_IGNORE,
    TM_BODY_ROLL_RATE_IGNORE,
    TM_BODY_YAW_RATE_IGNORE,
    TM_THROTTLE_IGNORE,
    TM_THRUST_BODY_SET,
)
from sitl.sim_state import Setpoint, SimConfig, SimulationState

#: the names `sitl.autopilot` has always offered (the mode encodings live in sitl.px4_modes)
__all__ = [
    "AUTO_LAND",
    "AUTO_LOITER",
    "AUTO_TAKEOFF",
    "BASE_ARMED",
    "BASE_AUTO",
    "BASE_CUSTOM",
    "BASE_GUIDED",
    "BASE_MANUAL_INPUT",
    "BASE_STABILIZE",
    "FORCE_MAGIC",
    "LANDED_IN_AIR",
    "LANDED_LANDING",
    "LANDED_ON_GROUND",
    "LANDED_TAKEOFF",
    "MAIN_ACRO",
    "MAIN_ALTCTL",
    "MAIN_AUTO",
    "MAIN_MANUAL",
    "MAIN_OFFBOARD",
    "MAIN_POSCTL",
    "MAIN_STABILIZED",
    "MANUAL_MODES",
    "MODE_NAMES",
    "OFFBOARD",
    "POSCTL",
    "RESULT_ACCEPTED",
    "RESULT_DENIED",
    "RESULT_FAILED",
    "RESULT_TEMPORARILY_REJECTED",
    "RESULT_UNSUPPORTED",
    "SEV_CRITICAL",
    "SEV_INFO",
    "STATUS_ACTIVE",
    "STATUS_CRITICAL",
    "STATUS_STANDBY",
    "STATUS_UNINIT",
    "SUB_LAND",
    "SUB_LOITER",
    "SUB_MISSION",
    "SUB_READY",
    "SUB_RTL",
    "SUB_TAKEOFF",
    "SUPPORTED_MODES",
    "TEXT_ARM_DENIED",
    "TM_ALL_RATES_IGNORE",
    "TM_ATTITUDE_IGNORE",
    "TM_BODY_PITCH_RATE_IGNORE",
    "TM_BODY_ROLL_RATE_IGNORE",
    "TM_BODY_YAW_RATE_IGNORE",
    "TM_THROTTLE_IGNORE",
    "TM_THRUST_BODY_SET",
    "Setpoint",
    "SimConfig",
    "Simulation",
    "SimulationState",
]


class Simulation(InnerLoop):
    """The emulated PX4 over its plant, pure (no sockets, no clocks): `advance(dt)` moves
    simulated time; commands (`arm_disarm`, `set_mode`, `takeoff`, `land`) and setpoints
    (`setpoint`) come in as calls; what PX4 would say comes out as `statustexts`. Its parts:
    `sitl.sim_state` (configuration and state), `sitl.commander` (modes, arming, failsafes),
    `sitl.setpoints` (offboard setpoints), `sitl.inner_loop` (control loops and plant step)."""
